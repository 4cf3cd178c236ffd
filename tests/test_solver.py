"""solve_qp's own checks of a backend's answer: a result the backend calls a success is
still rejected when its x breaks a row, is not finite or has the wrong shape."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from refgov.governor.solver import FEASIBILITY_TOL, solve_qp

# min (x - 1)^2 s.t. x <= 0.5
P, Q, G, H = np.array([[2.0]]), np.array([-2.0]), np.array([[1.0]]), np.array([0.5])


def _backend_answers(monkeypatch, x, found: bool = True) -> None:
    """A backend that reports success (or, with ``found`` False, failure) with the given x."""

    def solve_problem(problem, solver, **kwargs):
        solution = qpsolvers.Solution(problem)
        solution.found = found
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


def test_a_reported_failure_is_a_failure_even_with_an_x_that_holds(monkeypatch):
    """qpsolvers' ``found`` is the backend's verdict: an x that satisfies the rows does not
    overrule a backend that says it failed (its x may be an unconverged iterate)."""
    _backend_answers(monkeypatch, [0.0], found=False)
    result = solve_qp(P, Q, G, H, "clarabel")
    assert result.found is False
    assert result.x is None


def test_a_success_a_thousandth_over_a_row_is_refused(monkeypatch):
    """In the rows' own units (rad, N m) a thousandth over a row is a limit passed: such
    an x is refused whatever the backend says."""
    _backend_answers(monkeypatch, [0.5 + 1e-3])
    result = solve_qp(P, Q, G, H, "clarabel")
    assert result.found is False
    assert "infeasible x" in result.status


def test_a_success_within_the_tolerance_is_taken(monkeypatch):
    _backend_answers(monkeypatch, [0.5 + 0.5 * FEASIBILITY_TOL])
    result = solve_qp(P, Q, G, H, "clarabel")
    assert result.found is True
    np.testing.assert_array_equal(result.x, [0.5 + 0.5 * FEASIBILITY_TOL])


# ---------------------------------------------------------------- the soft QP (qp.assemble)
def test_a_soft_row_that_holds_costs_nothing_and_one_that_cannot_is_relaxed_exactly():
    """Soft rows get slacks s >= 0 priced SLACK_WEIGHT (s + s^2): where the hard optimum
    keeps a row its slack is 0 and the optimum is the hard one; a row no x can keep
    (x >= 1 against the hard box x <= 0.5) is passed by exactly what it must."""
    from refgov.governor.qp import assemble

    box = (np.array([[1.0], [-1.0]]), np.array([0.5, 0.5]))  # |x| <= 0.5, hard
    keeps = (np.array([[1.0]]), np.array([0.8]))  # x <= 0.8: the optimum x = 0.5 keeps it
    cannot = (np.array([[-1.0]]), np.array([-1.0]))  # x >= 1: beyond the box
    for rows, x_expected, slack_expected in (
        ([keeps], 0.5, [0.0]),
        ([keeps, cannot], 0.5, [0.0, 0.5]),
    ):
        Pa, qa, Ga, ha = assemble(P, Q, box, rows, soft=True)
        result = solve_qp(Pa, qa, Ga, ha, "clarabel")
        assert result.found and result.x is not None
        assert result.x[0] == pytest.approx(x_expected, abs=1e-6)
        assert result.x[1:] == pytest.approx(slack_expected, abs=1e-6)
