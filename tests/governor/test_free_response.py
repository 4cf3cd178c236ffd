"""MPC-NSL's free response (refgov.governor.free_response) against the nonlinear model,
along the nominal plan it is built on:

* in real runs, at the start and the middle of every sample of the horizon (the far
  samples, evaluated at their start only, included, and the horizon's last one), the
  predicted PD torque is within 5 % of each joint's torque limit of the nonlinear
  torque (measured: at most 2.4 %; a correction left out is tens of % off);
* near rest, where one linearisation covers the whole horizon and a cheap test on a few
  probes decides whether it is the free response, a zero skip tolerance makes the free
  response the nonlinear model's at every sample start, whichever side the
  linearisation is off on;
* at a fast elbow state the free response is the nonlinear model's where it was
  evaluated, and the single-point linearisation (``prediction="point"``) breaks the
  torque limit on an elbow swing that MPC-NSL keeps.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers.paper import KD, KP, SWING
from refgov.governor.free_response import FreeResponse, nominal_plan
from refgov.governor.linearization import Linearizer
from refgov.governor.prediction import predict
from refgov.simulation import RunConfig, run

ACCURACY = 0.05  # of each torque limit


def _gaps(prediction, linearizer, z_nominal) -> np.ndarray:
    """|nonlinear - predicted| PD torque along ``z_nominal`` at the start and the middle
    of every sample, per joint, (n,) N m."""
    n, m, Np = prediction.n, prediction.substeps, prediction.horizon
    xa = prediction.augmented(z_nominal)
    Y = prediction.outputs_by_step(z_nominal, xa)
    worst = np.zeros(n)
    for j in (0, m // 2):
        states = (prediction.intra()[j] @ xa[:, :Np]).T
        exact = linearizer.torques(states, xa[2 * n : 3 * n, :Np].T)
        worst = np.maximum(worst, np.abs(exact - Y[j, n:, :].T).max(axis=0))
    return worst


@pytest.mark.parametrize(
    ("target", "initial"),
    [((1.0, 3.1), (0.0, 0.0)), ((-0.3, -1.5), (0.8, 1.5))],
    ids=["elbow-to-its-limit", "from-the-other-side"],
)
def test_the_free_response_is_the_nonlinear_models_along_the_nominal_plan(
    monkeypatch, target, initial
):
    apply = FreeResponse.apply
    gaps: list[np.ndarray] = []

    def spy(self, prediction, lin, z_nominal):
        info = apply(self, prediction, lin, z_nominal)
        gaps.append(_gaps(prediction, self.linearizer, z_nominal))
        return info

    monkeypatch.setattr(FreeResponse, "apply", spy)
    result = run(
        RunConfig("governor-constrained", target_rad=target, initial_rad=initial, duration_s=2.0)
    )
    worst = np.max(gaps, axis=0) / result.arm.torque_limits_nm
    assert np.all(worst <= ACCURACY), f"free response off by {worst} of the limits"
    # the transient needed the corrections (the linearisation alone is far off)
    assert max(len(info.segment_starts) for info in result.supervisor.nsl_log) > 1


def _near_rest(arm, seed: int):
    """Seeded states near rest: q inside the range, |qdot| <= 0.1 rad/s, the reference
    held within 0.01 rad (so that the nominal stays within one linearisation)."""
    rng = np.random.default_rng(seed)
    lim = arm.joint_limits_rad
    q = rng.uniform(lim[:, 0] + 0.1, lim[:, 1] - 0.1)
    qd = rng.uniform(-0.1, 0.1, arm.n)
    return np.concatenate((q, qd)), q + rng.uniform(-0.01, 0.01, arm.n)


@pytest.mark.parametrize("seed", range(12))
def test_near_rest_a_zero_tolerance_makes_the_free_response_exact(arm, seed):
    x, r = _near_rest(arm, seed)
    linearizer = Linearizer(arm, KP, KD)
    lin = linearizer.linearize(x, r)
    prediction = predict(
        lin, x0=x, r_prev=r, v=np.zeros(4), substeps=50, horizon=60, control_horizon=4
    )
    z_nominal = nominal_plan(None, 2, prediction.nz)  # the reference held
    info = FreeResponse(linearizer, np.array([1e-9, 1e-9])).apply(prediction, lin, z_nominal)
    assert info.segment_starts == [0]  # one linearisation covers the horizon
    n, Np = 2, prediction.horizon
    xa = prediction.augmented(z_nominal)
    states = (prediction.Zj[0] @ xa[:, :Np]).T
    exact = linearizer.torques(states, xa[2 * n : 3 * n, :Np].T)
    y = prediction.outputs_by_step(z_nominal, xa)[0, n:, :].T
    # the linearisation alone is off there (second order), the free response is not
    assert np.abs(exact - np.dot(xa[:, :Np].T, lin.torque.T)).max() > 1e-6
    assert np.abs(exact - y).max() <= 1e-8


@pytest.fixture(scope="module")
def moving(arm):
    """A prediction at a fast elbow state with the nominal plan of a real run's step."""
    result = run(RunConfig("governor-constrained", duration_s=0.2, **SWING), arm)
    gov = result.supervisor
    k = 3 * 50  # the fourth sample: the elbow near 13 rad/s
    x = np.concatenate((result.q[k], result.qd[k]))
    r_prev = np.asarray(gov.r_log[2])
    z_nominal = nominal_plan(gov.last_plan.z, 2, 8)
    linearizer = Linearizer(arm, KP, KD)
    lin = linearizer.linearize(x, r_prev)
    prediction = predict(
        lin, x0=x, r_prev=r_prev, v=np.zeros(4), substeps=50, horizon=60, control_horizon=4
    )
    return linearizer, lin, prediction, z_nominal, x


