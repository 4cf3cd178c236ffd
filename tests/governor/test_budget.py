"""The governor's bounded step (refgov.governor.budget): the solve cap, the budget
(``work_budget`` counted, ``deadline_ms`` on the clock) and a non-finite prediction.

A step never makes more QP solves than ``MAX_SOLVES``, whatever its value, and every QP
is within the row cap (the soft QP sparse); with a budget a step does what fits and the
planning goes on over the next steps, which apply the certified plan meanwhile; a
prediction that overflows holds the reference with its own event (no solve, no shifted
plan); no deadline by default.

The deadline is measured on a clock that only advances with the solves (10 ms each),
so that which steps run out of time does not depend on the machine's load (but for
``test_a_tiny_deadline_applies_the_certified_plan_and_is_counted``, whose 1 us budget is
spent before any unit but a step's first on any machine).
"""

from __future__ import annotations

import dataclasses
import types

import mujoco
import numpy as np
import pytest
import scipy.sparse as sp

import refgov.governor.budget as budget_module
import refgov.governor.fallback as fallback_module
import refgov.governor.governor as governor_module
import refgov.governor.step as step_module
from helpers.governor import governor_with
from refgov.governor.budget import Budget
from refgov.governor.governor import Governor
from refgov.governor.linearization import Linearizer
from refgov.governor.refinement import MAX_ROWS
from refgov.governor.solver import solve_qp
from refgov.simulation import RunConfig, run

# ------------------------------------------------------ the solve cap and the row cap


# the elbow driven against its upper limit: many steps need 4 to 12 solves (measured)
CASE = {"target_rad": (1.0, 3.1), "initial_rad": (0.0, 0.0)}


def _counting_run(monkeypatch, config: RunConfig, solve_s: float | None = None):
    """Run ``config``; return (result, solves per governor step). With ``solve_s``, the
    governor's clock stands still but for ``solve_s`` per QP solve (solve_ms reported
    as that too)."""
    holder: dict[str, Governor] = {}
    per_step: dict[int, int] = {}
    clock = [0.0]

    def counting(P, q, G, h, solver):
        step = len(holder["gov"].t_log)
        per_step[step] = per_step.get(step, 0) + 1
        result = solve_qp(P, q, G, h, solver)
        if solve_s is None:
            return result
        clock[0] += solve_s
        return dataclasses.replace(result, solve_ms=solve_s * 1e3)

    if solve_s is not None:
        # the step's start (governor) and the stages' deadline checks read the same clock
        for module in (governor_module, step_module, fallback_module):
            monkeypatch.setattr(
                module, "time", types.SimpleNamespace(perf_counter=lambda: clock[0])
            )
    result = run(config, supervisor=governor_with(counting, holder))
    return result, per_step


@pytest.mark.parametrize("cap", [3, 5])
def test_no_step_makes_more_solves_than_the_cap(monkeypatch, cap):
    monkeypatch.setattr(fallback_module, "MAX_SOLVES", cap)
    config = RunConfig("governor-constrained", duration_s=1.0, **CASE)
    result, per_step = _counting_run(monkeypatch, config)
    assert max(per_step.values()) == cap  # the cap was reached, and never passed
    gov = result.supervisor
    capped = [e for e in gov.events if f"{cap} QP solves in this step" in e[2]]
    assert capped, gov.events  # a capped step falls back and says why
    assert {kind for _, kind, _ in capped} <= {"shifted", "hold"}


