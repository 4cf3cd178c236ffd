"""The distance rows: every geom pair the arm can bring into contact stays at least the
minimum distance apart at every physics step of the prediction (:class:`DistanceBound`).

A pair's distance d_p(q) is MuJoCo's (``mj_geomDistance``, :mod:`refgov.collision`),
nonlinear in the joint angles. The rows are its linearisation on the predicted angles,

    d_p(q(i, j)) ~= d_p(qc_i) + J_p(qc_i) (q(i, j) - qc_i) >= d_min + margin,

qc_i the angles at the middle of sample i of the nominal plan
(its error inside a sample is second order in the sample's motion, which the margin
covers; the certification checks the real distance at every physics step), or where a
violating candidate's segment from it meets the bound (:class:`DistanceModel`). q(i, j) is
the prediction's angle output, so the nonlinear corrections of the angles (the simulated
samples of the verification and the certification) carry into the distance rows.

The screening is cheap where the arm is far: a pair's distance changes by at most
sum_i L[p, i] |dq_i| (the levers of :class:`refgov.collision.CollisionPairs`), so from
the distances at the current state a (pair, sample) whose angles stay close enough is
clear without a MuJoCo call. Only the others are evaluated, at the sample's middle,
with their gradient, and the sample's physics steps read the linearisation there.

Pairs that can never come near are left out of the rows (still certified): those whose
distance at the middle of the joint ranges, less the most the joints can move them over
the ranges (levers x half ranges), stays above the rows' bound.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from refgov.collision import CollisionPairs
from refgov.governor.constraints import OutputBound, model_of
from refgov.governor.prediction import Prediction, View

__all__ = [
    "DISTANCE_MARGIN_M",
    "DistanceBound",
    "DistanceModel",
    "distance_limits",
    "middle_angles",
]

DISTANCE_MARGIN_M = 2e-3
"""The rows' back-off from the minimum distance, m: the linearisation's error inside a
sample and the unmodelled friction's effect on the angles."""

CLEAR_M = 1e-3
"""A (pair, sample) whose lower bound is this far above the rows' bound is clear."""

SEEN_M = 1e-4
"""A candidate this far under the rows' bound is a violation the row must see."""

REUSE_RAD = 1e-2
"""A candidate's sample middle this close (rad, every joint) to its row's linearisation
point reads its distances from that linearisation (the error is second order in the
distance: below 1e-4 m on the shipped arms' links)."""

BISECTIONS = 8
"""Bisection steps toward the bound between a safe point and a violating candidate."""


