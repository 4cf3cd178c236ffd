"""The certified plan: the terminal sets (refgov.governor.terminal) and the certification
on the nonlinear closed loop (refgov.governor.certify).

* From any state in the terminal set of a reference, holding that reference keeps every
  joint and torque limit: 10 s on the plant (friction and all), random references and
  states, on the paper's arm, the UR5e and the Panda.
* The terminal sets' torque bound holds against the PD's own torque at random states of
  the level set.
* A certificate is what the plant does: its simulated states are the plant's, bit for
  bit, and the plant keeps the limits along it; a plan that breaks a limit is not
  certified, and says where.
* Small moves near rest are certified by the terminal sets alone (no simulation), and
  they do keep the limits on the plant.
"""

from __future__ import annotations

import numpy as np
import pytest

from refgov.arm import load_arm
from refgov.governor.certify import Certifier
from refgov.governor.simulate import SampleSimulator
from refgov.governor.step import finish
from refgov.governor.terminal import SHRINK, TerminalSet, error_energy
from refgov.pd import PDGains, PDLayer, PDMode

ARMS = {
    "two_link_arm": (np.array([450.0, 60.0]), np.array([10.0, 0.7])),
    "ur5e": (np.full(6, 100.0), np.full(6, 20.0)),
    "panda": (np.full(7, 100.0), np.full(7, 20.0)),
}
SAMPLE_STEPS = 50  # Ts = 50 ms of 1 ms physics steps


def _gains(name):
    return ARMS[name]


@pytest.fixture(scope="module", params=list(ARMS))
def setup(request):
    arm = load_arm(request.param)
    kp, kd = _gains(request.param)
    return arm, kp, kd, TerminalSet(arm, kp, kd)


def _ranges(arm):
    lim = arm.joint_limits_rad
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -3.0)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], 3.0)
    return lo, hi


def _states_in_sets(arm, terminal, rng, count):
    """(reference, state) pairs with the state in the reference's terminal set, from
    all over the range, at several distances from rest."""
    lo, hi = _ranges(arm)
    n = arm.n
    out = []
    for _ in range(20000):
        if len(out) == count:
            break
        r = lo + (hi - lo) * (0.02 + 0.96 * rng.random(n))
        scale = rng.choice([0.01, 0.1, 0.3, 1.0])
        x = np.concatenate((r + scale * rng.normal(0, 0.2, n), scale * rng.normal(0, 1.5, n)))
        if terminal.contains(x, r):
            out.append((r, x))
    assert len(out) == count, "the sets hold too few of the drawn states"
    return out


def test_holding_from_any_state_in_a_terminal_set_keeps_every_limit(setup):
    arm, kp, kd, terminal = setup
    rng = np.random.default_rng(3)
    sim = SampleSimulator(arm, PDGains(kp, kd), PDMode.PHYSICS, 0.01)
    lim = arm.joint_limits_rad
    for r, x in _states_in_sets(arm, terminal, rng, 12):
        q, qd, tau, _ = sim.simulate(x, r[None, :], 10_000)  # 10 s holding r
        coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
        assert np.all(np.abs(tau + coulomb) <= arm.torque_limits_nm), (r, x)
        with np.errstate(invalid="ignore"):
            assert not np.any(q > lim[:, 1]) and not np.any(q < lim[:, 0]), (r, x)


def test_the_torque_bound_holds_on_the_level_set(setup):
    """At random states with V_i <= c_i (the errors and speeds anywhere in the set) the
    PD's commanded torque holding r, from MuJoCo's inverse dynamics, is within the bound."""
    arm, kp, kd, terminal = setup
    rng = np.random.default_rng(4)
    n = arm.n
    pd = PDLayer(arm, PDGains(kp, kd), PDMode.PHYSICS)
    model = arm.new_model()
    import mujoco

    data = mujoco.MjData(model)
    for r, x in _states_in_sets(arm, terminal, rng, 6):
        levels = error_energy(x[:n], x[n:], r, kp) / (1.0 - SHRINK)
        bound = terminal.torque_bound(r, levels)
        pd.set_reference(r, np.zeros(n), np.zeros(n))
        for _ in range(200):  # states of the set: each joint on its own ellipse
            angle = rng.uniform(0, 2 * np.pi, n)
            share = levels * rng.uniform(0.0, 1.0, n)
            e = np.sqrt(2 * share / kp) * np.cos(angle)
            speed = np.sqrt(2 * share) * np.sin(angle)
            data.qpos[arm.qpos_ids] = r - e
            data.qvel[arm.dof_ids] = speed
            mujoco.mj_forward(model, data)
            tau = pd.torque(model, data)
            assert np.all(np.abs(tau) <= bound + 1e-9), (tau, bound)


def _certifier(arm, kp, kd, terminal):
    return Certifier(arm, PDGains(kp, kd), PDMode.PHYSICS, 0.01, terminal, SAMPLE_STEPS, 60)


def test_a_certificate_is_what_the_plant_does(setup):
    """A plan of real moves from rest: certified, and the plant's states at the sample
    boundaries are the certificate's, bit for bit; the plant keeps the limits."""
    arm, kp, kd, terminal = setup
    certifier = _certifier(arm, kp, kd, terminal)
    lo, hi = _ranges(arm)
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
    kp, kd = _gains("two_link_arm")
    certifier = _certifier(arm, kp, kd, TerminalSet(arm, kp, kd))
    x0 = np.array([0.0, 2.5, 0.0, 0.0])
    result = finish(certifier.certify(x0, np.array([[0.0, 3.4]])))
    assert result.certificate is None
    assert "elbow" in result.reason and "past its limit" in result.reason
    assert result.sample is not None


def test_small_moves_near_rest_are_certified_without_a_simulation_and_keep_the_limits(setup):
    arm, kp, kd, terminal = setup
    certifier = _certifier(arm, kp, kd, terminal)
    lo, hi = _ranges(arm)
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
