"""MPC-NSL: the nonlinear free response, and the moves' effect linearised along it.

The paper's governor is MPC-NSL (eq. 5, ref. [8]): its prediction splits into a *free*
trajectory and the *forced* increments of the moves. Here the free trajectory is the one
of the *nominal plan* z° (the previous step's plan shifted by one sample, its last move
zero; z° = 0, the reference held, when there is none), and

* its joint angles and PD torques are the **nonlinear** closed loop's: MuJoCo's inverse
  dynamics at the PD's acceleration command (:meth:`Linearizer.torques`) at the
  evaluation steps j = 0, s, 2s, ..., m of every sample that moves, s = ``stride``;
* the effect of z - z° is linearised **along** that trajectory: the torque map
  [T_x, T_r, t_c] is re-evaluated (``mjd_inverseFD``) at the start of every sample where
  the nominal state has moved far from the last linearisation point (a new *segment*).

With the current linearisation's state model Z (the nominal computed-torque loop is
nearly linear and time-invariant: its A_h and B_h barely change along a motion, while the
torque map does; see M-014 in tools/MEASUREMENTS.md), the outputs are

    y(i, j) = H_s Z^j xa_i + d(i, j),    s = seg(i),

H_s = [[I 0 0 0], [T_x, T_r, t_c]_s], and d the nonlinear correction: at every evaluation
step, d = tau_nonlinear(x°(i, j), r°_i) - H_s xa°(i, j) on the torque channels (zero on
the angles), interpolated linearly in j between them. So along z° the prediction is the
nonlinear model's at the evaluation steps; off it, the error is second order in the
distance from the segment's point. What remains inside the next sample is removed by the
governor's exact check (:meth:`refgov.governor.verify.PlanVerifier.verify`), which
evaluates the nonlinear torque at every physics step of the sample it is about to apply.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from refgov.governor.linearization import Linearization, Linearizer
from refgov.governor.prediction import Prediction, row_powers

RELINEARIZE_Q_RAD = 0.05
"""A new segment starts where a nominal joint angle moved more than this from the last
linearisation point."""

RELINEARIZE_QD_RAD_S = 0.5
"""... or a nominal joint velocity moved more than this."""

SKIP_FRACTION = 1.0
"""Nonlinear corrections below this fraction of the torque rows' margin
(:data:`refgov.governor.constraints.TORQUE_MARGIN` times the limit: 0.225 and 0.036 N m on
the paper's arm) are left out of the horizon. Before evaluating a set of states the
free response evaluates the few farthest from their linearisation point (in angle, in
velocity, in both); when their corrections are all below it, so are the others' (the
error of an affine model is second order in that distance), and the set is skipped. The
applied sample is verified to a far smaller tolerance
(:meth:`refgov.governor.verify.PlanVerifier.verify`)."""

MAX_SEGMENTS = 6
"""Most torque linearisations per step (bounded work); later samples share the last.
Along the shifted plan more segments change neither the violations nor the solves
(see M-012); the reference-held free response would need many more (see M-011)."""

NEAR_SAMPLES = 8
"""Samples from the start (at least the moves') evaluated at every stride; later ones at
their start only (the correction is interpolated across them)."""

STRIDE = 25
"""Physics steps between two nonlinear evaluations inside a sample (0, 25, 50 with the
paper's m = 50). The sample about to be applied is verified at every physics step
instead (:meth:`refgov.governor.verify.PlanVerifier.verify`)."""


@dataclass
class FreeResponseInfo:
    """What the nonlinear free response added at one step (for metrics and recording).

    Attributes:
        segment_starts: the samples where the torque map was relinearised (0 first).
        evaluated_samples: how many samples got nonlinear evaluations.
        evaluations: nonlinear torque evaluations (``mj_inverse`` calls).
        max_correction_nm: (n,) the largest |d| per joint: how far the linear free
            response (one linearisation per segment) is from the nonlinear one.
        point_gap_nm: (n,) the largest gap between the nonlinear free torque and the
            single-point linearisation's (the current state's map) at the evaluated
            steps: what ``prediction="point"`` would have got wrong along z°.
    """

    segment_starts: list[int] = field(default_factory=list)
    evaluated_samples: int = 0
    evaluations: int = 0
    max_correction_nm: np.ndarray | None = None
    point_gap_nm: np.ndarray | None = None


def nominal_plan(previous: np.ndarray | None, n: int, nz: int) -> np.ndarray:
    """z°: the previous plan's moves after the first, one sample on; its last move zero.

    The previous plan's first move is already in the held reference, so its moves
    dr_1 .. dr_{Nu-1} are this step's dr_0 .. dr_{Nu-2}. Zeros when there is no plan.
    """
    if previous is None:
        return np.zeros(nz)
    moves = previous.reshape(-1, n)
    return np.concatenate((moves[1:].ravel(), np.zeros(n)))


def probe_order(dq: np.ndarray, dqd: np.ndarray) -> list[int]:
    """The points to evaluate first: farthest from the linearisation point in angle, in
    velocity, and in both together (``dq``, ``dqd``: (P,) distances, L-inf per point)."""
    both = dq / max(float(dq.max()), 1e-300) + dqd / max(float(dqd.max()), 1e-300)
    return list(dict.fromkeys([int(dq.argmax()), int(dqd.argmax()), int(both.argmax())]))


@dataclass
class FreeResponse:
    """Builds the MPC-NSL terms of a prediction (see the module docstring).

    Args:
        linearizer: the governor's scratch model (its nonlinear torque and maps).
        skip_nm: (n,) corrections below this are left out, N m.
    """

    linearizer: Linearizer
    skip_nm: np.ndarray
    _cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = field(
        default_factory=dict, repr=False
    )

    def _weights(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Evaluation steps J (0, s, ..., m) and the hat weights (m, |J|) that
        interpolate values at J linearly onto j = 0..m-1."""
        key = (m, STRIDE)
        if key not in self._cache:
            J = np.unique(np.concatenate((np.arange(0, m, STRIDE), [m])))
            W = np.zeros((m, J.size))
            for j in range(m):
                b = int(np.searchsorted(J, j, side="right"))
                a = b - 1
                w = (j - J[a]) / (J[b] - J[a])
                W[j, a], W[j, b] = 1.0 - w, w
            self._cache[key] = (J, W)
        return self._cache[key]

    def _segments(
        self, xa_nom: np.ndarray, lin: Linearization, n: int
    ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], list[int]]:
        """Where to relinearise the torque map along the nominal samples: (seg (Np,),
        maps, their points [x; r], the first sample of each segment)."""
        nx = 2 * n
        Np = xa_nom.shape[1] - 1
        seg = np.zeros(Np, dtype=int)
        maps = [lin.torque]
        points = [np.concatenate((lin.x0, lin.r0))]
        starts = [0]
        dq = np.abs(xa_nom[:n, :Np] - lin.x0[:n, None]).max(axis=0)
        dqd = np.abs(xa_nom[n:nx, :Np] - lin.x0[n:, None]).max(axis=0)
        if dq.max() <= RELINEARIZE_Q_RAD and dqd.max() <= RELINEARIZE_QD_RAD_S:
            return seg, maps, points, starts  # the common case: one point covers it
        # the settled tail: from the first sample after which the nominal stays within
        # a fifth of the thresholds of its final state, one map at that state covers it
        end = xa_nom[:nx, Np]
        moving = (np.abs(xa_nom[:n, :Np] - end[:n, None]).max(axis=0) > RELINEARIZE_Q_RAD / 5) | (
            np.abs(xa_nom[n:nx, :Np] - end[n:, None]).max(axis=0) > RELINEARIZE_QD_RAD_S / 5
        )
        tail = int(np.flatnonzero(moving)[-1]) + 1 if moving.any() else 0
        # greedy: from each segment's point, jump to the first sample far from it
        X = xa_nom[:nx, :Np]
        thresholds = np.concatenate(
            (np.full(n, RELINEARIZE_Q_RAD), np.full(n, RELINEARIZE_QD_RAD_S))
        )[:, None]
        start, ref = 0, lin.x0
        limit = tail if tail < Np else Np
        while len(maps) < MAX_SEGMENTS - 1:
            far = np.flatnonzero(
                (np.abs(X[:, start + 1 : limit] - ref[:, None]) > thresholds).any(axis=0)
            )
            if not far.size:
                break
            start = start + 1 + int(far[0])
            xr = xa_nom[: nx + n, start].copy()
            maps.append(self.linearizer.torque_map_at(xr))
            points.append(xr)
            starts.append(start)
            seg[start:] = len(maps) - 1
            ref = X[:, start]
        if 0 < tail < Np:  # one map at the final state for the settled tail
            end_far = bool((np.abs(end - ref) > thresholds[:, 0] / 5).any())
            if end_far:
                xr = xa_nom[: nx + n, Np].copy()
                maps.append(self.linearizer.torque_map_at(xr))
                points.append(xr)
                starts.append(tail)
                seg[tail:] = len(maps) - 1
        return seg, maps, points, starts

    def _linear_enough(
        self, xa_nom: np.ndarray, lin: Linearization, info: FreeResponseInfo
    ) -> bool:
        """The cheap test first (most steps: the arm at rest or nearly): when the nominal
        samples stay within one segment and the probes among the sample starts need no
        correction, the current linearisation is the free response (fills ``info``)."""
        n = lin.r0.size
        nx = 2 * n
        X = xa_nom[:nx, 1:]
        dq = np.abs(X[:n] - lin.x0[:n, None]).max(axis=0)
        dqd = np.abs(X[n:] - lin.x0[n:, None]).max(axis=0)
        if dq.max() > RELINEARIZE_Q_RAD or dqd.max() > RELINEARIZE_QD_RAD_S:
            return False
        probes = [1 + p for p in probe_order(dq, dqd)]
        states, refs = xa_nom[:nx, probes].T, xa_nom[nx : nx + n, probes].T
        exact = self.linearizer.torques(states, refs)
        model = np.dot(xa_nom[:, probes].T, lin.torque.T)
        gap = np.abs(exact - model)
        if np.any(gap > self.skip_nm):
            return False
        info.segment_starts = [0]
        info.evaluations = len(probes)
        info.max_correction_nm = gap.max(axis=0)
        info.point_gap_nm = info.max_correction_nm
        return True

    def apply(
        self, prediction: Prediction, lin: Linearization, z_nominal: np.ndarray
    ) -> FreeResponseInfo:
        """Refine ``prediction`` in place (``H2s``, ``seg``, ``offset``, ``Zj``) along z°."""
        n, m, Np = prediction.n, prediction.substeps, prediction.horizon
        nx = 2 * n
        k = nx + n + 1
        info = FreeResponseInfo()
        xa_nom = prediction.augmented(z_nominal)  # (k, Np + 1)
        if self._linear_enough(xa_nom, lin, info):
            prediction.linear_enough = True
            return info
        Z = np.concatenate((lin.closed, _eye(k)[nx:]))
        Zq = row_powers(lin.closed, Z, m + 1)[0].reshape(m + 1, nx, k)  # rows of Z^(j+1)
        # state rows of Z^j for j = 0..m: [I 0 0] then the rows above
        powers = np.concatenate((_eye(k)[None, :nx], Zq), axis=0)
        prediction.Zj = powers[:m]
        seg, maps, points, starts = self._segments(xa_nom, lin, n)
        info.segment_starts = starts
        T = np.asarray(maps)  # (S, n, k)
        pts = np.asarray(points)  # (S, nx + n)

        # nominal states at the evaluation steps J of every sample, sample-major: (P, nx)
        J, W = self._weights(m)
        XJ = np.dot(powers[J].reshape(-1, k), xa_nom[:, :Np])  # (|J| nx, Np)
        X = XJ.reshape(J.size, nx, Np).transpose(2, 0, 1).reshape(-1, nx)
        if prediction.v.any():
            X += np.tile((J / m)[:, None] * prediction.v[None, :], (Np, 1))
        R = np.repeat(xa_nom[nx : nx + n, :Np].T, J.size, axis=0)  # (P, n)
        own = np.repeat(seg, J.size)  # each point's segment
        ref = pts[own] if len(maps) > 1 else pts[0]
        dq = np.abs(X[:, :n] - ref[..., :n]).max(axis=1)
        dqd = np.abs(X[:, n:] - ref[..., n:nx]).max(axis=1)

        def model(idx: np.ndarray) -> np.ndarray:
            """The segments' affine torque at points ``idx``, (len, n)."""
            Tp = T[own[idx]]
            return (
                np.einsum("pck,pk->pc", Tp[:, :, :nx], X[idx])
                + np.einsum("pck,pk->pc", Tp[:, :, nx:-1], R[idx])
                + Tp[:, :, -1]
            )

        probes = np.asarray(probe_order(dq, dqd))
        exact = self.linearizer.torques(X[probes], R[probes])
        d_probe = exact - model(probes)
        ratio = float((np.abs(d_probe) / self.skip_nm).max())
        info.evaluations = len(probes)
        point_exact = [(probes, exact)]
        if ratio > 1.0:
            d = np.zeros((X.shape[0], n))
            d[probes] = d_probe
            # the quadratic scaling of the probes' error: evaluate where it may pass the
            # tolerance (dist >= dist_max / sqrt(ratio)), in angle or in velocity
            cut = float(np.sqrt(1.0 / ratio))
            todo = (dq >= cut * dq.max()) | (dqd >= cut * dqd.max())
            # far samples (after the moves and the near horizon) are evaluated at their
            # start only: their end is the next sample's start (the reference no longer
            # jumps there), and the correction is linear in between
            far = max(prediction.control_horizon, NEAR_SAMPLES)
            grid = todo.reshape(Np, J.size)
            grid[far:, 1:] = False
            grid[Np - 1, -1] |= bool(far < Np)  # the horizon's end has no next sample
            todo[probes] = False
            rest = np.flatnonzero(todo)
            if rest.size:
                exact_rest = self.linearizer.torques(X[rest], R[rest])
                d[rest] = exact_rest - model(rest)
                point_exact.append((rest, exact_rest))
            info.evaluations += int(rest.size)
            if far < Np - 1:
                first = np.arange(far, Np - 1)
                ends = first * J.size + J.size - 1
                nxt = (first + 1) * J.size  # the next sample's start: same state, same r
                done = np.zeros(X.shape[0], dtype=bool)
                done[probes] = True
                done[rest] = True
                have = done[nxt]
                # exact there = d + model at the next start, so d at the end = that - model
                d[ends[have]] = d[nxt[have]] + model(nxt[have]) - model(ends[have])
            D = d.reshape(Np, J.size, n)
            if far < Np:  # inside a far sample, the last included: linear start to end
                w = (J[1:-1] / m)[None, :, None]
                D[far:, 1:-1] = (1 - w) * D[far:, :1] + w * D[far:, -1:]
            info.evaluated_samples = int(np.count_nonzero(np.abs(D).max(axis=(1, 2))))
            offset = np.zeros((m, 2 * n, Np))
            offset[:, n:, :] = (
                np.dot(W, D.transpose(1, 0, 2).reshape(J.size, -1))
                .reshape(m, Np, n)
                .transpose(0, 2, 1)
            )
            prediction.offset = offset
            info.max_correction_nm = np.abs(D).max(axis=(0, 1))
        else:
            info.max_correction_nm = np.abs(d_probe).max(axis=0)
        idx = np.concatenate([i for i, _ in point_exact])
        tau = np.concatenate([e for _, e in point_exact])
        point = X[idx] @ lin.torque[:, :nx].T + R[idx] @ lin.torque[:, nx:-1].T + lin.torque[:, -1]
        info.point_gap_nm = np.abs(tau - point).max(axis=0)

        if len(maps) > 1:  # per-segment output maps: H_s Z^j for j < m, stacked like H2
            H = np.zeros((len(maps), 2 * n, k))
            H[:, :n, :n] = np.eye(n)
            H[:, n:, :] = T
            Zfull = np.concatenate(
                (powers[:m], np.broadcast_to(_eye(k)[nx:], (m, n + 1, k))), axis=1
            )  # Z^j, j < m, (m, k, k)
            H2s = np.dot(H.reshape(-1, k), Zfull.transpose(1, 0, 2).reshape(k, m * k))
            H2s = H2s.reshape(len(maps), 2 * n, m, k).transpose(0, 2, 1, 3)
            H2s = H2s.reshape(len(maps), m * 2 * n, k)
            if prediction.v.any():  # the disturbance enters inside a sample as (j / m) v
                ramp = np.arange(m) / m
                for s_, H_s in enumerate(H):
                    H2s[s_, :, -1] += np.outer(ramp, np.dot(H_s[:, :nx], prediction.v)).ravel()
            prediction.H2s = H2s
            prediction.seg = seg
        prediction.version += 1
        return info


_EYE: dict[int, np.ndarray] = {}


def _eye(k: int) -> np.ndarray:
    """The identity of size k (cached, read-only)."""
    if k not in _EYE:
        eye = np.eye(k)
        eye.setflags(write=False)
        _EYE[k] = eye
    return _EYE[k]
