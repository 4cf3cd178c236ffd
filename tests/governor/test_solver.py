"""solve_qp and the solver registry (refgov.governor.solver): every installed backend solves
a tiny QP, an infeasible or non-finite QP is a failed result, an unknown solver names the
installed ones; and solve_qp's own checks of a backend's answer: a result the backend
calls a success is still rejected when its x breaks a row, is not finite or has the
wrong shape."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from refgov.errors import ConfigError
from refgov.governor.solver import (
    FEASIBILITY_TOL,
    available_solvers,
    check_solver,
    solve_qp,
)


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
