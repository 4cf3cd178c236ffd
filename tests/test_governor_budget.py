"""The governor's bounded step: the solve cap, the real-time budget (``deadline_ms``)
between solves and the fallback it then applies, and a non-finite prediction.

A step never makes more QP solves than ``MAX_SOLVES``, whatever its value; with a
deadline it stops solving before a solve that would end past the budget and applies,
of its candidates, the one least over the rows in the sample it applies; a prediction
that overflows holds the reference with its own event (no solve, no shifted plan).

The deadline is measured on a clock that only advances with the solves (10 ms each),
so that which steps run out of time does not depend on the machine's load.
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest

import refgov.governor.fallback as fallback_module
import refgov.governor.governor as governor_module
import refgov.governor.step as step_module
from helpers import governor_with
from refgov.governor.fallback import FallbackChain
from refgov.governor.governor import Governor
from refgov.governor.linearization import Linearizer
from refgov.governor.solver import solve_qp
from refgov.governor.verify import PlanVerifier
from refgov.simulation import RunConfig, run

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


def test_the_deadline_stops_a_step_between_solves(monkeypatch):
    """25 ms per step, 10 ms per solve: a step makes at most two solves (the third
    would end at 30 ms), and a step that needed more is a deadline step."""
    config = RunConfig("governor-constrained", duration_s=1.0, deadline_ms=25.0, **CASE)
    unlimited, needed = _counting_run(monkeypatch, dataclasses.replace(config, deadline_ms=None))
    assert max(needed.values()) > 2
    result, per_step = _counting_run(monkeypatch, config, solve_s=0.010)
    assert max(per_step.values()) <= 2, per_step
    gov = result.metrics["governor"]
    assert gov["deadline_steps"] >= 1
    assert gov["fallbacks"].get("deadline", 0) == gov["deadline_steps"]
    # the first step that needed three solves is cut (the run is the same up to it)
    first = min(k for k, c in needed.items() if c > 2)
    t_first = result.supervisor.t_log[first]
    deadline_times = [t for t, kind, _ in result.supervisor.events if kind == "deadline"]
    assert deadline_times and deadline_times[0] == t_first
    assert unlimited.metrics["governor"]["deadline_steps"] == 0


def test_the_deadline_fallback_is_the_least_over_the_rows(monkeypatch):
    """Of the candidates (this step's last QP solution, the shifted previous plan,
    holding the reference) the applied one is the least over the rows in its next
    sample, and the choice matters: the candidates differ."""
    choices: list[tuple[list[float], float]] = []
    excess = PlanVerifier.first_sample_excess
    deadline_plan = FallbackChain._deadline_plan
    seen: list[tuple[np.ndarray, float]] = []

    def spy_excess(self, ctx, prediction, z):
        value = excess(self, ctx, prediction, z)
        seen.append((z.copy(), value))
        return value

    def spy_plan(self, ctx, prediction, last, stage):
        seen.clear()
        plan = deadline_plan(self, ctx, prediction, last, stage)
        applied = [value for z, value in seen if np.array_equal(z, plan.z)]
        choices.append(([value for _, value in seen], min(applied)))
        return plan

    monkeypatch.setattr(PlanVerifier, "first_sample_excess", spy_excess)
    monkeypatch.setattr(FallbackChain, "_deadline_plan", spy_plan)
    config = RunConfig("governor-constrained", duration_s=1.0, deadline_ms=25.0, **CASE)
    _counting_run(monkeypatch, config, solve_s=0.010)
    assert choices
    for values, applied in choices:
        assert applied == min(values), (values, applied)
    assert any(max(values) > min(values) for values, _ in choices)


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
