"""refgov.governor.certify and certified: the plans the governor applies are certified.

* a plan the certifier certifies (its references, then its braking tail, held as the
  certificate says) keeps every limit on the plant, friction and all, at every physics
  step; both outcomes occur among random plans from random moving states;
* the braking tail alone is certified from a moving arm with room to stop;
* a certificate covers the state its simulation reaches one sample on, with the plan's
  next references, and not a state its simulation does not pass through;
* along a robust run whose plans are rejected, scaled and replaced by the certified plan
  (a heavy plant, a fast elbow swing): each step applies the reference of the certificate
  it keeps, and that certificate covers the measured state.
"""

from __future__ import annotations

import mujoco
import numpy as np

from refgov.arm import load_arm
from refgov.config import RunConfig
from refgov.defaults import resolve
from refgov.governor.certify import Certification, Certifier
from refgov.governor.governor import Governor
from refgov.governor.terminal import TerminalSet
from refgov.pd import COULOMB_DEADBAND_RAD_S, PDGains, PDLayer, PDMode
from refgov.plant import Plant, control_callback
from refgov.simulation import run
from refgov.supervisors import build_supervisor

ROBUST = "inertia=0.7:1.3,payload=0:1,noise_q=5e-4"
HOLD_S = 3.0


def _setup(name: str = "two_link_arm.xml"):
    arm = load_arm(name)
    cfg = resolve(RunConfig("governor-constrained", model=name), arm)
    kp, kd = np.array(cfg.kp), np.array(cfg.kd)
    substeps = round(cfg.sample_time_s / arm.timestep_s)
    certifier = Certifier(
        arm=arm,
        gains=PDGains(kp, kd),
        mode=PDMode.PHYSICS,
        coulomb_deadband=COULOMB_DEADBAND_RAD_S,
        terminal=TerminalSet(arm, kp, kd),
        substeps=substeps,
        horizon=int(cfg.horizon),
    )
    return arm, kp, kd, substeps, certifier


def _finish(job) -> Certification:
    while True:
        try:
            next(job)
        except StopIteration as done:
            return done.value


