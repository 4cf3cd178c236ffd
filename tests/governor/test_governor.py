"""Tests for the MPC-NSL reference governor (refgov.governor).

End to end (scenario "governor-constrained", torque-saturated plant): over a spread of
targets and initial positions the commanded torque never reaches the saturation, the
joints stay within their limits, and the arm settles at the target or at the nearest
admissible point. Then the pieces: the fallback chain, the linearisation against
MuJoCo, the prediction against a brute-force rollout, the solver registry, determinism,
and a hypothesis property test over targets.

Every governor run is shared through the module-scoped ``runs`` cache.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import governor_with
from refgov.arm import arm_from_model
from refgov.errors import ConfigError
from refgov.governor.constraints import joint_limits, torque_limits
from refgov.governor.linearization import Linearizer
from refgov.governor.prediction import predict
from refgov.governor.solver import (
    FEASIBILITY_TOL,
    QPResult,
    available_solvers,
    check_solver,
    solve_qp,
)
from refgov.simulation import RunConfig, run

KP = np.array([450.0, 60.0])  # paper's PD gains (RunConfig defaults)
KD = np.array([10.0, 0.7])
SAMPLE_S = 0.05  # Ts

JOINT_TOL_RAD = 1e-3
"""Documented tolerance on joint-limit violation, rad.

