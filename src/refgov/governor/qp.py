"""Build the governor's QP from a prediction: cost, working-set rows, optional slack.

Cost (paper eq. 5, weights per sample):

    J(z) = sum_{i=1..Np} || q_d(t + i Ts) - q_i ||^2_psi + sum_{p<Nu} || dr_p ||^2_lambda

With q_i = f_i + Sq_i z this is 1/2 z' P z + q' z (+ const) with
P = 2 (Sq' Psi Sq + Lambda) and q = -2 Sq' Psi (q_d - f).

Constraints: the increment box |dr_p| <= dr_max, plus the working-set rows of the output
bounds (joint angles and PD torque at chosen physics steps). A soft QP gives every
output row (or those a mask marks) its own slack s_k >= 0 (G_k z - s_k <= h_k) priced
rho (s_k + s_k^2): it violates only the rows that cannot be met, by as little as it can.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from refgov.errors import ConfigError
from refgov.governor.prediction import Prediction

SLACK_WEIGHT = 1e4
"""rho: price of the soft QP's slack (rows are dimensionless)."""


def check_weights(psi: Sequence[float], lam: Sequence[float]) -> None:
    """psi >= 0 and lambda > 0, else ConfigError naming both."""
    if any(p < 0 for p in psi) or any(w <= 0 for w in lam):
        raise ConfigError(
            f"weights psi={list(psi)} lambda={list(lam)}: expected psi >= 0, lambda > 0"
        )


@dataclass(frozen=True)
class CostWeights:
    """psi and lambda laid out for :func:`tracking_cost`, doubled (P = 2 (...)).

    Attributes:
        psi2_rows: 2 psi per row of :meth:`Prediction.angle_rows` (channel-major, samples
            0..Np; sample 0, the current state, weighs nothing), (n (Np+1),).
        lam2: 2 lambda tiled over the moves, (Nu n,).
    """

    psi2_rows: np.ndarray
    lam2: np.ndarray

    @classmethod
    def build(
        cls, psi: Sequence[float], lam: Sequence[float], horizon: int, control_horizon: int
    ) -> CostWeights:
        check_weights(psi, lam)
        w = np.repeat(2.0 * np.asarray(psi, dtype=float)[:, None], horizon + 1, axis=1)
        w[:, 0] = 0.0
        lam2 = np.tile(2.0 * np.asarray(lam, dtype=float), control_horizon)
        return cls(w.reshape(-1), lam2)


def tracking_cost(
    prediction: Prediction,
    q_desired: np.ndarray,
    weights: CostWeights,
    rows: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(P, q) of J(z); ``q_desired`` is (Np+1, n), the target at samples 0..Np (sample 0
    is the current state and weighs nothing). ``rows``: the angle rows (f, S) to use
    instead of the prediction's own (a blend of models, say)."""
    f, S = prediction.angle_rows() if rows is None else rows
    nz = S.shape[1]
    n = prediction.n
    err = f.reshape(n, -1) - q_desired.T  # (n, Np+1): q_free - q_d
    SW = S.T * weights.psi2_rows
    P = np.dot(SW, S)
    P.flat[:: nz + 1] += weights.lam2
    return P, np.dot(SW, err.reshape(-1))


@dataclass
class WorkingSet:
    """Rows (sample i, physics step j, violation column col) kept per output bound."""

    rows: dict[str, np.ndarray] = field(default_factory=dict)
    _keys: dict[str, set[tuple[int, int, int]]] = field(default_factory=dict, repr=False)

    def get(self, name: str) -> np.ndarray:
        return self.rows.get(name, np.zeros((0, 3), dtype=int))

    def add(self, name: str, new: np.ndarray | list[tuple[int, int, int]]) -> int:
        """Append the rows ((k, 3) array or (i, j, col) tuples) not already present, in
        order; return how many."""
        if len(new) == 0:
            return 0
        keys = self._keys.get(name)
        if keys is None:
            keys = {(r[0], r[1], r[2]) for r in self.get(name).tolist()}
            self._keys[name] = keys
        fresh = []
        for row in new.tolist() if isinstance(new, np.ndarray) else new:
            key = (int(row[0]), int(row[1]), int(row[2]))
            if key not in keys:
                keys.add(key)
                fresh.append(key)
        if fresh:
            old = self.rows.get(name)
            block = np.array(fresh, dtype=int)
            self.rows[name] = block if old is None or not len(old) else np.concatenate((old, block))
        return len(fresh)

    def size(self) -> int:
        return int(sum(len(r) for r in self.rows.values()))

    def remove(self, name: str, drop: np.ndarray) -> None:
        """Remove the rows of bound ``name`` at the positions ``drop``."""
        rows = self.get(name)
        keep = np.ones(len(rows), dtype=bool)
        keep[drop] = False
        self.rows[name] = rows[keep]
        self._keys.pop(name, None)  # rebuilt on the next add

    def shifted(self, keep: dict[str, np.ndarray]) -> WorkingSet:
        """The kept rows one governor sample later (i -> i - 1, dropping i = 0)."""
        out = WorkingSet()
        for name, rows in keep.items():
            moved = rows.copy()
            moved[:, 0] -= 1
            out.rows[name] = moved[moved[:, 0] >= 0]
        return out


def assemble(
    P: np.ndarray,
    q: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    output_rows: list[tuple[np.ndarray, np.ndarray]],
    *,
    soft: bool | np.ndarray,
) -> tuple[Any, np.ndarray, Any, np.ndarray]:
    """Stack the QP (P, q, G, h). With ``soft`` every output row gets a slack variable;
    with a boolean mask (one entry per output row) only the rows it marks. A soft QP's P
    and G are scipy sparse CSC matrices; a hard one's dense arrays."""
    G_box, h_box = box
    nz = P.shape[0]
    if output_rows:
        G_out = np.concatenate([g for g, _ in output_rows])
        h_out = np.concatenate([h for _, h in output_rows])
    else:
        G_out = np.zeros((0, nz))
        h_out = np.zeros(0)
    mask = np.full(len(h_out), bool(soft)) if isinstance(soft, bool) else np.asarray(soft)
    if mask.shape != h_out.shape:
        raise ValueError(f"soft mask of shape {mask.shape}: expected {h_out.shape}")
    if not mask.any():
        return P, q, np.concatenate((G_box, G_out)), np.concatenate((h_box, h_out))
    hard, slack = ~mask, mask
    k = int(slack.sum())
    # sparse: the slack blocks are identities, and a dense soft QP is far slower to
    # solve (see M-035)
    eye = sp.identity(k, format="csc")
    P2 = sp.block_diag((sp.csc_matrix(P), 2.0 * SLACK_WEIGHT * eye), format="csc")
    q2 = np.concatenate([q, np.full(k, SLACK_WEIGHT)])
    G = sp.bmat(
        [
            [
                sp.csc_matrix(np.concatenate((G_box, G_out[hard]))),
                sp.csc_matrix((len(h_box) + int(hard.sum()), k)),
            ],
            [sp.csc_matrix(G_out[slack]), -eye],
            [sp.csc_matrix((k, nz)), -eye],
        ],
        format="csc",
    )
    h = np.concatenate([h_box, h_out[hard], h_out[slack], np.zeros(k)])
    return P2, q2, G, h
