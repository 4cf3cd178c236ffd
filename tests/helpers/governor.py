"""A governor with its QP solve replaced, a forced solver failure, and seeded states."""

from __future__ import annotations

import numpy as np

from refgov.governor.solver import QPResult
from refgov.supervisors import build_governor


def governor_with(solve=None, holder: dict | None = None):
    """A supervisor factory: the scenario's governor, its QP solver replaced by ``solve``
    (``solve(P, q, G, h, solver) -> QPResult``) when given, kept in ``holder["gov"]``."""

    def factory(config, arm, reference):
        gov = build_governor(config, arm, reference)
        if solve is not None:
            gov.chain.solve = solve
        if holder is not None:
            holder["gov"] = gov
        return gov

    return factory


def failed_qp(solver: str = "clarabel") -> QPResult:
    """A solve that failed (``found`` False), as a backend reports one."""
    return QPResult(False, "forced failure (test)", None, 0.0, solver)


def failing(P, q, G, h, solver) -> QPResult:
    """A QP solve that always fails."""
    return failed_qp(solver)


def event_counts(events) -> dict[str, int]:
    """How many of the governor's events there are of each kind."""
    counts: dict[str, int] = {}
    for _, kind, _ in events:
        counts[kind] = counts.get(kind, 0) + 1
    return counts


def random_states(arm, seed: int, count: int):
    """Seeded (x, r): q within the joint range, |qdot| <= 2 rad/s, |r - q| <= 0.5 rad."""
    rng = np.random.default_rng(seed)
    lim = arm.joint_limits_rad
    for _ in range(count):
        q = rng.uniform(lim[:, 0], lim[:, 1])
        qd = rng.uniform(-2.0, 2.0, arm.n)
        r = q + rng.uniform(-0.5, 0.5, arm.n)
        yield np.concatenate([q, qd]), r


def joint_ranges(arm) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the arm's joints, an unlimited side at -3 / +3 rad."""
    lim = arm.joint_limits_rad
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -3.0)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], 3.0)
    return lo, hi
