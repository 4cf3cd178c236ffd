"""The certification of a plan on the nonlinear closed loop (refgov.governor.certify):

* a certificate is what the plant does: its simulated states are the plant's, bit for
  bit, and the plant keeps the limits along it; a plan that breaks a limit is not
  certified, and says where;
* small moves near rest are certified by the terminal sets alone (no simulation), and
  they do keep the limits on the plant.
"""

from __future__ import annotations

import numpy as np

from helpers.governor import joint_ranges
from helpers.paper import KD, KP
from refgov.arm import load_arm
from refgov.governor.certify import Certifier
from refgov.governor.simulate import SampleSimulator
from refgov.governor.step import finish
from refgov.governor.terminal import TerminalSet
from refgov.pd import PDGains, PDMode

SAMPLE_STEPS = 50  # Ts = 50 ms of 1 ms physics steps


def _certifier(arm, kp, kd, terminal):
    return Certifier(arm, PDGains(kp, kd), PDMode.PHYSICS, 0.01, terminal, SAMPLE_STEPS, 60)


def test_a_certificate_is_what_the_plant_does(terminal_setup):
    """A plan of real moves from rest: certified, and the plant's states at the sample
    boundaries are the certificate's, bit for bit; the plant keeps the limits."""
    arm, kp, kd, terminal = terminal_setup
    certifier = _certifier(arm, kp, kd, terminal)
    lo, hi = joint_ranges(arm)
    x0 = np.concatenate(((lo + hi) / 2, np.zeros(arm.n)))
    refs = x0[: arm.n] + np.outer([1.0, 2.0, 3.0, 4.0], np.full(arm.n, 0.05))
    result = finish(certifier.certify(x0, refs))
    certificate = result.certificate
    assert certificate is not None and certificate.states is not None, result.reason
    sim = SampleSimulator(arm, PDGains(kp, kd), PDMode.PHYSICS, 0.01)
    plan = np.vstack([certificate.refs, certificate.refs[-1:]])
    samples = certificate.states.shape[1] - 1
    q, qd, tau, _ = sim.simulate(x0, plan[:samples], SAMPLE_STEPS)
    boundaries = np.concatenate((q, qd), axis=1)[::SAMPLE_STEPS]
    np.testing.assert_allclose(boundaries, certificate.states[0, :samples], rtol=0, atol=1e-9)
    coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
    assert np.all(np.abs(tau + coulomb) <= arm.torque_limits_nm)


def test_a_plan_that_breaks_a_limit_is_not_certified():
    """The paper's elbow driven at its upper limit by a reference beyond it."""
    arm = load_arm()
    kp, kd = KP, KD
    certifier = _certifier(arm, kp, kd, TerminalSet(arm, kp, kd))
    x0 = np.array([0.0, 2.5, 0.0, 0.0])
    result = finish(certifier.certify(x0, np.array([[0.0, 3.4]])))
    assert result.certificate is None
    assert "elbow" in result.reason and "past its limit" in result.reason
    assert result.sample is not None


def test_small_moves_near_rest_are_certified_without_a_simulation_and_keep_the_limits(
    terminal_setup,
):
    arm, kp, kd, terminal = terminal_setup
    certifier = _certifier(arm, kp, kd, terminal)
    lo, hi = joint_ranges(arm)
    rng = np.random.default_rng(5)
    sim = SampleSimulator(arm, PDGains(kp, kd), PDMode.PHYSICS, 0.01)
    for _ in range(5):
        q0 = lo + (hi - lo) * (0.2 + 0.6 * rng.random(arm.n))
        x0 = np.concatenate((q0, np.zeros(arm.n)))
        refs = q0 + np.cumsum(rng.normal(0, 2e-3, (4, arm.n)), axis=0)
        result = finish(certifier.certify(x0, refs))
        assert result.certificate is not None and result.simulated == 0, result.reason
        _, qd, tau, _ = sim.simulate(x0, np.vstack([refs, np.repeat(refs[-1:], 40, 0)]), 50)
        coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
        assert np.all(np.abs(tau + coulomb) <= arm.torque_limits_nm)