The governor's prediction model has no Coulomb friction, while the plant models it as
MuJoCo's *soft* ``frictionloss`` constraint: near rest the arm creeps, and the PD's
Coulomb compensation fs sign(qdot) pushes it in the direction of motion. Measured creep
past a limit the governor held exactly: up to 3.5e-4 rad (targets (1.0, 3.1) and
(0.9, -2.96) from (0, -2.5)); with the governor's 1 mrad back-off and its "relaxed"
fallback (first-sample joint rows dropped): up to 2.4e-4 rad on the same cases, 0 on
the others. 1e-3 rad (0.057 deg) bounds that with margin and is far below a real
overshoot (the PD alone passes q1's limit by 0.42 rad)."""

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


# --------------------------------------------------------------------------- helpers


def _run_isolated(tmp_path_factory, config: RunConfig, **kwargs):
    """``run(config)`` in a scratch cwd (module fixtures run before the per-test cwd)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("governor_cwd"))
        result = run(config, **kwargs)
    assert mujoco.get_mjcb_control() is None
    return result


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``runs(scenario, target, initial, duration)`` -> RunResult, each computed once."""
    cache: dict[tuple, object] = {}

    def get(scenario, target=(1.0, 1.0), initial=(0.0, 0.0), duration=5.0):
        key = (scenario, tuple(target), tuple(initial), float(duration))
        if key not in cache:
            cache[key] = _run_isolated(
                tmp_path_factory,
                RunConfig(
                    scenario,
                    target_rad=tuple(target),
                    initial_rad=tuple(initial),
                    duration_s=duration,
                ),
            )
        return cache[key]

    return get


def _constrained(runs, case: str):
    target, initial = CASES[case]
    return runs("governor-constrained", target, initial)


def _mass(arm, q: np.ndarray) -> np.ndarray:
    model = arm.new_model()
    data = mujoco.MjData(model)
    data.qpos[arm.qpos_ids] = q
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    return full[np.ix_(arm.dof_ids, arm.dof_ids)]


def _dead_band(arm, q: np.ndarray) -> np.ndarray:
    """Largest static |r_j - q_j| the PD cannot move at rest at q, rad (see the test)."""
    return np.abs(np.linalg.inv(_mass(arm, q)) / KP[:, None]) @ arm.coulomb_nm


def _random_states(arm, seed: int, count: int):
    """Seeded (x, r): q within the joint range, |qdot| <= 2 rad/s, |r - q| <= 0.5 rad."""
    rng = np.random.default_rng(seed)
    lim = arm.joint_limits_rad
    for _ in range(count):
        q = rng.uniform(lim[:, 0], lim[:, 1])
        qd = rng.uniform(-2.0, 2.0, arm.n)
        r = q + rng.uniform(-0.5, 0.5, arm.n)
        yield np.concatenate([q, qd]), r


def _ideal_loop(h: float, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Computed-torque loop qd+ = qd + K (kp (r - q) - kd qd), q+ = q + h qd+.

    K = h I is the ideal Euler step; K = h (M + h D)^-1 M is MuJoCo's Euler step with its
    implicit joint damping D (MuJoCo's default ``eulerdamp``).
    """
    n = KP.size
    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, n))
    A[n:, :n] = -K * KP[None, :]
    A[n:, n:] = np.eye(n) - K * KD[None, :]
    A[:n, :n] = np.eye(n) + h * A[n:, :n]
    A[:n, n:] = h * A[n:, n:]
    B[n:] = K * KP[None, :]
    B[:n] = h * B[n:]
    return A, B


def _assert_torque_within_limits(result) -> None:
    limit = result.arm.torque_limits_nm
    peak = np.abs(result.tau_cmd).max(axis=0)
    assert np.all(peak <= limit), f"peak commanded torque {peak} N m exceeds limits {limit}"
    # saturation never acts: what the plant applied is what the PD commanded
    assert np.abs(result.tau_applied - result.tau_cmd).max() <= 1e-12
    assert result.metrics["torque_violation_nm"] == [0.0] * result.arm.n


def _joint_violation(result) -> np.ndarray:
    lim = result.arm.joint_limits_rad
    return np.maximum(
        np.maximum(lim[:, 0] - result.q.min(axis=0), result.q.max(axis=0) - lim[:, 1]), 0.0
    )


def _event_counts(events) -> dict[str, int]:
    counts: dict[str, int] = {}
    for _, kind, _ in events:
        counts[kind] = counts.get(kind, 0) + 1
    return counts


# ------------------------------------------------- 1. constrained governor, whole run


@pytest.mark.parametrize("case", list(CASES))
def test_constrained_torque_never_saturates(runs, case):
    result = _constrained(runs, case)
    assert not result.metrics["diverged"]
    _assert_torque_within_limits(result)


@pytest.mark.parametrize("case", list(CASES))
def test_constrained_joint_limits_hold(runs, case):
    result = _constrained(runs, case)
    violation = _joint_violation(result)
    assert np.all(violation <= JOINT_TOL_RAD), f"joint violation {violation} rad"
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
    counts = _event_counts(gov.events)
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


# ------------------------------------- 2. unconstrained governor against the PD alone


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


# -------------------------------------------------------------- 3. infeasible start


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
    assert np.all(result.q[-1] <= lim[:, 1] + JOINT_TOL_RAD)
    assert np.all(result.q[-1] >= lim[:, 0] - JOINT_TOL_RAD)
    # once q1 is back inside its range it stays there
    assert result.q[inside[0] :, 0].max() <= lim[0, 1] + JOINT_TOL_RAD


# ------------------------------------------------------------- 4. the fallback chain


def _failed(solver: str = "clarabel") -> QPResult:
    return QPResult(False, "forced failure (test)", None, 0.0, solver)


def test_every_solve_fails_holds_reference():
    calls = []

    def failing(P, q, G, h, solver):
        calls.append(solver)
        return _failed(solver)

    initial = (0.3, -0.5)
    config = RunConfig("governor-constrained", initial_rad=initial, duration_s=0.5)
    result = run(config, supervisor=governor_with(failing))
    gov = result.supervisor
    steps = 10
    assert len(gov.t_log) == steps
    # every step walks the same chain of QP stages (hard, ..., soft), each failing once
    assert len(calls) % steps == 0 and len(calls) // steps >= 2, len(calls)
    expected = []
    for t in gov.t_log:
        expected += [(t, "qp_failed"), (t, "hold")]
    assert [(t, kind) for t, kind, _ in gov.events] == expected
    assert all(detail for _, _, detail in gov.events)
    summary = gov.summary()
    # at least the hard QP of every step failed, at most every attempt is counted
    assert steps <= summary["qp_failures"] <= len(calls)
    assert summary["fallbacks"] == {"hold": steps}
    # r held at the initial rest position: the arm never moves
    assert np.all(result.q_ref == np.asarray(initial))
    assert np.all(result.q == np.asarray(initial))
    assert mujoco.get_mjcb_control() is None


def test_failures_after_k_calls_shift_previous_plan(runs):
    K = 30
    holder = {}
    calls: list[int] = []  # governor step of each call
    good: dict[int, np.ndarray] = {}  # step -> x of its last successful solve

    def flaky(P, q, G, h, solver):
        step = len(holder["gov"].t_log)
        calls.append(step)
        if len(calls) > K:
            return _failed(solver)
        result = solve_qp(P, q, G, h, solver)
        if result.found:
            good[step] = result.x.copy()
        return result

    # every step must reach the solver: switch off the closed-form shortcut
    config = RunConfig("governor-constrained", duration_s=1.0, extra={"closed_form": False})
    reference = run(config)  # unpatched
    result = run(config, supervisor=governor_with(flaky, holder))
    gov = holder["gov"]
    n, Nu = 2, config.control_horizon
    first_bad = calls[K]  # the step during which the first forced failure happened
    assert 1 <= first_bad < 20, "K must leave good steps before and failing steps after"

    # up to the first failure the run is the unpatched one, bit for bit
    k = first_bad * round(SAMPLE_S / result.arm.timestep_s)
    np.testing.assert_array_equal(result.q[: k + 1], reference.q[: k + 1])
    t_bad = gov.t_log[first_bad]
    assert [e for e in gov.events if e[0] < t_bad] == [
        e for e in reference.supervisor.events if e[0] < t_bad
    ]

    # from then on: every step fails both QPs and shifts the previous plan
    failing_steps = len(gov.t_log) - first_bad
    late = [(t, kind) for t, kind, _ in gov.events if t >= t_bad]
    expected = []
    for t in gov.t_log[first_bad:]:
        expected += [(t, "qp_failed"), (t, "shifted")]
    assert late == expected
    summary = gov.summary()
    counts = _event_counts(gov.events)
    assert summary["fallbacks"].get("shifted", 0) == counts["shifted"] == failing_steps
    # the paper's case itself never fails a QP (measured), so every failure is forced:
    # at least one per failing step (its hard QP), at most every forced call
    assert reference.metrics["governor"]["qp_failures"] == 0
    assert failing_steps <= summary["qp_failures"] <= len(calls) - K

    # the shifted plan: increments dr_1, dr_2, ... of the last good plan, then zeros
    z_last = good[first_bad - 1][: n * Nu].reshape(Nu, n)
    r = np.asarray(gov.r_log)
    for p, step in enumerate(range(first_bad, len(gov.t_log)), start=1):
        expected_dr = z_last[p] if p < Nu else np.zeros(n)
        np.testing.assert_allclose(r[step] - r[step - 1], expected_dr, rtol=0, atol=1e-12)


def test_callback_removed_when_governor_raises():
    def broken(P, q, G, h, solver):
        raise RuntimeError("solver exploded (test)")

    with pytest.raises(RuntimeError, match="solver exploded"):
        run(RunConfig("governor-constrained", duration_s=0.2), supervisor=governor_with(broken))
    assert mujoco.get_mjcb_control() is None


# ------------------------------------------------------------------ 5. linearisation


@pytest.fixture(scope="module")
def linearizer(arm):
    return Linearizer(arm, KP, KD)


def test_skipped_constraint_stages_change_nothing(arm, linearizer):
    """The scratch model switches off collision and constraint stages it has nothing for;
    the linearisation is then the one of the same model with the stages on."""
    dsbl = mujoco.mjtDisableBit
    skipped = int(dsbl.mjDSBL_CONTACT | dsbl.mjDSBL_CONSTRAINT)
    assert linearizer.model.opt.disableflags & skipped == skipped
    assert arm.model.opt.disableflags & skipped == 0  # the plant keeps them
    full = Linearizer(arm, KP, KD)
    full.model.opt.disableflags &= ~skipped
    for x, r in _random_states(arm, seed=31, count=8):
        fast, slow = linearizer.linearize(x, r), full.linearize(x, r)
        np.testing.assert_allclose(fast.closed, slow.closed, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast.torque, slow.torque, rtol=0, atol=1e-9)


def test_scratch_model_drops_joint_limits_keeps_other_constraints(arm):
    """The prediction model has no joint-limit constraint (the rows keep the arm inside
    its range, where that force is zero): with limits only, the stages are skipped; an
    equality constraint keeps them on."""
    model = arm.new_model()
    model.jnt_limited[:] = 1
    limited = arm_from_model(model)
    dsbl = mujoco.mjtDisableBit
    lin = Linearizer(limited, KP, KD)
    assert not lin.model.jnt_limited.any()
    assert limited.model.jnt_limited.all()  # the arm (the plant's model) keeps them
    assert lin.model.opt.disableflags & int(dsbl.mjDSBL_CONSTRAINT)
    spec = mujoco.MjSpec.from_file(str(arm.path))
    spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1="shoulder", name2="elbow", active=False)
    coupled = arm_from_model(spec.compile(), arm.path)
    assert Linearizer(coupled, KP, KD).model.opt.disableflags & int(dsbl.mjDSBL_CONSTRAINT) == 0


def test_prediction_on_a_limit_is_finite_and_the_arm_moves():
    """The Panda started on its joint-4 limit: MuJoCo's limit force is active there, and
    in the prediction model it overflowed the horizon (every step held the reference)."""
    result = run(
        RunConfig(
            "governor-constrained",
            model="panda",
            initial_rad=(0, 0, 0, -0.0698, 0, 0, 0),
            duration_s=2.0,
        )
    )
    gov = result.metrics["governor"]
    assert gov["fallbacks"] == {}
    assert max(result.metrics["torque_violation_nm"]) == 0.0
    assert np.abs(result.metrics["final_admissible_error_rad"]).max() < 1e-3


def test_scratch_model_has_no_friction_and_arm_keeps_it(arm, linearizer, runs):
    paper_fs = [1.519, 0.932]  # the model file's frictionloss (paper's Coulomb levels)
    assert linearizer.model is not arm.model
    np.testing.assert_array_equal(linearizer.model.dof_frictionloss, 0.0)
    np.testing.assert_array_equal(arm.model.dof_frictionloss[arm.dof_ids], paper_fs)
    assert np.all(arm.model.actuator_ctrllimited[arm.actuator_ids])
    linearizer.linearize(np.array([0.3, -0.2, 0.5, -1.0]), np.array([0.4, 0.1]))
    np.testing.assert_array_equal(arm.model.dof_frictionloss[arm.dof_ids], paper_fs)
    # a governor run leaves its arm (the plant's and the PD's model) untouched too
    result = _constrained(runs, "paper")
    np.testing.assert_array_equal(result.arm.model.dof_frictionloss[arm.dof_ids], paper_fs)
    np.testing.assert_array_equal(result.arm.coulomb_nm, paper_fs)
    gov_model = result.supervisor.linearizer.model
    assert gov_model is not result.arm.model
    np.testing.assert_array_equal(gov_model.dof_frictionloss, 0.0)


def test_torque_jacobians_match_finite_differences(arm, linearizer):
    eps = 1e-6
    for x, r in _random_states(arm, seed=11, count=12):
        lin = linearizer.linearize(x, r)
        mass = _mass(arm, x[:2])
        # T_r = M(q) Kp: column c of M scaled by kp_c. mjd_inverseFD differences the
        # (qacc-linear) inverse dynamics with step 1e-6, so only rounding enters: about
        # 2e-16 |tau| / 1e-6; measured <= 2.2e-8 relative. Bound 1e-6 relative.
        assert np.abs(lin.T_r - mass * KP[None, :]).max() <= 1e-6 * np.abs(mass * KP).max()
        # T_x against central differences of the torque map, column by column.
        # mjd_inverseFD uses forward differences (truncation ~ eps |d2 tau / dx2|);
        # measured <= 2.3e-6 relative here, 1.6e-5 at other seeded states (the q2
        # column, where M(q) curves). Bound 1e-4 relative.
        fd = np.empty((2, 4))
        for c in range(4):
            e = np.zeros(4)
            e[c] = eps
            fd[:, c] = (linearizer.torque(x + e, r) - linearizer.torque(x - e, r)) / (2 * eps)
        rel = np.abs(lin.T_x - fd).max(axis=0) / np.abs(fd).max(axis=0)
        assert np.all(rel <= 1e-4), rel
        # the affine torque model is exact at the linearisation point
        tau = lin.T_x @ x + lin.T_r @ r + lin.t_c
        np.testing.assert_allclose(tau, linearizer.torque(x, r), rtol=1e-12, atol=1e-9)


def test_one_step_model_matches_mj_step(arm, linearizer):
    model = linearizer.model  # frictionless, unsaturated: what the model claims to be
    data = mujoco.MjData(model)
    rng = np.random.default_rng(5)

    def step(x, r):
        data.qpos[arm.qpos_ids] = x[:2]
        data.qvel[arm.dof_ids] = x[2:]
        data.ctrl[arm.actuator_ids] = linearizer.torque(x, r) / arm.gear
        data.time = 0.0
        mujoco.mj_step(model, data)
        return np.concatenate([data.qpos[arm.qpos_ids], data.qvel[arm.dof_ids]])

    for x, r in _random_states(arm, seed=7, count=10):
        lin = linearizer.linearize(x, r)
        # exact at the linearisation point (c_h is defined by it)
        assert np.abs(step(x, r) - (lin.A_h @ x + lin.B_h @ r + lin.c_h)).max() <= 1e-12
        dx, dr = rng.normal(size=4), rng.normal(size=2)
        for s in (1e-1, 1e-2, 1e-3, 1e-4):
            xs, rs = x + s * dx, r + s * dr
            error = np.abs(step(xs, rs) - (lin.A_h @ xs + lin.B_h @ rs + lin.c_h)).max()
            # error <= a s + b s^2. First order: a = 1e-5, the accuracy of the forward-
            # difference Jacobians (step 1e-6); measured a <= 1.4e-6 over 100 states. A
            # Jacobian wrong by more than 1e-5 fails at small s. Second order: the step's
            # curvature (h^2 times derivatives of M^-1(q) and the bias); measured
            # b <= 9.7e-4 over 100 states (4.1e-4 on these); bound 5e-3.
            assert error <= 1e-5 * s + 5e-3 * s**2, (s, error)


def test_closed_loop_is_ideal_computed_torque_with_explicit_euler(arm):
    # With MuJoCo's implicit Euler damping switched off, the closed loop is exactly the
    # ideal computed-torque loop, up to the forward differences (step 1e-6) of
    # mjd_transitionFD / mjd_inverseFD. Measured deviation <= 3.2e-7 here (4.7e-7 at
    # other seeded states); bound 1e-6.
    model = arm.new_model()
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    explicit = arm_from_model(model, arm.path)
    lin_er = Linearizer(explicit, KP, KD)
    A, B = _ideal_loop(arm.timestep_s, arm.timestep_s * np.eye(2))
    for x, r in _random_states(arm, seed=3, count=10):
        for xx, rr in ((x, r), (np.concatenate([x[:2], [0.0, 0.0]]), x[:2])):
            lin = lin_er.linearize(xx, rr)
            assert np.abs(lin.A_h - A).max() <= 1e-6
            assert np.abs(lin.B_h - B).max() <= 1e-6


def test_closed_loop_is_computed_torque_with_mujoco_damping(arm, linearizer):
    # The paper's model (default eulerdamp): MuJoCo integrates joint damping implicitly,
    # so the ideal step becomes qd+ = qd + h (M + h D)^-1 M a. The naive h a differs by
    # ~4e-4 here (h D / M = 0.46 % on joint 2); the damped ideal matches to <= 5.1e-7
    # (B_h at any state; A_h at rest with r = q, away from the d M / d q terms). Bound 1e-6.
    h = arm.timestep_s
    D = np.diag(arm.viscous_nms)
    for x, r in _random_states(arm, seed=4, count=10):
        mass = _mass(arm, x[:2])
        A, B = _ideal_loop(h, h * np.linalg.solve(mass + h * D, mass))
        assert np.abs(linearizer.linearize(x, r).B_h - B).max() <= 1e-6
        rest = linearizer.linearize(np.concatenate([x[:2], [0.0, 0.0]]), x[:2])
        assert np.abs(rest.A_h - A).max() <= 1e-6
        assert np.abs(rest.B_h - B).max() <= 1e-6
        # ... and the implicit damping is really there (measured 4.4e-4 from h I)
        naive_A, _ = _ideal_loop(h, h * np.eye(2))
        assert np.abs(rest.A_h - naive_A).max() > 1e-5


# --------------------------------------------------------------------- 6. prediction


def _brute_force(lin, x0, refs, v, m):
    """Roll the linear model out step by step: (outputs (Np, m, 2n), states (Np+1, nx)).

    Inside sample i, x(i, j) = (j steps of the model from X_i) + (j / m) v, and
    X_{i+1} = (m steps) + v, as the prediction's docstring defines the disturbance.
    """
    Np, n = refs.shape
    out = np.empty((Np, m, 2 * n))
    states = [x0.copy()]
    X = x0.copy()
    for i in range(Np):
        xl = X.copy()
        for j in range(m):
            xj = xl + (j / m) * v
            out[i, j, :n] = xj[:n]
            out[i, j, n:] = lin.T_x @ xj + lin.T_r @ refs[i] + lin.t_c
            xl = lin.A_h @ xl + lin.B_h @ refs[i] + lin.c_h
        X = xl + v
        states.append(X.copy())
    return out, np.asarray(states)


@pytest.fixture(scope="module")
def prediction_cases(arm, linearizer):
    """Seeded (prediction, lin, x0, z, v) at a few states, Np = 60, Nu = 4, m = 50."""
    rng = np.random.default_rng(21)
    cases = []
    for k, (x, r) in enumerate(_random_states(arm, seed=20, count=4)):
        lin = linearizer.linearize(x, r)
        v = np.zeros(4) if k == 0 else rng.normal(size=4) * 1e-3
        p = predict(lin, x0=x, r_prev=r, v=v, substeps=50, horizon=60, control_horizon=4)
        z = rng.uniform(-0.3, 0.3, 8)
        cases.append((p, lin, x, z, v))
    return cases


def test_prediction_matches_brute_force_rollout(prediction_cases):
    for p, lin, x0, z, v in prediction_cases:
        out, states = _brute_force(lin, x0, p.references(z), v, p.substeps)
        # ~3000 chained one-step products each add ~2e-16 relative; measured <= 6e-13
        # relative per channel. Bound 1e-10: an off-by-one physics step gives ~1e-3.
        scale = np.abs(out).max(axis=(0, 1))
        rel = np.abs(p.outputs(z) - out).max(axis=(0, 1)) / scale
        assert np.all(rel <= 1e-10), rel
        rel_x = np.abs(p.states(z) - states).max(axis=0) / np.abs(states).max(axis=0)
        assert np.all(rel_x <= 1e-10), rel_x


def test_prediction_rows_agree_with_outputs(prediction_cases):
    rng = np.random.default_rng(9)
    for p, _, _, z, _ in prediction_cases:
        out = p.outputs(z)
        i = rng.integers(0, p.horizon, 200)
        j = rng.integers(0, p.substeps, 200)
        y = rng.integers(0, 4, 200)
        g, G = p.rows(i, j, y)
        # same numbers through different products: rounding only (measured 4e-16 rel)
        assert np.abs(g + G @ z - out[i, j, y]).max() <= 1e-12 * np.abs(out).max()
        # and g is the value at z = 0
        assert np.abs(g - p.outputs(np.zeros_like(z))[i, j, y]).max() <= 1e-12 * np.abs(out).max()


def test_bound_rows_and_excess_agree(arm, prediction_cases):
    """A bound's rows (G, h) at every physics step give, at their worst step per sample,
    the scaled excess that :meth:`OutputBound.excess` reports from the outputs."""
    bounds = [
        joint_limits(2, arm.joint_limits_rad),
        torque_limits(2, arm.torque_limits_nm, arm.coulomb_nm),
    ]
    for p, _, _, z, _ in prediction_cases:
        Y = p.outputs_by_step(z)  # (m, ny, Np)
        m, Np = p.substeps, p.horizon
        for bound in bounds:
            excess = bound.excess(Y.max(axis=0), Y.min(axis=0))  # (2k, Np)
            for col in range(excess.shape[0]):
                i, j = np.meshgrid(np.arange(Np), np.arange(m), indexing="ij")
                G, h = bound.rows(p, i.ravel(), j.ravel(), np.full(i.size, col))
                worst = (G @ z - h).reshape(Np, m).max(axis=1)
                scale = np.abs(excess[col]).max()
                assert np.abs(worst - excess[col]).max() <= 1e-12 * max(scale, 1.0), (bound, col)


def test_prediction_references_hold_after_nu_moves(prediction_cases):
    for p, _, _, z, _ in prediction_cases:
        dr = z.reshape(p.control_horizon, p.n)
        refs = p.references(z)
        assert refs.shape == (p.horizon, p.n)
        expected = p.r_prev + np.cumsum(dr, axis=0)
        np.testing.assert_allclose(refs[: p.control_horizon], expected, rtol=0, atol=1e-14)
        np.testing.assert_allclose(
            refs[p.control_horizon - 1 :],
            np.broadcast_to(expected[-1], refs[p.control_horizon - 1 :].shape),
            rtol=0,
            atol=1e-14,
        )


def test_prediction_state_zero_is_current_state(prediction_cases):
    for p, _, x0, z, _ in prediction_cases:
        np.testing.assert_array_equal(p.states(z)[0], x0)
        np.testing.assert_array_equal(p.outputs(z)[0, 0, :2], x0[:2])


# ----------------------------------------------------------------------- 7. solvers


def test_unknown_solver_names_installed_ones():
    installed = available_solvers()
    assert {"clarabel", "daqp", "osqp"} <= set(installed)
    with pytest.raises(ConfigError) as info:
        check_solver("nope")
    message = str(info.value)
    assert "'nope'" in message
    for name in installed:
        assert name in message
    assert check_solver("clarabel") == "clarabel"


@pytest.mark.parametrize("solver", available_solvers())
def test_solve_tiny_qp_every_solver(solver):
    # min (x - 1)^2  s.t. x <= 0.5  ->  x = 0.5. Measured |x - 0.5| <= 2.5e-9 (OSQP,
    # Clarabel); bound FEASIBILITY_TOL, the accuracy solve_qp checks for.
    result = solve_qp(
        np.array([[2.0]]), np.array([-2.0]), np.array([[1.0]]), np.array([0.5]), solver
    )
    assert result.found, result.status
    assert result.solver == solver
    assert result.solve_ms >= 0
    assert abs(result.x[0] - 0.5) <= FEASIBILITY_TOL
    # two variables, one active and one inactive constraint: (0.5, -2)
    result = solve_qp(
        np.diag([2.0, 2.0]),
        np.array([-2.0, 4.0]),
        np.array([[1.0, 0.0], [1.0, 1.0]]),
        np.array([0.5, 10.0]),
        solver,
    )
    assert result.found, result.status
    np.testing.assert_allclose(result.x, [0.5, -2.0], rtol=0, atol=FEASIBILITY_TOL)


@pytest.mark.parametrize("solver", available_solvers())
def test_infeasible_qp_is_a_failed_result(solver):
    # x <= -1 and x >= 1
    result = solve_qp(
        np.array([[2.0]]),
        np.array([-2.0]),
        np.array([[1.0], [-1.0]]),
        np.array([-1.0, -1.0]),
        solver,
    )
    assert result.found is False
    assert result.x is None
    assert result.status


@pytest.mark.parametrize("solver", available_solvers())
def test_nan_qp_is_a_failed_result(solver):
    result = solve_qp(
        np.array([[np.nan]]), np.array([-2.0]), np.array([[1.0]]), np.array([0.5]), solver
    )
    assert result.found is False
    assert result.x is None


# ------------------------------------------------------------------- 8. determinism


def test_governor_runs_are_bitwise_deterministic(runs, tmp_path_factory):
    first = _constrained(runs, "paper")
    second = _run_isolated(tmp_path_factory, RunConfig("governor-constrained"))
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


# --------------------------------------------------------- 9. property over targets


@settings(
    max_examples=8,
    deadline=None,
    derandomize=True,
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
    violation = _joint_violation(result)
    assert np.all(violation <= JOINT_TOL_RAD), f"target ({q1}, {q2}): violation {violation}"
    assert result.metrics["governor"]["refinement_cap_steps"] == 0, f"target ({q1}, {q2})"
