"""The MPC-NSL reference governor end to end (refgov.governor.governor).

On the torque-saturated plant (scenario "governor-constrained"), over a spread of
targets and initial positions the commanded torque never reaches the saturation, the
joints stay within their limits, and the arm settles at the target or at the nearest
admissible point; over any motion (a hypothesis property over random starts and
targets, elbow swings included) every limit holds to rounding and the arm settles
within 1 deg. Then: the unconstrained governor against the PD alone, the increment
bound, starts on and past a limit, determinism, and the disturbance estimate v(k) of the
paper's eq. 4, v <- v + alpha (x - x_pred).

Against a plant that is the governor's own model plus a constant unmodelled drift d per
sample, the one-sample prediction error is e(k) = d - v(k), so a correct update shrinks
it by (1 - alpha) every step and v(k) converges to d. With the sign of the update flipped
it grows by (1 + alpha) instead; with v left out of the prediction it never shrinks.

The paper's runs are shared through the session-scoped ``runs`` cache (conftest.py).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.checks import FRICTION_CREEP_RAD, assert_nominal_governor_run, joint_violation_rad
from helpers.dynamics import arm_mass
from helpers.governor import event_counts
from helpers.motions import motions
from helpers.paper import KP, PAPER_HI_RAD, PAPER_LO_RAD, SAMPLE_S, SWING
from helpers.runs import run_in_scratch
from refgov.governor.linearization import Linearizer
from refgov.reference import Step
from refgov.simulation import RunConfig, run
from refgov.supervisors import build_governor

SETTLE_EXTRA_RAD = 1e-3
"""Added to the PD's stiction dead band when checking the final position, rad: the
governor holds the arm 1 mrad inside a limit it cannot pass (its back-off
``refgov.governor.constraints.JOINT_MARGIN_RAD``), so a clipped goal is off by that."""


REST_QD_RAD_S = 1e-2
""""At rest" over the last second of a 5 s run: max |qdot| below this, rad/s. Measured on
every case: at most 4.7e-4 rad/s (2.3e-3 before the PD's Coulomb dead band), the slow
frictionloss creep. A limit cycle at a joint limit, seen in earlier versions of the
fallback chain (hard QP infeasible once the arm crept into the 1 mrad back-off, soft QP
kicking the reference), reached 0.5-1.3 rad/s; 1e-2 separates the two widely."""


CASES = {
    # name: (target, initial)
    "paper": ((1.0, 1.0), (0.0, 0.0)),
    "q1-beyond-hi": ((1.3, 1.0), (0.0, 0.0)),
    "q2-beyond-hi": ((1.0, 3.1), (0.0, 0.0)),
    "q2-near-lo": ((0.5, -2.9), (0.0, 0.0)),
    "q2-lo-from-bent": ((0.9, -2.96), (0.0, -2.5)),
    "q1-beyond-lo-from-other": ((-0.6, 2.0), (0.2, -1.0)),
    "from-other": ((-0.3, -1.5), (0.8, 1.5)),
}


def _constrained(runs, case: str):
    target, initial = CASES[case]
    return runs("governor-constrained", target, initial)


def _dead_band(arm, q: np.ndarray) -> np.ndarray:
    """Largest static |r_j - q_j| the PD cannot move at rest at q, rad (see the test)."""
    return np.abs(np.linalg.inv(arm_mass(arm, q)) / KP[:, None]) @ arm.coulomb_nm


def _assert_torque_within_limits(result) -> None:
    limit = result.arm.torque_limits_nm
    peak = np.abs(result.tau_cmd).max(axis=0)
    assert np.all(peak <= limit), f"peak commanded torque {peak} N m exceeds limits {limit}"
    # saturation never acts: what the plant applied is what the PD commanded
    assert np.abs(result.tau_applied - result.tau_cmd).max() <= 1e-12
    assert result.metrics["torque_violation_nm"] == [0.0] * result.arm.n


# ------------------------------------------------ the constrained governor, whole run


@pytest.mark.parametrize("case", list(CASES))
def test_constrained_torque_never_saturates(runs, case):
    result = _constrained(runs, case)
    assert not result.metrics["diverged"]
    _assert_torque_within_limits(result)


@pytest.mark.parametrize("case", list(CASES))
def test_constrained_joint_limits_hold(runs, case):
    result = _constrained(runs, case)
    violation = joint_violation_rad(result)
    assert np.all(violation <= FRICTION_CREEP_RAD), f"joint violation {violation} rad"
    np.testing.assert_array_equal(result.metrics["joint_violation_rad"], violation)


@pytest.mark.parametrize("case", list(CASES))
def test_constrained_settles_at_admissible_goal(runs, case):
    result = _constrained(runs, case)
    arm = result.arm
    lim = arm.joint_limits_rad
    target = np.asarray(CASES[case][0])
    goal = np.clip(target, lim[:, 0], lim[:, 1])  # the nearest admissible point
    # The PD layer's dead band. At rest the PD's torque is M(q) Kp (r - q) (no bias, and
    # its Coulomb term fs sign(0) is 0); every joint whose torque is within its Coulomb
    # level fs sticks. So r - q can rest anywhere in Kp^-1 M^-1 [-fs, fs]: on joint j
    # up to sum_k |(Kp^-1 M^-1)_jk| fs_k. The inertial coupling matters: joint 2's
    # offset (up to ~80 mrad) pushes joint 1 through M_12, so joint 1's band (~2 mrad)
    # is about twice its diagonal-only value fs_1 / (M_11 kp_1) (~0.9 mrad).
    band = _dead_band(arm, result.q[-1])
    last = result.t >= result.t[-1] - 1.0
    error = np.abs(result.q[last] - goal).max(axis=0)
    assert np.all(error <= band + SETTLE_EXTRA_RAD), (
        f"last-second error {error} rad, dead band {band} rad"
    )


@pytest.mark.parametrize("case", list(CASES))
def test_constrained_arm_at_rest_at_end(runs, case):
    result = _constrained(runs, case)
    last = result.t >= result.t[-1] - 1.0
    qd = np.abs(result.qd[last]).max(axis=0)
    assert np.all(qd <= REST_QD_RAD_S), f"max |qdot| over the last second {qd} rad/s"


@pytest.mark.parametrize("case", list(CASES))
def test_constrained_governor_summary(runs, case):
    result = _constrained(runs, case)
    gov = result.supervisor
    summary = result.metrics["governor"]
    assert summary["steps"] == 100  # 5 s / 0.05 s
    assert summary["solver"] == "clarabel"
    assert summary["constrained"] is True
    np.testing.assert_allclose(gov.t_log, SAMPLE_S * np.arange(100), rtol=0, atol=1e-12)
    for name in ("step_ms", "linearize_ms", "build_ms", "solve_ms", "certify_ms"):
        stats = summary[name]
        values = [stats["median"], stats["p99"], stats["max"]]
        # a step whose unconstrained minimiser is feasible calls no solver (solve_ms 0),
        # one whose plan the terminal sets certify simulates nothing (certify_ms 0)
        low = 0.0 if name in ("solve_ms", "certify_ms") else 1e-12
        assert all(isinstance(v, float) and math.isfinite(v) and v >= low for v in values), (
            name,
            stats,
        )
        assert stats["median"] <= stats["p99"] <= stats["max"], (name, stats)
    # a step's time contains its linearisation, build and solve (disjoint intervals)
    t = {name: np.asarray(gov.timings[name]) for name in gov.timings}
    parts = t["linearize_ms"] + t["build_ms"] + t["solve_ms"] + t["certify_ms"]
    assert np.all(t["step_ms"] >= parts * (1 - 1e-9)), (t["step_ms"] - parts).min()
    assert summary["closed_form_steps"] + summary["solver_steps"] == summary["steps"]
    assert summary["solve_ms"]["max"] > 0  # the transient needs the solver
    assert summary["refinement_cap_steps"] == 0  # every plan was screened clean
    # Every step of these cases is planned by the hard QP, also where the arm rests at a
    # limit: there the arm creeps a few micro-radians into the 1 mrad back-off, and the
    # step's joint bound gives way to it (README, "an arm resting inside the margin")
    # instead of the hard QP failing at every step.
    assert summary["qp_failures"] == 0
    assert summary["fallbacks"] == {}
    counts = event_counts(gov.events)
    # the fallbacks of the QP stages; the certification's events are counted apart
    certification = ("certified", "uncertified")
    stages = {k: v for k, v in counts.items() if k != "qp_failed" and k not in certification}
    assert summary["fallbacks"] == stages
    # every fallback of the QP stages follows a failed hard QP of the same step
    failed_at = [t for t, kind, _ in gov.events if kind == "qp_failed"]
    assert len(failed_at) == len(set(failed_at))
    fallback_at = [
        t for t, kind, _ in gov.events if kind != "qp_failed" and kind not in certification
    ]
    assert sorted(fallback_at) == failed_at
    # a step whose plan the certification rejects applies the certified plan (counted)
    assert summary["certified_fallback_steps"] == counts.get("certified", 0)
    assert summary["uncertified_steps"] == counts.get("uncertified", 0) == 0
    # each failed step counts (at least) its failed hard QP; no failure, no count
    assert summary["qp_failures"] >= len(failed_at)
    assert (summary["qp_failures"] == 0) == (not failed_at)


# ------------------------------------------------------------------------- any motion


@pytest.mark.slow
@settings(
    max_examples=40,  # a 15 % failure rate goes unseen with probability 0.85^40 = 0.15 %
    suppress_health_check=[HealthCheck.too_slow],
)
@given(motions())
def test_constraints_hold_for_any_motion(motion):
    initial, target = motion
    result = run(
        RunConfig("governor-constrained", target_rad=target, initial_rad=initial, duration_s=4.0)
    )
    assert_nominal_governor_run(result)


# ------------------------------------ the unconstrained governor against the PD alone


def test_unconstrained_governor_has_no_constraints(runs):
    result = runs("governor-unconstrained")
    m = result.metrics
    assert m["governor"]["constrained"] is False
    # the plant does not saturate and the QP carries no torque rows: it may exceed
    assert all(v > 0 for v in m["torque_violation_nm"]), m["torque_violation_nm"]
    np.testing.assert_array_equal(result.tau_applied, result.tau_cmd)


def test_unconstrained_governor_reduces_overshoot(runs, paper_step):
    # measured: 14.5 / 3.0 deg against the PD alone's 26.7 / 49.6 deg (joints 1 / 2);
    # 4.7 / 1.1 deg while the unconstrained box was 0.5 rad.
    gov = runs("governor-unconstrained").metrics
    pd = paper_step.metrics
    assert pd["scenario"] == "pd-unconstrained"
    for j in range(2):
        assert gov["overshoot_deg"][j] < pd["overshoot_deg"][j]


def test_unconstrained_governor_raises_peak_torque_as_documented(runs, paper_step):
    """The README's measured finding on the paper's scenario 5.3 (not the paper's claim).

    With nothing binding in the QP, lambda = diag(0.003, 0.01) leaves the increments nearly
    free and the first move overshoots the reference: peak torque rises above PD alone's.
    If this ever fails, the README's "Less torque" paragraph must be re-measured.
    """
    gov = runs("governor-unconstrained").metrics
    pd = paper_step.metrics
    assert gov["governor"]["increment_bound_active_steps"] == 0  # the box never binds
    for j in range(2):
        assert gov["peak_commanded_torque_nm"][j] > pd["peak_commanded_torque_nm"][j]


def test_a_binding_increment_bound_is_what_lowers_unconstrained_torque(paper_step):
    """The paper's torque reduction in 5.3 appears with a binding increment bound."""
    from refgov.simulation import RunConfig, run

    bounded = run(RunConfig("governor-unconstrained", max_increment_rad=0.5)).metrics
    assert bounded["governor"]["increment_bound_active_steps"] > 0
    for j in range(2):
        assert (
            bounded["peak_commanded_torque_nm"][j]
            < paper_step.metrics["peak_commanded_torque_nm"][j]
        )


@pytest.mark.parametrize("scenario", ["governor-unconstrained", "governor-constrained"])
def test_a_binding_increment_bound_holds_on_every_move(scenario):
    """The box rows enter the QP only once a candidate breaks them (or they were near
    active): the applied increments and the whole plans still respect the bound."""
    from refgov.simulation import RunConfig, run

    bound = 0.3
    result = run(RunConfig(scenario, duration_s=1.0, max_increment_rad=bound))
    gov = result.supervisor
    summary = result.metrics["governor"]
    assert summary["increment_bound_applied_steps"] > 0  # it binds on applied moves
    refs = np.asarray(gov.r_log)
    moves = np.diff(np.vstack([result.q[0], refs]), axis=0)
    assert np.abs(moves).max() <= bound + 1e-6
    # the applied steps are those whose applied move is at the bound; the active ones
    # (some planned move at it) include them
    at_bound = np.abs(moves).max(axis=1) >= bound * (1 - 1e-6)
    assert summary["increment_bound_applied_steps"] == int(at_bound.sum())
    assert summary["increment_bound_active_steps"] > summary["increment_bound_applied_steps"]
    assert summary["solver_steps"] > 0  # the closed form broke the box: the QP ran


def test_constrained_governor_keeps_limits_where_pd_does_not(runs, paper_step):
    hi = paper_step.arm.joint_limits_rad[:, 1]
    assert paper_step.q[:, 0].max() > hi[0]  # the PD alone passes q1's 60 deg limit
    result = _constrained(runs, "paper")
    lim = result.arm.joint_limits_rad
    assert np.all(result.q <= lim[:, 1])
    assert np.all(result.q >= lim[:, 0])


# --------------------------------------------------------- starts on and past a limit


@pytest.mark.parametrize(
    ("initial", "target"),
    [
        ((-0.4363323129985824 - 1e-4, 0.0), (-0.74, 0.0)),  # shoulder 0.1 mrad past, held
        ((-0.4363323129985824 - 2e-3, 0.0), (-0.74, 0.0)),  # 2 mrad past
        ((0.0, 2.9670597283903604 + 2e-3), (0.0, 3.27)),  # elbow 2 mrad past its upper
    ],
    ids=["shoulder-0.1mrad", "shoulder-2mrad", "elbow-2mrad"],
)
def test_an_arm_started_past_a_limit_with_the_target_beyond_comes_back_inside(initial, target):
    """The margined bound, not the limit, for an arm past its limit: one relaxed step
    (no reference changes its first sample) and then hard QPs bring it back inside its
    margin, where the target beyond the limit holds it (measured: 1 relaxed step; with
    the bound at the limit itself the arm sat on it, 3 and 22 relaxed steps)."""
    result = run(
        RunConfig("governor-constrained", initial_rad=initial, target_rad=target, duration_s=2.0)
    )
    fallbacks = result.metrics["governor"]["fallbacks"]
    assert set(fallbacks) <= {"relaxed"} and fallbacks.get("relaxed", 0) <= 2, fallbacks
    lim = result.arm.joint_limits_rad
    inside = np.minimum(lim[:, 1] - result.q[-1], result.q[-1] - lim[:, 0])
    assert np.all(inside >= 0.5e-3), inside  # inside the 1 mrad back-off, not on the limit


def test_start_outside_joint_limits(runs):
    result = runs("governor-constrained", (1.0, 1.0), (1.2, 0.0), 3.0)  # q1 = 68.8 deg
    summary = result.metrics["governor"]
    events = [(t, kind) for t, kind, _ in result.supervisor.events]
    lim = result.arm.joint_limits_rad
    assert result.q[0, 0] > lim[0, 1]
    # No reference keeps q1 inside its limit during the first sample (it is already
    # past it), so the hard QP of the first step is infeasible, and so is the relaxed
    # one: the soft QP, the stage that accepts a violation, must plan that step.
    assert events[:2] == [(0.0, "qp_failed"), (0.0, "soft")]
    assert result.supervisor.events[0][2] != ""  # with the solver's status
    # q1 is back inside within the next sample (measured at 0.089 s), so from the
    # second step on dropping the first sample's joint rows is enough: the relaxed QP,
    # which comes before the soft one in the chain, is the stage taken
    inside = np.nonzero(result.q[:, 0] <= lim[0, 1])[0]
    assert inside.size
    back_s = result.t[inside[0]]
    assert SAMPLE_S < back_s <= 2 * SAMPLE_S
    assert events[2:4] == [(SAMPLE_S, "qp_failed"), (SAMPLE_S, "relaxed")]
    # never a shifted plan or a held reference: each failure found a solution
    kinds = {kind for _, kind in events}
    assert kinds <= {"qp_failed", "relaxed", "soft"}, events
    assert summary["qp_failures"] == sum(kind == "qp_failed" for _, kind in events)
    # the failures end once q1 is back inside (within a sample of getting there)
    assert max(t for t, _ in events) <= back_s + SAMPLE_S
    _assert_torque_within_limits(result)
    assert np.all(result.q[-1] <= lim[:, 1] + FRICTION_CREEP_RAD)
    assert np.all(result.q[-1] >= lim[:, 0] - FRICTION_CREEP_RAD)
    # once q1 is back inside its range it stays there
    assert result.q[inside[0] :, 0].max() <= lim[0, 1] + FRICTION_CREEP_RAD


LO, HI = PAPER_LO_RAD, PAPER_HI_RAD


@pytest.mark.parametrize(
    ("initial", "target"),
    [((HI[0], 0.0), (1.25, 1.0)), ((HI[0], -2.5), (1.05, 3.0)), ((0.3, LO[1]), (0.5, -3.2))],
)
def test_a_start_on_a_limit_is_brought_inside(initial, target):
    """An arm started exactly on a limit, in its stiction band, with the elbow's
    reaction on it: it creeps at most 10 um past (measured 5.3 um); once past, the
    governor brings it back inside, and it ends inside its limits."""
    result = run(
        RunConfig("governor-constrained", target_rad=target, initial_rad=initial, duration_s=4.0)
    )
    lim = result.arm.joint_limits_rad
    over = np.maximum(result.q - lim[:, 1], lim[:, 0] - result.q)
    assert over.max() <= 1e-5, over.max(axis=0)
    final = np.maximum(result.q[-1] - lim[:, 1], lim[:, 0] - result.q[-1])
    assert np.all(final <= 0.0), final
    assert max(result.metrics["torque_violation_nm"]) == 0.0


# ------------------------------------------------------------------------ determinism


def test_governor_runs_are_bitwise_deterministic(runs, tmp_path_factory):
    first = _constrained(runs, "paper")
    second = run_in_scratch(tmp_path_factory, RunConfig("governor-constrained"))
    assert mujoco.get_mjcb_control() is None
    a, b = first.arrays(), second.arrays()
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].dtype == b[key].dtype
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_array_equal(first.supervisor.r_log, second.supervisor.r_log)
    np.testing.assert_array_equal(first.supervisor.pred_log, second.supervisor.pred_log)
    assert first.supervisor.events == second.supervisor.events
    for key in ("steps", "qp_failures", "fallbacks", "refinements", "max_active_constraints"):
        assert first.metrics["governor"][key] == second.metrics["governor"][key]


def test_same_config_same_run(arm):
    a = run(RunConfig("governor-constrained", duration_s=1.0, **SWING), arm)
    b = run(RunConfig("governor-constrained", duration_s=1.0, **SWING), arm)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau_cmd, b.tau_cmd)
    assert (
        a.metrics["governor"]["nsl"]["evaluations"] == b.metrics["governor"]["nsl"]["evaluations"]
    )


