"""solve_qp's own checks of a backend's answer: a result the backend calls a success is
still rejected when its x breaks a row, is not finite or has the wrong shape."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from refgov.governor.solver import FEASIBILITY_TOL, solve_qp

# min (x - 1)^2 s.t. x <= 0.5
P, Q, G, H = np.array([[2.0]]), np.array([-2.0]), np.array([[1.0]]), np.array([0.5])


def _backend_answers(monkeypatch, x) -> None:
    """A backend that reports success with the given x."""

    def solve_problem(problem, solver, **kwargs):
        solution = qpsolvers.Solution(problem)
        solution.found = True
        solution.x = None if x is None else np.asarray(x, dtype=float)
        solution.extras = {"status": "Solved"}
        return solution

    monkeypatch.setattr(qpsolvers, "solve_problem", solve_problem)


@pytest.mark.parametrize(
    ("x", "reason"),
    [
        ([0.5 + 10 * FEASIBILITY_TOL], "infeasible x"),
        ([np.nan], "non-finite"),
        ([0.5, 0.0], "mis-shaped"),
    ],
    ids=["breaks-a-row", "nan", "wrong-shape"],
)
def test_a_reported_success_is_checked(monkeypatch, x, reason):
    _backend_answers(monkeypatch, x)
    result = solve_qp(P, Q, G, H, "clarabel")
    assert result.found is False
    assert result.x is None
    assert reason in result.status
    assert "Solved" in result.status  # the backend's own word is kept


def test_a_success_within_the_tolerance_is_taken(monkeypatch):
    _backend_answers(monkeypatch, [0.5 + 0.5 * FEASIBILITY_TOL])
    result = solve_qp(P, Q, G, H, "clarabel")
    assert result.found is True
    np.testing.assert_array_equal(result.x, [0.5 + 0.5 * FEASIBILITY_TOL])
