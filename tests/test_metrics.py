"""refgov.metrics: per-joint metrics with unequal steps, each joint judged by its own step.

The hand-made cases: a goal of (1, 0.1) rad from rest (the issue's), and small arrays
whose overshoot, settling time, violations and IAE are worked out by hand. The property
tests compare the metrics with brute-force definitions over arbitrary trajectories,
initial positions and goals (zero steps and downward steps included).

The settling target (the goal within the range less the governor's back-off), the band
of joints told to stay still, and what a run exceeded: their definitions, a target
beyond a limit on the paper's arm, and still joints on an FR3-class arm with friction.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from helpers.models import FR3
from refgov import metrics
from refgov.simulation import RunConfig, run


def test_settling_band_is_each_joints_own_step():
    t = np.arange(6) * 0.1
    # joint 2's step is 0.1 rad: its band is 2 mrad. At t = 0.2 it is 5 mrad off (inside
    # joint 1's 20 mrad band, outside its own), from t = 0.3 on within 1 mrad.
    q = np.array(
        [
            [0.0, 0.0],
            [0.9, 0.05],
            [1.0, 0.095],
            [1.0, 0.099],
            [1.0, 0.1],
            [1.0, 0.1],
        ]
    )
    settled = metrics.settling_time_s(t, q, np.zeros(2), np.array([1.0, 0.1]))
    assert settled == [pytest.approx(0.2), pytest.approx(0.3)]


def _brute_settling(t, q, initial, goal):
    out = []
    for j in range(q.shape[1]):
        band = max(0.02 * abs(goal[j] - initial[j]), 1e-3)
        inside = np.abs(q[:, j] - goal[j]) <= band
        first = None
        for k in range(len(t)):
            if inside[k:].all():
                first = float(t[k])
                break
        out.append(first)
    return out


def _brute_overshoot(q, initial, goal):
    out = []
    for j in range(q.shape[1]):
        if goal[j] > initial[j]:
            worst = max(q[:, j].max() - goal[j], 0.0)
        elif goal[j] < initial[j]:
            worst = max(goal[j] - q[:, j].min(), 0.0)
        else:
            worst = np.abs(q[:, j] - goal[j]).max()
        out.append(worst)
    return out


angles = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)


@st.composite
def trajectories(draw):
    n = draw(st.integers(1, 3))
    steps = draw(st.integers(2, 40))
    initial = np.array(draw(st.lists(angles, min_size=n, max_size=n)))
    goal = initial.copy()
    for j in range(n):  # some joints do not move at all
        if draw(st.booleans()):
            goal[j] = draw(angles)
    # a trajectory that approaches the goal with wiggles of any size, sometimes exact
    scale = draw(st.sampled_from([1e-4, 1e-3, 1e-2, 0.1]))
    wiggle = draw(arrays(np.float64, (steps, n), elements=st.floats(-1.0, 1.0)))
    decay = np.linspace(1.0, 0.0, steps)[:, None]
    q = goal + (initial - goal) * decay + scale * wiggle
    return np.arange(steps) * 0.01, q, initial, goal


@settings(max_examples=200)
@given(trajectories())
def test_settling_time_matches_its_definition(case):
    t, q, initial, goal = case
    assert metrics.settling_time_s(t, q, initial, goal) == _brute_settling(t, q, initial, goal)


@settings(max_examples=200)
@given(trajectories())
def test_overshoot_matches_its_definition(case):
    _, q, initial, goal = case
    np.testing.assert_allclose(
        metrics.overshoot_rad(q, initial, goal),
        _brute_overshoot(q, initial, goal),
        rtol=0,
        atol=1e-12,
    )


def test_run_settling_times_use_each_joints_band():
    """End to end, with unequal steps: metrics.json's settling times are those of the
    trajectory, each joint against 2 % of its own step."""
    goal = np.array([0.1, 1.0])  # joint 1's band is 2 mrad, joint 2's 20 mrad
    result = run(RunConfig("governor-constrained", target_rad=tuple(goal), duration_s=2.0))
    m = result.metrics
    assert m["settling_time_s"] == _brute_settling(result.t, result.q, np.zeros(2), goal)
    # both settle (measured 0.145 s and 0.239 s), joint 1 in its 2 mrad band
    assert all(s is not None for s in m["settling_time_s"])
    assert np.abs(result.q[-1, 0] - 0.1) <= 0.002


def test_percentiles_of_step_times():
    values = np.arange(1.0, 101.0)  # 1..100 ms
    assert metrics.percentiles(values) == {
        "median": 50.5,
        "p99": pytest.approx(99.01),
        "max": 100.0,
    }
    assert metrics.percentiles([]) == {"median": None, "p99": None, "max": None}


def test_joint_violation_below_and_above_are_each_measured():
    limits = np.array([[-0.5, 1.0], [-2.0, 2.0]])
    # joint 1 only below its lower limit, joint 2 only above its upper one
    q = np.array([[-0.8, 0.0], [0.2, 2.25], [0.9, 1.0]])
    np.testing.assert_allclose(
        metrics.joint_violation_rad(q, limits), [0.3, 0.25], rtol=0, atol=1e-12
    )


def test_iae_on_a_non_uniform_grid():
    # the rectangle rule weights each sample by its own step (a diverged run's last
    # step, or any grid handed to the function)
    t = np.array([0.0, 0.1, 0.5])
    q = np.array([[0.0], [0.5], [1.0]])
    target = np.ones((3, 1))
    # 1.0 * 0.1 + 0.5 * 0.4 + 0.0 * 0.4
    np.testing.assert_allclose(metrics.iae_rad_s(t, q, target), [0.3], rtol=0, atol=1e-12)


def test_overshoot_rad_hand_made():
    q = np.array([[0.0, 0.0, 0.3], [0.5, -0.5, 0.1], [1.2, -1.1, 0.4], [1.0, -0.9, 0.3]])
    initial = np.array([0.0, 0.0, 0.3])
    goal = np.array([1.0, -1.0, 0.3])  # up, down, no step
    np.testing.assert_allclose(
        metrics.overshoot_rad(q, initial, goal), [0.2, 0.1, 0.2], rtol=0, atol=1e-12
    )
    # never past the goal: 0, not negative
    np.testing.assert_array_equal(
        metrics.overshoot_rad(q[:2, :2], initial[:2], goal[:2]), [0.0, 0.0]
    )


def test_settling_time_hand_made():
    t = np.arange(6) * 0.1
    q = np.array(
        [
            [0.0, 0.0, 1.0],
            [0.5, 0.9, 1.0],
            [1.1, 0.99, 1.0],
            [0.99, 1.0, 1.0],
            [1.01, 1.0, 1.0],
            [1.0, 0.5, 1.0],
        ]
    )
    initial = np.array([0.0, 0.0, 1.0])
    goal = np.ones(3)
    # joint 1: last outside the 2 % band at t = 0.2 -> settled at 0.3; joint 2: the last
    # sample is outside -> None; joint 3: no step, inside the 1 mrad floor from the start
    assert metrics.settling_time_s(t, q, initial, goal) == [pytest.approx(0.3), None, 0.0]


def test_joint_violation_hand_made():
    limits = np.array([[-0.5, 1.0], [-2.0, 2.0], [0.0, 1.0]])
    q = np.array([[-0.7, 0.0, 0.2], [1.3, 1.0, 0.8]])
    np.testing.assert_allclose(
        metrics.joint_violation_rad(q, limits), [0.3, 0.0, 0.0], rtol=0, atol=1e-12
    )


def test_torque_violation_hand_made():
    limits = np.array([225.2, 36.4])
    tau = np.array([[100.0, -40.0], [-300.0, 10.0], [225.2, 36.4]])
    np.testing.assert_allclose(
        metrics.torque_violation_nm(tau, limits), [300.0 - 225.2, 40.0 - 36.4], rtol=0, atol=1e-12
    )
    np.testing.assert_array_equal(metrics.torque_violation_nm(tau[2:], limits), [0.0, 0.0])


def test_iae_hand_made():
    t = np.array([0.0, 0.5, 1.0, 1.5])
    q = np.array([[0.0, 1.0], [0.5, 1.0], [1.0, 1.0], [1.0, 2.0]])
    target = np.ones((4, 2))
    # rectangle rule, each sample weighted by the step to the next (last by the previous)
    np.testing.assert_allclose(
        metrics.iae_rad_s(t, q, target), [0.5 * (1.0 + 0.5), 0.5 * 1.0], rtol=0, atol=1e-12
    )


limits_side = st.one_of(st.just(np.inf), st.floats(0.05, 3.0))


@settings(max_examples=200)
@given(
    st.lists(st.tuples(angles, limits_side, limits_side, angles), min_size=1, max_size=4),
    st.sampled_from([0.0, 1e-3]),
)
def test_settling_target_is_the_goal_within_the_range_less_the_margin(rows, margin):
    centre = np.array([r[0] for r in rows])
    limits = np.column_stack([centre - [r[1] for r in rows], centre + [r[2] for r in rows]])
    goal = np.array([r[3] for r in rows])
    target = metrics.settling_target_rad(goal, limits, margin)
    for j in range(len(rows)):
        lo, hi = limits[j, 0] + margin, limits[j, 1] - margin
        if lo <= goal[j] <= hi:
            assert target[j] == goal[j]
        else:
            assert target[j] == (lo if goal[j] < lo else hi)
        assert np.isfinite(target[j])


def test_settling_band_of_moving_and_still_joints():
    initial = np.array([0.0, 0.5, 0.2, -1.0])
    # joint 1 moves 1 rad, joint 2 0.01 rad, joint 3 0.5 mrad (not asked to move), joint 4 not
    target = np.array([1.0, 0.51, 0.2005, -1.0])
    band = metrics.settling_band_rad(initial, target)
    # moving: 2 % of its own move, at least 1 mrad; still: 2 % of the largest move
    np.testing.assert_allclose(band, [0.02, 1e-3, 0.02, 0.02], rtol=1e-12, atol=0)
    # nothing moves: the 1 mrad floor everywhere
    np.testing.assert_array_equal(metrics.settling_band_rad(initial, initial), [1e-3] * 4)


@st.composite
def banded(draw):
    t, q, _, goal = draw(trajectories())
    band = np.array(draw(st.lists(st.floats(1e-4, 0.2), min_size=len(goal), max_size=len(goal))))
    return t, q, goal, band


@settings(max_examples=200)
@given(banded())
def test_settled_at_matches_its_definition(case):
    t, q, target, band = case
    expected = []
    for j in range(q.shape[1]):
        inside = np.abs(q[:, j] - target[j]) <= band[j]
        first = next((float(t[k]) for k in range(len(t)) if inside[k:].all()), None)
        expected.append(first)
    assert metrics.settled_at_s(t, q, target, band) == expected


def test_exceeded_names_each_limit_and_joint_past_the_tolerances():
    names = ("a", "b")
    clean = {"torque_violation_nm": [0.0, 1e-7], "joint_violation_rad": [0.0, 5e-7]}
    assert metrics.exceeded(clean, names) == []
    over = {
        "torque_violation_nm": [1.33, 0.0],
        "joint_violation_rad": [0.0, 0.0591],
        "velocity_violation_rad_s": [0.0, 0.25],
        "contact_steps": 12,
    }
    assert metrics.exceeded(over, names) == [
        "torque commanded over its limit: a by 1.33 N m",
        "joint past its range: b by 0.0591 rad",
        "joint over its speed limit: b by 0.25 rad/s",
        "contact in 12 physics steps",
    ]


def test_a_target_beyond_a_limit_settles_at_the_limit():
    """The comparison's outside-range case: q1's goal 1.3 rad is beyond its 60 deg limit;
    the governor stops it 1 mrad inside (its back-off), and it has settled there."""
    result = run(RunConfig("governor-constrained", target_rad=(1.3, 1.0), duration_s=2.0))
    m = result.metrics
    hi = result.arm.joint_limits_rad[0, 1]
    assert m["settling_target_rad"] == [hi - 1e-3, 1.0]
    # the paper's measure, against the goal itself, calls q1 never settled
    assert m["settling_time_s"][0] is None and m["final_error_rad"][0] > 0.25
    # against the settling target both joints settle, q1 within its band of the limit
    assert all(s is not None and s < 1.0 for s in m["settled_at_s"])
    assert abs(m["final_settling_error_rad"][0]) <= m["settling_band_rad"][0]
    assert m["settling_band_rad"][0] == pytest.approx(0.02 * (hi - 1e-3))
    assert m["limits_exceeded"] is False


def test_joints_told_to_stay_still_settle_within_the_motions_band():
    """FR3-class arm (Coulomb friction): joints 1 and 4 move, the others are told to stay.
    Friction leaves some of them more than the 1 mrad floor off at the end, where the
    paper's measure calls them never settled; their band is 2 % of the largest move."""
    home = (0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853)
    target = (2.0, 0.0, 0.0, -2.5, 0.0, 1.57079, -0.7853)
    model = str(FR3)
    config = RunConfig(
        "governor-constrained", model=model, keyframe="home", target_rad=target, duration_s=3.0
    )
    m = run(config).metrics
    still = [j for j in range(7) if target[j] == home[j]]
    error = np.abs(m["final_settling_error_rad"])
    assert any(m["settling_time_s"][j] is None and error[j] > 1e-3 for j in still), error
    for j in still:
        assert m["settling_band_rad"][j] == pytest.approx(0.02 * 2.0)
        assert m["settled_at_s"][j] is not None
        assert error[j] <= m["settling_band_rad"][j]