# -------------------------------------------------------------- property over targets


@pytest.mark.slow
@settings(
    max_examples=8,
    # the per-test fixtures (scratch cwd, callback-leak check) are fine to share
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    q1=st.floats(-0.7, 1.4, allow_nan=False, allow_infinity=False),
    q2=st.floats(-3.1, 3.1, allow_nan=False, allow_infinity=False),
)
def test_constraints_hold_for_any_target(q1, q2):
    result = run(RunConfig("governor-constrained", target_rad=(q1, q2), duration_s=3.0))
    assert mujoco.get_mjcb_control() is None
    assert not result.metrics["diverged"]
    assert result.metrics["governor"]["steps"] == 60
    _assert_torque_within_limits(result)
    violation = joint_violation_rad(result)
    assert np.all(violation <= FRICTION_CREEP_RAD), f"target ({q1}, {q2}): violation {violation}"
    assert result.metrics["governor"]["refinement_cap_steps"] == 0, f"target ({q1}, {q2})"


# ----------------------------------------------------------- the disturbance estimate


DRIFT = np.array([2e-3, -1e-3, 2e-2, -1e-2])  # per sample: rad, rad, rad/s, rad/s
STEPS = 12


def _model_step(linearizer: Linearizer, x: np.ndarray, r_prev: np.ndarray, r: np.ndarray, m: int):
    """The governor's nominal model over one sample, written out: linearised at (x,
    r_prev), the new reference r held for m physics steps (no disturbance)."""
    lin = linearizer.linearize(x, r_prev)
    for _ in range(m):
        x = lin.A_h @ x + lin.B_h @ r + lin.c_h
    return x


