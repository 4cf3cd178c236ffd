"""The pieces of MPC-NSL's verification of the applied sample (refgov.governor.simulate
and PlanVerifier.near_bounds / sample_excess):

* the friction bounds cover, with their safety factor, how far the model's one
  unmodelled force (MuJoCo's frictionloss fs plus the PD's compensation fs, at most 2 fs
  per joint) moves the arm and its PD torque over one sample;
* a sample is "near" a bound when it comes within those bounds of it, on either side,
  each channel with its own (rad for the angles, N m for the torques);
* a verified sample may pass its rows by ``VERIFIED_SLACK`` of their margins, never past
  the real limit (a joint bound relaxed onto the limit has no slack);
* after the verification, the probes of a sample far from the bounds are the nonlinear
  model's, whether the model was too low or too high there.
"""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from refgov.governor.constraints import JOINT_MARGIN_RAD, TORQUE_MARGIN
from refgov.governor.linearization import Linearizer
from refgov.governor.refinement import VERIFIED_SLACK
from refgov.governor.simulate import SAFETY, friction_bounds
from refgov.governor.verify import PlanVerifier
from refgov.simulation import RunConfig, run

KP = np.array([450.0, 60.0])
KD = np.array([10.0, 0.7])
SAMPLE_S = 0.05
SWING = {"target_rad": (0.49, 3.248), "initial_rad": (0.655, -2.601)}  # the elbow swing


@pytest.fixture(scope="module")
def gov():
    """A governor after one step of the paper's case (its bounds and settings)."""
    return run(RunConfig("governor-constrained", duration_s=0.05)).supervisor