def test_work_per_step_is_bounded():
    """The issue's 1.1 s step: a soft-QP fallback with 182 slacks, dense, 245 ms per
    clarabel solve. Now every QP is within the row cap, a step never exceeds the solve
    cap, and the soft QP is sparse."""
    sizes: list[tuple[int, int, bool]] = []
    holder = {}

    def counting(P, q, G, h, solver):
        sizes.append((len(holder["gov"].t_log), G.shape[0], sp.issparse(G)))
        return solve_qp(P, q, G, h, solver)

    config = RunConfig(
        "governor-constrained",
        target_rad=(-0.64, 2.822),
        initial_rad=(0.197, -2.72),
        duration_s=1.0,
        prediction="point",  # the prediction that needed the soft fallback
    )
    result = run(config, supervisor=governor_with(counting, holder))
    gov = holder["gov"]
    assert gov.summary()["fallbacks"].get("soft", 0) >= 1  # the fallback was exercised
    per_step: dict[int, int] = {}
    for step, rows, _ in sizes:
        per_step[step] = per_step.get(step, 0) + 1
        assert rows <= MAX_ROWS * 2 + 2 * 8  # output rows (+ their slacks) and the box
    assert max(per_step.values()) <= fallback_module.MAX_SOLVES
    soft = [sparse for _, rows, sparse in sizes if sparse]
    assert soft, "the soft stage's QP is built sparse"
    assert result.metrics["governor"]["steps"] == 20


# --------------------------------------------------- the work budget and the deadline


def _units_per_step(monkeypatch, config: RunConfig) -> tuple[object, list[int]]:
    """Run ``config``; return (result, units of work done in each governor step)."""
    per_step: list[int] = []
    charge = Budget.charge
    start = Budget.start

    def spy_start(self, started_s):
        per_step.append(0)
        return start(self, started_s)

    def spy_charge(self, work, duration_ms):
        per_step[-1] += work.units
        return charge(self, work, duration_ms)

    monkeypatch.setattr(Budget, "start", spy_start)
    monkeypatch.setattr(Budget, "charge", spy_charge)
    return run(config), per_step


@pytest.mark.parametrize("budget", [0, 1, 3, 10])
def test_a_work_budget_caps_every_steps_units_and_the_certified_plan_runs_meanwhile(
    monkeypatch, budget
):
    """With a work budget no step does more units than the budget; the planning that
    does not fit goes on over the next steps, which apply the certified plan one sample
    on; the limits hold; and the same config gives the same run (no wall clock)."""
    config = RunConfig("governor-constrained", duration_s=1.0, work_budget=budget, **CASE)
    result, per_step = _units_per_step(monkeypatch, config)
    assert per_step and max(per_step) <= budget, per_step
    gov = result.metrics["governor"]
    assert gov["held_steps"] > 0  # planning spread over steps: the certified plan meanwhile
    assert gov["uncertified_steps"] == 0
    assert max(result.metrics["torque_violation_nm"]) == 0.0
    assert max(result.metrics["joint_violation_rad"]) == 0.0
    again = run(config)
    np.testing.assert_array_equal(again.q, result.q)
    if budget == 0:  # no work at all: the arm holds its initial pose
        np.testing.assert_array_equal(result.q_ref, np.broadcast_to(result.q[0], result.q.shape))


def test_a_bigger_work_budget_tracks_better():
    """The budget buys tracking: the IAE falls as the budget grows, to the unlimited
    governor's (the same plans, planned in one step)."""
    iae = []
    for budget in (2, 10, 40, None):
        result = run(RunConfig("governor-constrained", duration_s=2.0, work_budget=budget))
        iae.append(sum(result.metrics["iae_rad_s"]))
    assert iae[0] > iae[1] > iae[2] >= iae[3] * (1 - 1e-9), iae