def _drive(arm, alpha: float):
    """Run the governor against model + DRIFT; returns (errors (STEPS, 4), governor)."""
    config = RunConfig(
        "governor-constrained",
        target_rad=(0.5, 0.4),
        initial_rad=(0.3, 0.2),
        # the one-sample prediction of the linear model: MPC-NSL's is the simulated
        # plant's (friction included), which this test's "plant" (that model) is not
        prediction="point",
        extra={"disturbance_gain": alpha},
    )
    reference = Step(np.array(config.initial_rad), np.array(config.target_rad))
    gov = build_governor(config, arm, reference)
    model = Linearizer(arm, np.array(config.kp), np.array(config.kd))
    m = round(config.sample_time_s / arm.timestep_s)
    x = np.array([*config.initial_rad, 0.0, 0.0])
    r_prev = x[:2].copy()
    errors = []
    for k in range(STEPS):
        r, _, _ = gov.update(k * config.sample_time_s, x[:2].copy(), x[2:].copy())
        predicted = gov.x_pred.copy()  # its one-sample prediction, v included
        x = _model_step(model, x, r_prev, r, m) + DRIFT  # what the "plant" does
        r_prev = r
        errors.append(x - predicted)
        if np.abs(errors[-1]).max() > 10 * np.abs(DRIFT).max():
            break  # diverging (a wrong update): stop before the states get absurd
    return np.asarray(errors), gov


