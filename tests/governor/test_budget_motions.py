"""Safety does not depend on time: over random motions, with work budgets from none at
all (every step applies the certified plan) to unlimited, the constrained governor
keeps every torque and joint limit to rounding and applies only certified plans.

The budget is ``work_budget`` (units of work per step), the deterministic twin of
``deadline_ms``: the same code path, so the draws do not depend on the machine's speed.
The motions are the battery's (starts anywhere inside the ranges, targets up to 0.3 rad
beyond them, one in three an elbow swing end to end) on the paper's arm, and random
targets from ``home`` on the 6- and 7-DOF arms. Tracking is not asserted: a small budget
buys a slow arm (``tests/governor/test_budget.py::test_a_bigger_work_budget_tracks_better``).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.checks import JOINT_ROUNDING_RAD, TORQUE_ROUNDING_NM, assert_limits_hold
from helpers.motions import home_targets, motions
from refgov.arm import load_arm
from refgov.simulation import RunConfig, run

BUDGETS = st.sampled_from([0, 1, 2, 5, 20, None])
"""Units of work per step: none at all, one unit, a few, and unlimited (None)."""


def check_certified_run(result) -> None:
    """Every limit kept to rounding, every applied plan certified, nothing diverged."""
    assert_limits_hold(result, torque_nm=TORQUE_ROUNDING_NM, joint_rad=JOINT_ROUNDING_RAD)
    m = result.metrics
    assert not m["diverged"]
    assert np.all(np.isfinite(result.q_ref))
    assert m["governor"]["uncertified_steps"] == 0, m["governor"]["events"][-3:]


def check_battery_motion(motion, budget, duration_s: float) -> None:
    """A run of the paper's arm from ``motion`` = (initial, target) under ``budget``."""
    initial, target = motion
    config = RunConfig(
        "governor-constrained",
        target_rad=target,
        initial_rad=initial,
        duration_s=duration_s,
        work_budget=budget,
    )
    check_certified_run(run(config))


@settings(max_examples=8, suppress_health_check=[HealthCheck.too_slow])
@given(motions(), BUDGETS)
def test_any_budget_keeps_every_limit_on_random_motions(motion, budget):
    check_battery_motion(motion, budget, duration_s=2.0)


@pytest.mark.slow
@settings(max_examples=30, suppress_health_check=[HealthCheck.too_slow])
@given(motions(), BUDGETS)
def test_any_budget_keeps_every_limit_on_more_random_motions(motion, budget):
    check_battery_motion(motion, budget, duration_s=4.0)


ARMS = {name: load_arm(name) for name in ("ur5e", "panda")}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ARMS))
def test_any_budget_keeps_every_limit_on_the_shipped_arms(name):
    @settings(
        max_examples=6,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(home_targets(ARMS[name]), st.sampled_from([0, 2, 10, 30]))
    def check(target, budget):
        config = RunConfig(
            "governor-constrained",
            model=name,
            keyframe="home",
            target_rad=target,
            duration_s=3.0,
            work_budget=budget,
        )
        check_certified_run(run(config, ARMS[name]))

    check()