def _on_plant(arm, kp, kd, substeps, refs, x0, hold_s=HOLD_S):
    """Each reference of ``refs`` held one sample, the last then ``hold_s``, on the MuJoCo
    plant from x0: the angles, the commanded torques, and the state at each sample
    boundary (the start, after each reference, at the end)."""
    n = arm.n
    plant = Plant(arm, saturate=True, initial_rad=x0[:n])
    plant.data.qvel[arm.dof_ids] = x0[n:]
    mujoco.mj_forward(plant.model, plant.data)
    pd = PDLayer(arm, PDGains(kp, kd), coulomb_deadband=COULOMB_DEADBAND_RAD_S)
    zero = np.zeros(n)
    steps = substeps * len(refs) + round(hold_s / arm.timestep_s)
    q, tau, boundaries = np.empty((steps, n)), np.empty((steps, n)), []
    with control_callback(plant.pd_callback(pd)):
        for k in range(steps):
            if k % substeps == 0:
                boundaries.append(
                    np.concatenate([plant.data.qpos[arm.qpos_ids], plant.data.qvel[arm.dof_ids]])
                )
                if k // substeps < len(refs):
                    pd.set_reference(refs[k // substeps], zero, zero)
            q[k] = plant.data.qpos[arm.qpos_ids]
            plant.step()
            tau[k] = pd.last_torque
    boundaries.append(np.concatenate([plant.data.qpos[arm.qpos_ids], plant.data.qvel[arm.dof_ids]]))
    return q, tau, boundaries


def _over(arm, q, tau) -> tuple[np.ndarray, np.ndarray]:
    lim = arm.joint_limits_rad
    over_q = np.maximum(lim[:, 0] - q.min(axis=0), q.max(axis=0) - lim[:, 1])
    return over_q, np.abs(tau).max(axis=0) - arm.torque_limits_nm


def _moving_state(arm, rng, speed_rad_s: float, room_rad: float = 0.05) -> np.ndarray:
    lim = arm.joint_limits_rad
    q = rng.uniform(lim[:, 0] + room_rad, lim[:, 1] - room_rad)
    return np.concatenate([q, rng.uniform(-speed_rad_s, speed_rad_s, arm.n)])


def test_a_certified_plan_keeps_every_limit_on_the_plant():
    """Random plans (1 to 4 references, steps up to 0.05, 0.1 or 0.2 rad a sample) from
    random states moving at up to 2 rad/s:
    each certified one, its references then its braking tail as certified and its last
    reference held 3 s, keeps every joint and torque limit on the plant."""
    arm, kp, kd, substeps, certifier = _setup()
    rng = np.random.default_rng(21)
    outcomes = {True: 0, False: 0}
    for _ in range(30):
        x0 = _moving_state(arm, rng, speed_rad_s=2.0)
        size = rng.choice([0.05, 0.1, 0.2])
        steps = rng.uniform(-size, size, (rng.integers(1, 5), arm.n))
        refs = x0[: arm.n] + np.cumsum(steps, axis=0)
        result = _finish(certifier.certify(x0, refs))
        certificate = result.certificate
        outcomes[certificate is not None] += 1
        if certificate is None:
            assert result.reason
            continue
        np.testing.assert_array_equal(certificate.refs[: len(refs)], refs)
        q, tau, _ = _on_plant(arm, kp, kd, substeps, certificate.refs, x0)
        over_q, over_tau = _over(arm, q, tau)
        assert np.all(over_q <= 0.0), (x0, refs, over_q)
        assert np.all(over_tau <= 0.0), (x0, refs, over_tau)
    assert outcomes[True] >= 5 and outcomes[False] >= 5, outcomes


def test_the_braking_tail_alone_is_certified_from_a_moving_arm():
    """From states mid-range moving at up to 1.5 rad/s, the empty plan (the braking tail
    from the state) is certified: it brings the arm into a terminal set within its
    limits."""
    arm, kp, kd, substeps, certifier = _setup()
    rng = np.random.default_rng(4)
    lim = arm.joint_limits_rad
    middle, half = 0.5 * (lim[:, 0] + lim[:, 1]), 0.5 * (lim[:, 1] - lim[:, 0])
    for _ in range(10):
        q = middle + rng.uniform(-0.3, 0.3, arm.n) * half
        x0 = np.concatenate([q, rng.uniform(-1.5, 1.5, arm.n)])
        result = _finish(certifier.certify(x0, np.zeros((0, arm.n))))
        assert result.certificate is not None, (x0, result.reason)
        q_plant, tau, _ = _on_plant(arm, kp, kd, substeps, result.certificate.refs, x0)
        over_q, over_tau = _over(arm, q_plant, tau)
        assert np.all(over_q <= 0.0) and np.all(over_tau <= 0.0), (x0, over_q, over_tau)


def test_a_certificate_covers_the_state_its_simulation_reaches_and_no_other():
    """One sample on, the certificate is the plan's next references and covers the
    state the plant reaches; a state its simulation does not pass through, off the
    terminal sets' chain, is not covered."""
    arm, kp, kd, substeps, certifier = _setup()
    terminal = certifier.terminal
    rng = np.random.default_rng(8)
    checked = 0
    for _ in range(20):
        x0 = _moving_state(arm, rng, speed_rad_s=1.0, room_rad=0.3)
        refs = x0[: arm.n] + np.cumsum(rng.uniform(-0.1, 0.1, (3, arm.n)), axis=0)
        certificate = _finish(certifier.certify(x0, refs)).certificate
        if certificate is None or certificate.states is None:
            continue
        assert certificate.covers(x0, terminal)
        x1 = _on_plant(arm, kp, kd, substeps, refs[:1], x0, hold_s=0.0)[2][1]
        shifted = certificate.shifted()
        np.testing.assert_array_equal(shifted.reference, refs[1])
        assert shifted.covers(x1, terminal), np.abs(x1 - certificate.states[:, 1]).max()
        far = x1.copy()
        far[arm.n :] += 0.5  # 0.5 rad/s faster on every joint
        if terminal.chain(far, shifted.refs):
            continue
        assert not shifted.covers(far, terminal)
        checked += 1
    assert checked >= 5


class _Spy:
    """The run's governor, recording after each step the measured state, the applied
    reference and the certificate it keeps."""

    def __init__(self, governor: Governor) -> None:
        self.governor = governor
        self.steps: list[tuple[np.ndarray, np.ndarray, object]] = []

    def update(self, t_s, q, qd):
        out = self.governor.update(t_s, q, qd)
        certified = self.governor.certified
        certificate = None if certified is None else certified.certificate
        self.steps.append((np.concatenate([q, qd]), out[0].copy(), certificate))
        return out

    def summary(self):
        return self.governor.summary()


def test_each_step_applies_the_certified_plan_that_covers_its_state():
    """Two motions of the robust battery, one whose plans the certification rejects (a
    fast elbow swing on the heavy corner: the certified plan applied) and one whose own
    plans it certifies: at every step the applied reference is the kept certificate's,
    and the certificate covers the measured state (to the set's noise)."""
    cases = [
        {
            "initial_rad": (-0.2852, -2.5216),
            "target_rad": (-0.4511, 3.1351),
            "plant_inertia_scale": 1.3,
            "payload_kg": 1.0,
            "seed": 59,
        },
        {
            "initial_rad": (0.9474, 2.5116),
            "target_rad": (0.1302, -2.9649),
            "plant_inertia_scale": 0.7969,
            "payload_kg": 0.276,
            "seed": 75,
        },
    ]
    totals = {"certified_steps": 0, "fallback_steps": 0}
    for case in cases:
        spies: list[_Spy] = []

        def supervisor(config, arm, reference, spies=spies):
            spies.append(_Spy(build_supervisor(config, arm, reference)))
            return spies[-1]

        config = RunConfig(
            "governor-constrained", duration_s=0.5, robust=ROBUST, noise_q_rad=5e-4, **case
        )
        result = run(config, supervisor=supervisor)
        (spy,) = spies
        terminal = spy.governor.certified.certifier.terminal
        kept = 0
        for x, r, certificate in spy.steps:
            if certificate is None:
                continue
            kept += 1
            np.testing.assert_allclose(r, certificate.reference, rtol=0, atol=1e-9)
            assert certificate.covers(x, terminal)
        certification = result.metrics["governor"]["certification"]
        assert kept == len(spy.steps) - certification["uncertified_steps"]
        for key in totals:
            totals[key] += certification[key]
    assert all(totals.values()), totals