@pytest.mark.parametrize("alpha", [0.3, 0.5, 1.0])
def test_prediction_error_shrinks_by_one_minus_alpha(arm, alpha):
    errors, gov = _drive(arm, alpha)
    assert len(errors) == STEPS, f"the prediction error grew: {errors[-1]}"
    assert gov.events == []  # every step was a plain solve: the test is about v alone
    # the first prediction knows no drift: its error is the drift itself
    np.testing.assert_allclose(errors[0], DRIFT, rtol=1e-6, atol=1e-9)
    # then e(k+1) = (1 - alpha) e(k): v(k) converges to the drift
    np.testing.assert_allclose(errors[1:], (1 - alpha) * errors[:-1], rtol=1e-4, atol=1e-9)
    # v is updated at the start of every step but the first: STEPS - 1 updates so far
    expected_v = DRIFT * (1 - (1 - alpha) ** (STEPS - 1))
    np.testing.assert_allclose(gov.v, expected_v, rtol=1e-4, atol=1e-9)


def test_without_the_estimate_the_error_stays(arm):
    errors, gov = _drive(arm, 0.0)
    np.testing.assert_array_equal(gov.v, np.zeros(4))
    np.testing.assert_allclose(errors, np.tile(DRIFT, (STEPS, 1)), rtol=1e-6, atol=1e-9)


def test_the_gain_reaches_the_governor_from_the_run_config():
    result = run(RunConfig("governor-constrained", duration_s=0.5, extra={"disturbance_gain": 0.5}))
    gov = result.supervisor
    assert result.metrics["governor"]["disturbance_gain"] == 0.5
    assert gov.settings.disturbance_gain == 0.5
    assert np.abs(gov.v).max() > 0  # the plant differs from the linear model: v moved
