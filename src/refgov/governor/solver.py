"""Solve the governor's QP through qpsolvers, with a guarded solver registry.

    minimise 1/2 z' P z + q' z   subject to  G z <= h

Every result is checked: qpsolvers' ``found``, the backend's status where it reports
one, a finite x, and primal feasibility max(G x - h) <= ``FEASIBILITY_TOL`` (rows are
dimensionless). Anything else is a failed solve, returned (never raised) so that the
governor can fall back.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import qpsolvers
import scipy.sparse as sp

from refgov.errors import ConfigError

DEFAULT_SOLVER = "clarabel"
FEASIBILITY_TOL = 1e-6
"""Largest accepted violation of a (dimensionless) constraint row."""


@dataclass(frozen=True)
class QPResult:
    """Outcome of one QP solve.

    Attributes:
        found: the solver succeeded and x passed the checks above.
        status: the backend's status, or why the result was rejected.
        x: the solution (None when not found).
        solve_ms: wall time of the qpsolvers call, ms.
        solver: the backend used.
    """

    found: bool
    status: str
    x: np.ndarray | None
    solve_ms: float
    solver: str


def available_solvers() -> list[str]:
    """qpsolvers backends installed here, in qpsolvers' order."""
    return list(qpsolvers.available_solvers)


def check_solver(name: str) -> str:
    """Return ``name`` if it is an installed qpsolvers backend, else raise ConfigError."""
    if name not in qpsolvers.available_solvers:
        raise ConfigError(
            f"solver {name!r} is not an installed qpsolvers backend: expected one of "
            f"{', '.join(available_solvers()) or '(none installed)'}"
        )
    return name


def _csc(M: np.ndarray) -> sp.csc_matrix:
    """A dense matrix as CSC without scipy's element-wise conversion."""
    rows, cols = M.shape
    indptr = np.arange(0, rows * cols + 1, rows, dtype=np.int32)
    indices = np.tile(np.arange(rows, dtype=np.int32), cols)
    return sp.csc_matrix((np.asfortranarray(M).ravel(order="F"), indices, indptr), shape=M.shape)


def _status(solution: qpsolvers.Solution) -> str:
    extras = solution.extras or {}
    if "status" in extras:
        return str(extras["status"])
    info = extras.get("info")
    if info is not None and hasattr(info, "status"):
        return str(info.status)
    return "found" if solution.found else "not found"


def solve_qp(
    P: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, solver: str
) -> QPResult:
    """Solve the QP with ``solver``; never raises for a solver failure."""
    sparse = solver in qpsolvers.sparse_solvers
    problem = qpsolvers.Problem(
        _csc(P) if sparse else P, q, _csc(G) if sparse else G, h
    )
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # qpsolvers warns on every non-Solved status; the status is recorded instead.
            warnings.simplefilter("ignore")
            solution = qpsolvers.solve_problem(problem, solver=solver)
    except Exception as exc:  # a backend error is a failed solve, not a crash
        return QPResult(
            False, f"error: {type(exc).__name__}: {exc}", None,
            (time.perf_counter() - start) * 1e3, solver,
        )
    solve_ms = (time.perf_counter() - start) * 1e3
    status = _status(solution)
    x = solution.x
    if not solution.found or x is None:
        return QPResult(False, status, None, solve_ms, solver)
    x = np.asarray(x, dtype=float)
    if x.shape != q.shape or not np.all(np.isfinite(x)):
        return QPResult(False, f"{status}; non-finite or mis-shaped x", None, solve_ms, solver)
    residual = float(np.max(G @ x - h)) if h.size else 0.0
    if residual > FEASIBILITY_TOL:
        return QPResult(
            False, f"{status}; infeasible x (max G x - h = {residual:.3g})", None, solve_ms, solver
        )
    return QPResult(True, status, x, solve_ms, solver)
