"""MPC-NSL's verification of the applied sample (refgov.governor.verify: PlanVerifier's
near_bounds / sample_excess):

* a sample is "near" a bound when it comes within the friction bounds of it, on either
  side, each channel with its own (rad for the angles, N m for the torques);
* a verified sample may pass its rows by ``VERIFIED_SLACK`` of their margins, never past
  the real limit (a joint bound relaxed onto the limit has no slack);
* after the verification, the probes of a sample far from the bounds are the nonlinear
  model's, whether the model was too low or too high there;
* in real runs, the sample a plan applies is the plant's at every physics step where it
  comes near a bound, and a sample far from every bound is left to the model, off by no
  more than the friction bound says.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers.paper import SWING
from refgov.governor.constraints import JOINT_MARGIN_RAD, TORQUE_MARGIN
from refgov.governor.refinement import VERIFIED_SLACK
from refgov.governor.verify import PlanVerifier
from refgov.simulation import RunConfig, run


@pytest.fixture(scope="module")
def gov():
    """A governor after one step of the paper's case (its bounds and settings)."""
    return run(RunConfig("governor-constrained", duration_s=0.05)).supervisor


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


def test_verification_makes_the_applied_sample_the_plants(arm):
    """The sample a plan applies is checked on the nonlinear closed loop; where it comes
    near a bound it is simulated, and then the model of that sample is what the plant
    does: the plant's commanded torque (its Coulomb term aside) and joint angles over the
    next Ts equal the verified model's."""
    # 0.2 s: the last plan (t = 0.15 s) is the first one's near-limit elbow swing, and
    # its whole sample (physics steps 150..199) is simulated by the run
    for duration in (0.05, 1.0):
        result = run(RunConfig("governor-constrained", duration_s=duration, **SWING), arm)
        gov = result.supervisor
        plan = gov.last_plan
        xa = plan.prediction.augmented(plan.z)
        _, y = plan.prediction.first_sample(xa)
        k = len(result.t) - 50
        qd = result.qd[k:]
        coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
        gap_tau = np.abs(result.tau_cmd[k:] - coulomb - y[:, 2:]).max()
        gap_q = np.abs(result.q[k:] - y[:, :2]).max()
        assert gov.simulator.calls > 0
        # bit for bit but for the constraint solver's warm start (measured 6e-17 N m)
        assert gap_tau <= 1e-9, (duration, gap_tau)
        assert gap_q <= 1e-12, (duration, gap_q)


def test_verification_leaves_a_sample_far_from_the_bounds_to_the_model(arm):
    """Far from every bound the friction (the model's one unmodelled force) cannot carry
    a sample over: no simulation, and the model is then off by no more than the bound
    on that friction says (measured: 0.6 N m against a 6.8 N m bound)."""
    result = run(RunConfig("governor-constrained", duration_s=0.35, **SWING), arm)
    gov = result.supervisor
    plan = gov.last_plan
    xa = plan.prediction.augmented(plan.z)
    _, y = plan.prediction.first_sample(xa)
    k = len(result.t) - 50
    qd = result.qd[k:]
    coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
    gap = np.abs(result.tau_cmd[k:] - coulomb - y[:, 2:]).max(axis=0)
    ctx = gov.last_step
    assert not gov.verifier.near_bounds(ctx, y)
    dq, dtau = ctx.friction_by[1][:2]
    assert np.all(gap <= dtau), (gap, dtau)
    assert np.all(np.abs(result.q[k:] - y[:, :2]).max(axis=0) <= dq)
    assert np.any(gap > 1e-3)  # the model really is off there (no simulation)
