"""refgov.reference: the desired trajectories (a step, a quintic) and their checks."""

from __future__ import annotations

import numpy as np
import pytest

from refgov.errors import ConfigError
from refgov.reference import Quintic, Step


def test_quintic_boundary_conditions_and_midpoint():
    initial = np.array([0.2, -1.0])
    goal = np.array([1.1, 0.5])
    duration = 1.7
    quintic = Quintic(initial, goal, duration)
    for t_s, q_expected in ((0.0, initial), (duration, goal)):
        q, qd, qdd = quintic.sample(t_s)
        np.testing.assert_allclose(q, q_expected, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(qd, [0.0, 0.0])
        np.testing.assert_array_equal(qdd, [0.0, 0.0])
    # before the start and after the end it rests
    np.testing.assert_allclose(quintic.sample(-0.3)[0], initial, rtol=0, atol=0)
    np.testing.assert_allclose(quintic.sample(duration + 5)[0], goal, rtol=0, atol=0)
    q_mid, qd_mid, qdd_mid = quintic.sample(duration / 2)
    np.testing.assert_allclose(q_mid, (initial + goal) / 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(qd_mid, 15 / 8 * (goal - initial) / duration, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qdd_mid, 0.0, rtol=0, atol=1e-12)
    # velocity and acceleration approach zero continuously at the ends
    for t_s in (1e-4, duration - 1e-4):
        _, qd, qdd = quintic.sample(t_s)
        assert np.all(np.abs(qd) < 1e-6) and np.all(np.abs(qdd) < 1e-1)


def test_quintic_derivatives_are_consistent():
    quintic = Quintic(np.array([0.0, 0.3]), np.array([1.0, -0.7]), 2.0)
    eps = 1e-5
    for t_s in np.linspace(0.05, 1.95, 17):
        q_plus, qd_plus, _ = quintic.sample(t_s + eps)
        q_minus, qd_minus, _ = quintic.sample(t_s - eps)
        _, qd, qdd = quintic.sample(t_s)
        np.testing.assert_allclose((q_plus - q_minus) / (2 * eps), qd, rtol=0, atol=1e-8)
        np.testing.assert_allclose((qd_plus - qd_minus) / (2 * eps), qdd, rtol=0, atol=1e-6)
        np.testing.assert_allclose(
            quintic.positions(np.array([t_s]))[0], quintic.sample(t_s)[0], rtol=0, atol=1e-15
        )


def test_step_reference():
    step = Step(np.array([0.1, 0.2]), np.array([1.0, 1.0]))
    q, qd, qdd = step.sample(0.0)
    np.testing.assert_array_equal(q, [1.0, 1.0])
    np.testing.assert_array_equal(qd, [0.0, 0.0])
    np.testing.assert_array_equal(qdd, [0.0, 0.0])
    np.testing.assert_array_equal(step.sample(-0.01)[0], [0.1, 0.2])
    np.testing.assert_array_equal(
        step.positions(np.array([-1.0, 0.0, 2.0])), [[0.1, 0.2], [1.0, 1.0], [1.0, 1.0]]
    )
    # sample() hands out copies: mutating one does not change the reference
    q[0] = 99.0
    np.testing.assert_array_equal(step.sample(1.0)[0], [1.0, 1.0])
    # after the step, positions() is the goal on every row, shared and read-only
    after = step.positions(np.array([0.5, 1.0, 1.5]))
    np.testing.assert_array_equal(after, [[1.0, 1.0]] * 3)
    assert not after.flags.writeable
    with pytest.raises(ValueError):
        after[0, 0] = 5.0
    np.testing.assert_array_equal(step.positions(np.array([2.0, 3.0, 4.0])), after)


@pytest.mark.parametrize("cls", [Step, Quintic])
def test_reference_rejects_mismatched_or_bad_vectors(cls):
    extra = (1.0,) if cls is Quintic else ()
    with pytest.raises(ConfigError):
        cls(np.zeros(2), np.zeros(3), *extra)
    with pytest.raises(ConfigError):
        cls(np.zeros(2), np.array([0.0, np.nan]), *extra)
