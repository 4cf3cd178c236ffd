"""Per-joint metrics with unequal steps: each joint is judged by its own step.

The hand-made case is the issue's: a goal of (1, 0.1) rad from rest. The property tests
compare the metrics with brute-force definitions over arbitrary trajectories, initial
positions and goals (zero steps and downward steps included).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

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


@settings(max_examples=200, deadline=None, derandomize=True)
@given(trajectories())
def test_settling_time_matches_its_definition(case):
    t, q, initial, goal = case
    assert metrics.settling_time_s(t, q, initial, goal) == _brute_settling(t, q, initial, goal)


@settings(max_examples=200, deadline=None, derandomize=True)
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
