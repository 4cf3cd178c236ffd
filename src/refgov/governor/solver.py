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
from typing import Any

import numpy as np
import qpsolvers
import scipy.sparse as sp

from refgov.errors import ConfigError

DEFAULT_SOLVER = "clarabel"
FEASIBILITY_TOL = 1e-6
"""Largest accepted violation of a (dimensionless) constraint row."""

SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    # OSQP's default tolerances leave violations far above FEASIBILITY_TOL (see M-037).
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
}
"""Backend options passed through qpsolvers, chosen so that results pass the checks."""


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


_INDEX_CACHE: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _csc_checked(M: np.ndarray) -> sp.csc_matrix:
    """A dense matrix as a (fully dense-pattern) CSC matrix, through scipy's constructor."""
    rows, cols = M.shape
    indices, indptr = _dense_pattern(rows, cols)
    return sp.csc_matrix((M.ravel(order="F"), indices, indptr), shape=M.shape)


def _dense_pattern(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    key = (rows, cols)
    if key not in _INDEX_CACHE:
        _INDEX_CACHE[key] = (
            np.tile(np.arange(rows, dtype=np.int32), cols),
            np.arange(0, rows * cols + 1, rows, dtype=np.int32),
        )
    return _INDEX_CACHE[key]


def _csc_fast(M: np.ndarray) -> sp.csc_matrix:
    """Like :func:`_csc_checked` without scipy's O(nnz) format checks (see M-036).

    The pattern is dense and canonical by construction; :func:`_fast_csc_works` verifies
    once per process that this scipy accepts it, else :func:`_csc_checked` is used.
    """
    rows, cols = M.shape
    indices, indptr = _dense_pattern(rows, cols)
    out = sp.csc_matrix.__new__(sp.csc_matrix)
    # the fields scipy's constructor sets, set directly: its private shape and its print
    # limit (Final in the stubs) are what the constructor would set
    out._shape = (rows, cols)  # type: ignore[attr-defined]
    out.data = M.ravel(order="F")
    out.indices = indices
    out.indptr = indptr
    out.maxprint = 50  # type: ignore[misc]
    return out


def _fast_csc_works() -> bool:
    probe = np.arange(6.0).reshape(3, 2)
    try:
        fast = _csc_fast(probe)
        ok = bool(np.array_equal(fast.toarray(), probe)) and fast.has_canonical_format
        fast.check_format(full_check=True)
        return ok and bool(np.array_equal((fast @ np.ones(2)), probe @ np.ones(2)))
    except Exception:
        return False


_csc = _csc_fast if _fast_csc_works() else _csc_checked


def _status(solution: qpsolvers.Solution) -> str:
    extras = solution.extras or {}
    if "status" in extras:
        return str(extras["status"])
    info = extras.get("info")
    if info is not None and hasattr(info, "status"):
        return str(info.status)
    return "found" if solution.found else "not found"


def _as(M: Any, sparse: bool) -> Any:
    """``M`` in the form the backend takes: CSC for sparse backends, dense otherwise."""
    if sp.issparse(M):
        matrix: Any = M  # issparse narrows to scipy's bare SparseABC (no methods in the stubs)
        return matrix.tocsc() if sparse else matrix.toarray()
    return _csc(M) if sparse else M


def solve_qp(P: Any, q: np.ndarray, G: Any, h: np.ndarray, solver: str) -> QPResult:
    """Solve the QP with ``solver``; never raises for a solver failure. ``P`` and ``G``
    may be dense arrays or scipy sparse matrices."""
    sparse = solver in qpsolvers.sparse_solvers
    problem = qpsolvers.Problem(_as(P, sparse), q, _as(G, sparse), h)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # qpsolvers warns on every non-Solved status; the status is recorded instead.
            warnings.simplefilter("ignore")
            solution = qpsolvers.solve_problem(
                problem, solver=solver, **SOLVER_OPTIONS.get(solver, {})
            )
    except Exception as exc:  # a backend error is a failed solve, not a crash
        return QPResult(
            False,
            f"error: {type(exc).__name__}: {exc}",
            None,
            (time.perf_counter() - start) * 1e3,
            solver,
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