@pytest.mark.parametrize("q", [(0.0, 0.0), (0.9, -2.5), (-0.3, 2.8)])
def test_friction_bounds_cover_the_drift_of_2_fs_with_their_safety_factor(arm, q):
    """Open loop on the frictionless model from rest, gravity held: a constant 2 fs per
    joint (every sign pattern) moves the angles, the velocities and so the PD torque
    M (Kp dq + Kd dqd) over one sample; the bounds are SAFETY times that worst drift (to
    10 %: M(q) changes within the sample)."""
    linearizer = Linearizer(arm, KP, KD)
    model, data = linearizer.model, linearizer.data
    n = arm.n
    x = np.concatenate((np.asarray(q), np.zeros(n)))
    lin = linearizer.linearize(x, x[:n])
    mass = lin.T_r / KP[None, :]
    dq_bound, dtau_bound = friction_bounds(mass, lin.inv_mass, KP, KD, arm.coulomb_nm, SAMPLE_S)
    steps = round(SAMPLE_S / model.opt.timestep)

    def rollout(force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mujoco.mj_resetData(model, data)
        data.qpos[arm.qpos_ids] = x[:n]
        mujoco.mj_forward(model, data)
        hold = data.qfrc_bias[arm.dof_ids].copy()  # gravity at the start, held
        for _ in range(steps):
            data.ctrl[arm.actuator_ids] = (hold + force) / arm.gear
            mujoco.mj_step(model, data)
        return data.qpos[arm.qpos_ids].copy(), data.qvel[arm.dof_ids].copy()

    q0, qd0 = rollout(np.zeros(n))
    drift_q = np.zeros(n)
    drift_tau = np.zeros(n)
    for signs in itertools.product((-1.0, 1.0), repeat=n):
        q1, qd1 = rollout(2.0 * arm.coulomb_nm * np.asarray(signs))
        dq, dqd = q1 - q0, qd1 - qd0
        drift_q = np.maximum(drift_q, np.abs(dq))
        drift_tau = np.maximum(drift_tau, np.abs(mass @ (KP * dq + KD * dqd)))
    assert np.all(dq_bound >= 0.9 * SAFETY * drift_q), (dq_bound, drift_q)
    assert np.all(dtau_bound >= 0.9 * SAFETY * drift_tau), (dtau_bound, drift_tau)
    # and not far more (the bound decides when a sample is simulated)
    assert np.all(dq_bound <= 1.5 * SAFETY * drift_q), (dq_bound, drift_q)


def _inside(gov) -> np.ndarray:
    """Sample 0's outputs (m, ny) at mid-range angles and zero torque."""
    lim = gov.arm.joint_limits_rad
    y = np.zeros((gov.substeps, 2 * gov.arm.n))
    y[:, : gov.arm.n] = lim.mean(axis=1)
    return y


def test_near_is_within_each_channels_own_friction_bound_on_either_side(gov):
    n = gov.arm.n
    gov.refiner.start_step(gov.arm.joint_limits_rad.mean(axis=1))  # the base bounds
    dq, dtau = np.array([2e-4, 1e-4]), np.array([5.0, 1.0])
    ctx = gov.last_step
    ctx.friction_by = {1: (dq, dtau, np.concatenate((dq, dtau)))}
    joint, torque = gov.refiner.bounds
    assert not gov.verifier.near_bounds(ctx, _inside(gov))
    for c in range(n):
        for side, bound, slack, channel in (
            ("hi", joint.hi, dq, c),
            ("lo", joint.lo, dq, c),
            ("hi", torque.hi, dtau, n + c),
            ("lo", torque.lo, dtau, n + c),
        ):
            inward = -1.0 if side == "hi" else 1.0
            for fraction, near in ((0.5, True), (2.0, False)):
                y = _inside(gov)
                y[7, channel] = bound[c] + inward * fraction * slack[c]
                assert gov.verifier.near_bounds(ctx, y) is near, (side, channel, fraction)


def test_near_uses_the_friction_bounds_it_computes_channel_by_channel(gov):
    """The same, with the bounds the governor computes from its own linearisation
    (friction_bounds): the torque channels are near within dtau (N m), not dq (rad)."""
    n = gov.arm.n
    gov.refiner.start_step(gov.arm.joint_limits_rad.mean(axis=1))  # the base bounds
    ctx = gov.last_step
    ctx.friction_by = {}
    assert not gov.verifier.near_bounds(ctx, _inside(gov))  # computes this step's bounds
    dq, dtau = ctx.friction_by[1][:2]
    assert np.all(dtau > 10 * dq)  # N m against rad: the test tells them apart
    joint, torque = gov.refiner.bounds
    for c in range(n):
        for bound, slack, channel in ((joint, dq, c), (torque, dtau, n + c)):
            for fraction, near in ((0.5, True), (2.0, False)):
                y = _inside(gov)
                y[7, channel] = bound.hi[c] - fraction * slack[c]
                assert gov.verifier.near_bounds(ctx, y) is near, (channel, fraction)


def test_the_verified_slack_never_passes_the_real_limit(gov):
    n = gov.arm.n
    lim = gov.arm.joint_limits_rad
    room_q = VERIFIED_SLACK * JOINT_MARGIN_RAD
    # the base bounds: a verified sample may pass a row by a tenth of its margin
    gov.refiner.start_step(lim.mean(axis=1))
    joint, torque = gov.refiner.bounds
    for channel, edge, room in (
        (1, joint.hi[1], room_q),
        (n, torque.hi[0], VERIFIED_SLACK * TORQUE_MARGIN * torque.scale[0]),
    ):
        for fraction, passes in ((0.5, True), (1.5, False)):
            y = _inside(gov)
            y[1:, channel] = edge + fraction * room
            assert (gov.verifier.sample_excess(gov.refiner, y) <= 0.0) is passes, (
                channel,
                fraction,
            )
    # an arm resting on the elbow's upper limit: its bound is relaxed onto the limit,
    # and no verified sample may pass that
    gov.refiner.start_step(np.array([lim[0].mean(), lim[1, 1]]))
    relaxed = gov.refiner.bounds[0]
    assert relaxed.hi[1] == lim[1, 1]
    y = _inside(gov)
    y[1:, 1] = lim[1, 1] + 0.5 * room_q
    assert gov.verifier.sample_excess(gov.refiner, y) > 0.0
    y[1:, 1] = lim[1, 1]
    assert gov.verifier.sample_excess(gov.refiner, y) <= 0.0


def test_after_verification_the_sample_end_is_the_nonlinear_models(monkeypatch):
    """Each verified sample far from the bounds (not simulated, not the nominal plan
    the free response already checked): at the sample's end, its farthest state from
    the linearisation's, the model's torque is within the tolerance of the nonlinear
    torque after verification, whichever side the model was off on before."""
    verify = PlanVerifier.verify
    gaps: list[float] = []
    corrected = []  # samples whose end was off beyond the tolerance before

    def end_gap(self, prediction, xa) -> np.ndarray:
        """(model - nonlinear) torque at the sample's last physics step, in tolerances."""
        n = self.arm.n
        states, y = prediction.first_sample(xa)
        r0 = xa[2 * n : 3 * n, 0]
        exact = self.linearizer.torques(states[-1:], r0[None, :])[0]
        return (y[-1, n:] - exact) / self.tol_nm

    def spy(self, ctx, prediction, xa, skip_first=False, z=None):
        simulations = self.simulator.calls
        n = self.arm.n
        nominal = prediction.linear_enough and bool(
            np.abs(xa[2 * n : 3 * n, 0] - ctx.nominal_r0).max() <= 1e-3
        )
        before = end_gap(self, prediction, xa)
        out = verify(self, ctx, prediction, xa, skip_first, z)
        if self.simulator.calls != simulations or nominal:
            return out  # simulated (the plant's torques), or checked by the free response
        # the model changed only within the sample: its end state is the same
        gaps.append(float(np.abs(end_gap(self, prediction, xa)).max()))
        corrected.append(bool(np.abs(before).max() > 1.0))
        return out

    monkeypatch.setattr(PlanVerifier, "verify", spy)
    run(RunConfig("governor-constrained", duration_s=2.0, **SWING))
    assert gaps and max(gaps) <= 1.0 + 1e-9, max(gaps)
    assert sum(corrected) >= 2, corrected  # the case exercises the correction