def test_the_deadline_pauses_the_planning_between_units(monkeypatch):
    """On a clock that advances only with the QP solves (10 ms each) and a 25 ms
    budget, no step runs a solve that would end past the budget once it has done a
    unit, and the planning goes on over the next steps."""
    clock = [0.0]

    def counting(P, q, G, h, solver):
        clock[0] += 0.010
        return dataclasses.replace(solve_qp(P, q, G, h, solver), solve_ms=10.0)

    fake = types.SimpleNamespace(perf_counter=lambda: clock[0])
    for module in (governor_module, budget_module, step_module, fallback_module):
        monkeypatch.setattr(module, "time", fake)
    starts: list[float] = []
    start = Budget.start

    def spy_start(self, started_s):
        starts.append(started_s)
        return start(self, started_s)

    monkeypatch.setattr(Budget, "start", spy_start)
    config = RunConfig("governor-constrained", duration_s=1.0, deadline_ms=25.0, **CASE)
    result = run(config, supervisor=governor_with(counting))
    ends = [*starts[1:], clock[0]]
    spent = [1e3 * (b - a) for a, b in zip(starts, ends, strict=True)]
    # a step's first unit always runs (so that a long one cannot starve the planning);
    # past it, nothing that would end beyond the budget
    assert max(spent) <= 25.0 + 10.0 + 1e-9, spent
    gov = result.metrics["governor"]
    assert gov["deadline_steps"] > 0 and gov["held_steps"] > 0
    assert max(result.metrics["torque_violation_nm"]) == 0.0


def test_a_tiny_deadline_applies_the_certified_plan_and_is_counted():
    """A budget of 1 us is spent before any unit but a step's first: each step does one
    unit, over its deadline (counted); the planning goes on over the steps, planned far
    ahead, and within 1 s no plan reaches its step, so every step applies the certified
    plan (holding the initial pose)."""
    config = RunConfig("governor-constrained", duration_s=1.0, deadline_ms=1e-3)
    result = run(config)
    gov = result.metrics["governor"]
    assert gov["steps"] == gov["held_steps"] == 20
    assert 0 < gov["deadline_steps"] < 20  # some steps finish a plan (for a later step)
    assert gov["deadline_overruns"] == 20 and gov["overrun_ms"]["max"] > 0.0
    assert gov["uncertified_steps"] == 0 and gov["deadline_ms"] == 1e-3
    np.testing.assert_array_equal(result.q_ref, np.zeros_like(result.q_ref))
    assert max(result.metrics["torque_violation_nm"]) == 0.0
    assert mujoco.get_mjcb_control() is None


def test_no_deadline_by_default():
    result = run(RunConfig("governor-constrained", duration_s=0.5))
    gov = result.metrics["governor"]
    assert gov["deadline_ms"] is None and gov["deadline_steps"] == 0


# ------------------------------------------------------------ a non-finite prediction


# the held step's overflowed prediction is still propagated for the logged prediction
@pytest.mark.filterwarnings("ignore:invalid value encountered in dot:RuntimeWarning")
@pytest.mark.parametrize("gain", [0.0, 0.5])
def test_a_non_finite_prediction_holds_with_its_event(monkeypatch, gain):
    """An unstable linearisation at one step (its state map doubled: the prediction
    overflows over 3000 physics steps): that step holds the reference, says why, and
    calls no solver; the steps around it are solved as usual, also with the disturbance
    estimate on (the overflowed prediction must not reach it)."""
    linearize = Linearizer.linearize
    bad_step = 5
    calls = {"n": 0}

    def unstable(self, x0, r0):
        lin = linearize(self, x0, r0)
        calls["n"] += 1
        if calls["n"] == bad_step + 1:
            return dataclasses.replace(lin, closed=2.0 * lin.closed)
        return lin

    monkeypatch.setattr(Linearizer, "linearize", unstable)
    config = RunConfig("governor-constrained", duration_s=0.5, extra={"disturbance_gain": gain})
    result, per_step = _counting_run(monkeypatch, config)
    gov = result.supervisor
    t_bad = gov.t_log[bad_step]
    assert [(t, kind) for t, kind, _ in gov.events] == [(t_bad, "hold")]
    assert "prediction not finite" in gov.events[0][2]
    assert bad_step not in per_step  # no solver call on it
    r = np.asarray(gov.r_log)
    np.testing.assert_array_equal(r[bad_step], r[bad_step - 1])  # the reference held
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(result.q))
    assert gov.summary()["fallbacks"] == {"hold": 1}
    assert np.all(np.abs(gov.v) < 0.1), gov.v  # a model error (measured 4e-3), not 1e11