def test_free_response_is_nonlinear_where_evaluated(moving):
    linearizer, lin, prediction, z_nom, x = moving
    assert abs(x[3]) > 5.0  # the elbow is moving fast: the case that needs it
    point_y = prediction.outputs_by_step(z_nom)  # before: one linearisation
    fr = FreeResponse(linearizer, np.array([1e-9, 1e-9]))  # evaluate wherever it matters
    info = fr.apply(prediction, lin, z_nom)
    assert len(info.segment_starts) > 1 and info.segment_starts[0] == 0
    assert info.evaluations > 0
    xa = prediction.augmented(z_nom)
    y = prediction.outputs_by_step(z_nom, xa)
    # at the start of every sample (j = 0) the nominal states, and the torque there
    states = np.empty((prediction.horizon, 4))
    for i in range(prediction.horizon):
        states[i] = np.dot(prediction.Zj[0], xa[:, i])
    refs = xa[4:6, :-1].T
    exact = linearizer.torques(states, refs)
    # where a correction was made it makes the torque the nonlinear model's (rounding
    # only: measured 1e-12 N m); the point model was off by up to tens of N m there
    corrected = np.abs(prediction.offset[0, 2:, :]).max(axis=0) > 0
    assert corrected.sum() > 10
    gap = np.abs(y[0, 2:, corrected] - exact[corrected]).max()
    assert gap <= 1e-8, gap
    point_gap = np.abs(point_y[0, 2:, corrected] - exact[corrected]).max()
    assert point_gap > 1.0, point_gap
    # the angles are untouched (they are states of the linear model): rounding only
    np.testing.assert_allclose(y[:, :2, :], point_y[:, :2, :], rtol=0, atol=1e-12)


def test_point_linearisation_breaks_the_torque_limit_on_a_swing_nsl_does_not():
    point = run(RunConfig("governor-constrained", duration_s=2.0, prediction="point", **SWING))
    nsl = run(RunConfig("governor-constrained", duration_s=2.0, **SWING))
    # measured: 26.3 N m over on joint 1 with the single point, none with MPC-NSL
    assert point.metrics["torque_violation_nm"][0] > 10.0
    assert max(nsl.metrics["torque_violation_nm"]) == 0.0
    assert nsl.metrics["governor"]["prediction"] == "nsl"
    assert point.metrics["governor"]["prediction"] == "point"
    assert point.metrics["governor"]["nsl"] is None
    # what the nonlinear free response saw that the point model did not
    assert nsl.metrics["governor"]["nsl"]["point_gap_nm"][0] > 10.0