@dataclass(eq=False)
class DistanceModel:
    """The pairs' distances along one step's candidates (shared by a step's bounds).

    A row of pair p in sample i is linearised where its plan was safe: at the nominal
    plan's angles in the middle of sample i (the previous plan one sample on, which
    kept every row), else, once a candidate passes the bound there and that
    linearisation does not see it, at the point between the two where the distance
    reaches the bound (bisection): the row then cuts the candidate off, tangent to the
    bound (as a sequential QP does). Each change bumps :attr:`version`, so the rows
    are built again.

    Attributes:
        collision: the arm's pairs, levers and MuJoCo distances.
        rows: indices into ``collision.pairs`` of the pairs with rows.
        q0, d0: this step's angles and those pairs' distances there.
        nominal: (n, Np) the nominal plan's angles at the middle of each sample this
            step (None: the current angles).
        version: bumped whenever a row's linearisation changes.
        evaluations: distance evaluations (with their gradient) so far.
    """

    collision: CollisionPairs
    rows: np.ndarray
    q0: np.ndarray | None = None
    d0: np.ndarray | None = None
    nominal: np.ndarray | None = None
    version: int = 0
    evaluations: int = 0
    # per (pair, sample): the nominal's evaluation (safe_*) and the rows' linearisation
    _safe: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _row: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _have: np.ndarray | None = field(default=None, repr=False)

    @property
    def levers(self) -> np.ndarray:
        return self.collision.levers[self.rows]

    def start(self, q: np.ndarray) -> np.ndarray:
        """A new step at angles ``q``: the distances there (P,); the old linearisations go."""
        self.q0 = np.asarray(q, dtype=float).copy()
        self.collision.set_configuration(self.q0)
        self.d0 = np.array([self.collision.distance(int(p)) for p in self.rows])
        self.nominal = None
        self._have = None
        self.version += 1
        return self.d0

    def _tables(self, horizon: int) -> None:
        if self._have is not None and self._have.shape[1] == horizon:
            return
        P, n = len(self.rows), self.collision.arm.n

        def table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            return np.zeros((P, horizon)), np.zeros((P, horizon, n)), np.zeros((P, horizon, n))

        self._safe, self._row = table(), table()
        self._have = np.zeros((P, horizon), dtype=bool)

    def _safe_point(self, i: int) -> np.ndarray:
        if self.nominal is not None:
            return self.nominal[:, i]
        if self.q0 is None:
            raise ValueError("DistanceModel.start must come first")
        return self.q0

    def _evaluate(self, p: int, q: np.ndarray, key: object = None) -> tuple[float, np.ndarray]:
        """Row pair p's distance and gradient at ``q`` (``key``: see
        :meth:`refgov.collision.CollisionPairs.set_configuration`)."""
        self.collision.set_configuration(q, key)
        pair = int(self.rows[p])
        d = self.collision.distance(pair)
        self.evaluations += 1
        return d, self.collision.gradient(pair, d)

    def entries(
        self, pairs: np.ndarray, samples: np.ndarray, horizon: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows' linearisations (d (K,), gradient (K, n), point (K, n)) of the
        (pair, sample) given, the nominal's where none was made yet."""
        self._tables(horizon)
        if self._have is None or self._safe is None or self._row is None:  # pragma: no cover
            raise RuntimeError("the linearisation tables are missing")
        missing = ~self._have[pairs, samples]
        if missing.any():
            todo = sorted(set(zip(samples[missing].tolist(), pairs[missing].tolist(), strict=True)))
            for i, p in todo:  # grouped by sample: one placement each
                q = self._safe_point(i)
                d, g = self._evaluate(p, q, ("nominal", id(self.nominal), self.version, i))
                for table in (self._safe, self._row):
                    table[0][p, i], table[1][p, i], table[2][p, i] = d, g, q
                self._have[p, i] = True
        dist, grad, at = self._row
        return dist[pairs, samples], grad[pairs, samples], at[pairs, samples]

    def _boundary(self, p: int, i: int, lo: float, q_bad: np.ndarray) -> None:
        """Linearise pair p of sample i where the distance reaches ``lo`` between the
        safe point and ``q_bad`` (at the safe point when that is not safe either)."""
        if self._safe is None or self._row is None:  # pragma: no cover - after entries()
            raise RuntimeError("the linearisation tables are missing")
        q_safe, d_safe = self._safe[2][p, i], float(self._safe[0][p, i])
        if d_safe > lo:
            a, b = 0.0, 1.0  # d(a) > lo >= d(b) along q_safe + s (q_bad - q_safe)
            pair = int(self.rows[p])
            for _ in range(BISECTIONS):
                s = 0.5 * (a + b)
                self.collision.set_configuration(q_safe + s * (q_bad - q_safe))
                if self.collision.distance(pair) > lo:
                    a = s
                else:
                    b = s
            q = q_safe + a * (q_bad - q_safe)
            d, g = self._evaluate(p, q)
            self._row[0][p, i], self._row[1][p, i], self._row[2][p, i] = d, g, q
        self.version += 1

    def sample_values(self, Q: np.ndarray, lo: np.ndarray) -> np.ndarray:
        """(m, P, Np) the pairs' distances (or lower bounds, where clear) at every
        physics step of the angles ``Q`` (m, n, Np); ``lo`` (P,) the rows' bounds.

        A (pair, sample) is clear by the levers from the current state's distances, or
        from its row's linearisation point (the nominal plan's, computed once a step).
        Else its physics steps read the row's linearisation, where that finds a
        violation (the row then joins and sees it) or the candidate's middle lies within
        :data:`REUSE_RAD` of the row's point; else MuJoCo's distance at the middle and
        its linearisation there. A violated (pair, sample) whose row would not see the
        violation is linearised again on the bound (:meth:`_boundary`)."""
        if self.q0 is None or self.d0 is None:
            raise ValueError("DistanceModel.start must come first")
        m, _, horizon = Q.shape
        levers = self.levers
        Qc = Q[m // 2]  # (n, Np)
        spread = np.abs(Q - Qc[None]).max(axis=0)  # (n, Np)
        bound = self.d0[:, None] - np.dot(levers, np.abs(Q - self.q0[None, :, None]).max(axis=0))
        out = np.repeat(bound[None], m, axis=0)
        pairs, samples = np.nonzero(bound < lo[:, None] + CLEAR_M)
        if not pairs.size:
            return out
        d_r, g_r, q_r = self.entries(pairs, samples, horizon)  # (K,), (K, n), (K, n)
        qc = Qc[:, samples].T  # (K, n)
        moved = np.abs(qc - q_r)
        L = levers[pairs]
        clear = d_r - np.einsum("kn,kn->k", L, moved + spread[:, samples].T)
        steps = Q[:, :, samples].transpose(0, 2, 1)  # (m, K, n)
        values = d_r[None, :] + np.einsum("mkn,kn->mk", steps - q_r[None], g_r)
        bound_lo = lo[pairs]
        sees = values.min(axis=0) < bound_lo - SEEN_M
        far = moved.max(axis=1) > REUSE_RAD
        out[:, pairs, samples] = np.where(clear >= bound_lo + CLEAR_M, clear[None, :], values)
        # the row sees no violation, but the candidate is far from its point: MuJoCo's
        for k in np.flatnonzero((clear < bound_lo + CLEAR_M) & ~sees & far).tolist():
            p, i = int(pairs[k]), int(samples[k])
            self.collision.set_configuration(qc[k])
            pair = int(self.rows[p])
            d = self.collision.distance(pair)
            reach = float(np.dot(L[k], spread[:, i]))
            if d - reach >= bound_lo[k] + CLEAR_M:  # the sample is clear around its middle
                out[:, p, i] = d - reach
                continue
            gradient = self.collision.gradient(pair, d)
            self.evaluations += 1
            truth = d + np.dot(steps[:, k] - qc[k][None, :], gradient)
            out[:, p, i] = truth
            if truth.min() < bound_lo[k] - SEEN_M:  # a violation the row would not see
                self._boundary(p, i, float(bound_lo[k]), qc[k])
        return out


@dataclass(frozen=True)
class DistanceBound(OutputBound):
    """d_p(q(i, j)) >= d_min + :data:`DISTANCE_MARGIN_M` for the row pairs, at any physics
    step of the horizon, on the nominal model's predicted angles (a derived bound;
    module docstring). Only the lower side binds (``hi`` is +inf).

    On the nominal model's predicted angles, or a member vertex's (``distance@s``,
    with a model of its own: its nominal plan's angles differ).

    Attributes:
        distances: the step's distances and linearisations.
        min_distance_m: the distance itself.
    """

    distances: DistanceModel | None = None
    min_distance_m: float = 0.0
    derived: ClassVar[bool] = True

    @property
    def rows_version(self) -> int:
        return 0 if self.distances is None else self.distances.version

    def _pair(self, col: np.ndarray) -> np.ndarray:
        return self._col_channel[col] - int(self.channels[0])

    def values(self, prediction: Any, xa: np.ndarray, outputs: np.ndarray) -> np.ndarray:
        """(m, P, Np) the row pairs' distances at every physics step of the plan whose
        view's outputs (each model's angles, then torques) are ``outputs`` (m, ny, Np)."""
        if self.distances is None:
            raise ValueError("a DistanceBound needs its DistanceModel")
        n = model_of(prediction).n
        first = 2 * n * self.model
        return self.distances.sample_values(outputs[:, first : first + n, :], self.lo)

    def rows(
        self, prediction: View, i: np.ndarray, j: np.ndarray, col: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) for the selected (i, j, col): the linearised distance on its model's
        predicted angles (:meth:`DistanceModel.entries`)."""
        if self.distances is None:
            raise ValueError("a DistanceBound needs its DistanceModel")
        own = model_of(prediction)
        n = own.n
        r = len(i)
        angles = np.tile(np.arange(n), r) + 2 * n * self.model
        g_q, G_q = prediction.rows(np.repeat(i, n), np.repeat(j, n), angles)
        g_q, G_q = g_q.reshape(r, n), G_q.reshape(r, n, -1)
        pairs = self._pair(col)
        d, grad, qc = self.distances.entries(pairs, np.asarray(i), own.horizon)
        g = d + np.einsum("rn,rn->r", grad, g_q - qc)  # the distance at z = 0
        G = np.einsum("rn,rnz->rz", grad, G_q)
        f = self._col_factor[col]
        G *= f[:, None]
        return G, self._col_h[col] - f * g

    def at_start(self, q: np.ndarray) -> DistanceBound:
        """This step's bound: the distances at ``q``; a pair already inside the rows'
        margin (but not closer than the minimum distance) keeps its own distance as the
        bound, as a joint inside its margin does."""
        if self.distances is None:
            raise ValueError("a DistanceBound needs its DistanceModel")
        d0 = self.distances.start(q)
        real = self.min_distance_m
        lo = np.where(d0 < real, self.lo, np.maximum(np.minimum(self.lo, d0), real))
        if np.array_equal(lo, self.lo):
            return self
        return replace(self, lo=lo)


def distance_limits(
    collision: CollisionPairs, min_distance_m: float, first_channel: int
) -> DistanceBound | None:
    """The distance rows of the pairs that can come within the rows' bound in the joint
    ranges, as channels ``first_channel + [0, P)``; None when no pair can."""
    arm = collision.arm
    lim = arm.joint_limits_rad
    finite = np.isfinite(lim).all(axis=1)
    middle = np.where(finite, lim.mean(axis=1), 0.0)
    half = np.where(finite, 0.5 * (lim[:, 1] - lim[:, 0]), np.inf)
    lo_m = min_distance_m + DISTANCE_MARGIN_M
    if not len(collision):
        return None
    d_mid = collision.distances(middle, distmax=1e3)
    with np.errstate(invalid="ignore"):  # 0 * inf: a joint that does not move the pair
        reach = np.nansum(np.where(collision.levers > 0, collision.levers * half, 0.0), axis=1)
    rows = np.flatnonzero(~(d_mid - reach >= lo_m + CLEAR_M))
    if not rows.size:
        return None
    k = rows.size
    return DistanceBound(
        name="distance",
        channels=np.arange(k) + first_channel,
        lo=np.full(k, lo_m),
        hi=np.full(k, np.inf),
        scale=np.ones(k),
        distances=DistanceModel(collision, rows),
        min_distance_m=float(min_distance_m),
    )


def middle_angles(prediction: Prediction, z: np.ndarray) -> np.ndarray:
    """(n, Np) the predicted angles at the middle physics step of each sample of plan
    ``z`` (the state rows of Z^j, angle corrections included)."""
    n, m = prediction.n, prediction.substeps
    j = m // 2
    xa = prediction.augmented(z)[:, : prediction.horizon]
    Q = np.dot(prediction.intra()[j, :n, :], xa)
    if prediction.v.any():
        Q += (j / m) * prediction.v[:n, None]
    if prediction.offset is not None:
        Q += prediction.offset[j, :n, :]
    return Q
