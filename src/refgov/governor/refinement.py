"""The governor's working set: which constraint rows its QP carries, and the screening.

The QP never carries all of its rows (2 ny Np m of them, 24,000 on the paper's arm):
it carries a *working set*. A candidate plan is screened at every physics step of the
horizon; the worst violated step of each (sample, column) joins the working set and the
QP is solved again. Near-active rows are carried to the next step (shifted by one
sample), at most one per (sample, column). The increment box joins the same way: only
the rows a candidate broke or that were near-active.

:class:`Refiner` owns that state between steps; the governor asks it for the rows,
screens candidates with it, and tells it which plan was applied.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from refgov.governor.constraints import (
    JOINT_MARGIN_RAD,
    TORQUE_MARGIN,
    IncrementBound,
    OutputBound,
)
from refgov.governor.prediction import Prediction, View
from refgov.governor.qp import WorkingSet
from refgov.governor.solver import FEASIBILITY_TOL

ACTIVE_TOL = 1e-5
"""A working-set row whose slack is below this (dimensionless) counts as active."""

KEEP_TOL = 0.05
"""Rows within this (dimensionless) distance of their bound are kept for the next step."""

VERIFIED_SLACK = 0.1
"""The applied sample's room: this fraction of each row's margin (0.1 mrad of the 1 mrad
joint back-off, never past the real limit; 0.01 % of a torque limit). Its nonlinear
verification accepts a plan within it: a re-solve would gain little, since near a limit
at rest the friction makes the arm answer the reference less than the model does, and
each re-solve closes only a small part of the gap. The QP's own rows for the applied
sample, and the verification of the next sample (the applied one a step later), use
half of it, so that a plan the QP puts on its rows passes the check with room to spare;
with the same room in both the re-solves need not converge (see M-017)."""

STATE_KINDS = ("joint", "velocity", "distance")
"""Bounds on the state (not the torque): their value at the current physics step (sample
0, step 0) is the measured one, which no reference changes, and the relaxed stage leaves
out their first sample's rows."""

MAX_ROWS = 600
"""Most output rows in one QP (bounded work): a candidate that would need more keeps the
worst rows only. The paper's transients and an arm resting on a limit need far fewer
(see M-034)."""


ROW_KINDS = {"angle": 0, "torque": 1, "increment": 2}
"""The kinds of row :attr:`Refiner.active_rows` counts (its axis 1; axis 2: 0 the lower
side, 1 the upper)."""


class Refiner:
    """The working set of output rows and increment-box rows, and the screening.

    Args:
        n: joints.
        bounds: the output bounds (joint, torque); empty for the unconstrained governor.
        increment: the increment box.
        joint_limits_rad: (n, 2) the real joint limits (the relaxed bound never passes).
    """

    def __init__(
        self,
        n: int,
        bounds: list[OutputBound],
        increment: IncrementBound,
        joint_limits_rad: np.ndarray,
    ) -> None:
        self.n = n
        self.increment = increment
        self.joint_limits_rad = joint_limits_rad
        self.base_bounds = list(bounds)
        self.bounds = self.base_bounds
        # the state's channels: the current value (0, 0) is fixed (see STATE_KINDS)
        joints = [b.channels for b in self.base_bounds if b.kind in STATE_KINDS]
        self.joint_channels = np.concatenate(joints) if joints else None
        self.derived = any(b.derived for b in self.base_bounds)
        # output channel -> (bound, its column for the upper side, its channel count)
        self.channel_col = {
            int(c): (b.name, int(c - b.channels[0]), int(b.channels.size))
            for b in self.base_bounds
            for c in b.channels
        }
        # every model's outputs: 2n channels each (the nominal, then the vertices)
        self.ny = max([2 * n, *(int(b.channels.max()) + 1 for b in self.base_bounds)])
        self.base_limits = channel_limits(self.base_bounds, self.ny)
        self.limits = self.base_limits
        self._set_rooms()
        joint = next((b for b in self.base_bounds if b.name == "joint"), None)
        self._joint_box = (
            None if joint is None else list(zip(joint.lo.tolist(), joint.hi.tolist(), strict=True))
        )
        self.working = WorkingSet()
        self.box_rows: set[int] = set()
        self.active_rows = np.zeros((n, len(ROW_KINDS), 2), dtype=int)
        self._row_cache: dict[str, Any] = {}

    # ------------------------------------------------------------------ the bounds
    def start_step(
        self, q: np.ndarray, shrink: np.ndarray | None = None, qd: np.ndarray | None = None
    ) -> None:
        """This step's bounds: the base bounds, or the joint bounds relaxed to the arm,
        and every bound tightened by ``shrink`` (per output channel, in its unit: the
        measurement noise's effect, :mod:`refgov.governor.uncertainty`).

        An arm at rest a few micro-radians into the 1 mrad margin makes every row of the
        first physics steps infeasible, whatever the reference (each step would then fail
        the hard QP and take the relaxed fallback). The bound used is
        min(max(hi - margin, q), hi): never past the real limit. An arm past its limit
        gets the margined bound (the relaxed stage drops its first sample's rows): a
        bound at the limit itself would hold it there, stuck in its stiction band
        (see M-027). Likewise a joint faster than its speed rows' bound (``qd``) and a
        pair of geoms closer than its distance rows' bound, each within its real limit.
        """
        inside = self._joint_box is None or all(
            lo <= qi <= hi for qi, (lo, hi) in zip(q.tolist(), self._joint_box, strict=True)
        )
        starts = {}
        if self.derived:  # the speed and distance bounds at this step's state
            for bound in self.base_bounds:
                if bound.kind == "velocity" and qd is not None:
                    starts[bound.name] = bound.at_start(qd)
                elif bound.kind == "distance":
                    starts[bound.name] = bound.at_start(q)
            inside = inside and all(
                starts[b.name] is b for b in self.base_bounds if b.name in starts
            )
        if inside and shrink is None:
            if self.bounds is not self.base_bounds:
                self.bounds = self.base_bounds
                self.limits = self.base_limits
                self._set_rooms()
            return
        out = []
        for bound in self.base_bounds:
            if bound.derived:
                out.append(starts.get(bound.name, bound))
                continue
            hi, lo = bound.hi, bound.lo
            if shrink is not None:
                cut = shrink[bound.channels]
                # tightened, but never past the middle of the range
                half = 0.5 * (hi - lo)
                hi, lo = hi - np.minimum(cut, half), lo + np.minimum(cut, half)
            if bound.kind == "joint":
                lim = self.joint_limits_rad
                # inside the margin: the arm's own angle; past the limit: the margined
                # bound again, so that the plan brings it back (the first sample, which
                # no reference can change, goes to the relaxed fallback stage)
                hi = np.where(q > lim[:, 1], hi, np.minimum(np.maximum(hi, q), lim[:, 1]))
                lo = np.where(q < lim[:, 0], lo, np.maximum(np.minimum(lo, q), lim[:, 0]))
            if not (np.array_equal(hi, bound.hi) and np.array_equal(lo, bound.lo)):
                bound = replace(bound, hi=hi, lo=lo)
            out.append(bound)
        self.bounds = out
        self.limits = channel_limits(out, self.ny)
        self._set_rooms()

    def room(self, bound: OutputBound) -> tuple[np.ndarray, np.ndarray]:
        """(upper, lower) room of ``bound``'s channels in the applied sample, in the
        channel's unit (see :data:`VERIFIED_SLACK`)."""
        if bound.kind == "joint":
            lim = self.joint_limits_rad
            with np.errstate(invalid="ignore"):  # an unlimited side: inf - inf
                hi = np.fmin(VERIFIED_SLACK * JOINT_MARGIN_RAD, lim[:, 1] - bound.hi)
                lo = np.fmin(VERIFIED_SLACK * JOINT_MARGIN_RAD, bound.lo - lim[:, 0])
            return np.maximum(hi, 0.0), np.maximum(lo, 0.0)
        room = VERIFIED_SLACK * TORQUE_MARGIN * bound.scale
        return room, room.copy()

    def _set_rooms(self) -> None:
        """The applied sample's rooms: per bound in its rows' (scaled) columns, and as
        limits for the screening of sample 0."""
        self._rooms: dict[str, np.ndarray] = {}
        hi0, lo0 = (a.copy() for a in self.limits)
        for bound in self.bounds:
            up, down = (0.5 * r for r in self.room(bound))  # the QP's half of the room
            self._rooms[bound.name] = np.concatenate((up, down)) / np.concatenate(
                (bound.scale, bound.scale)
            )
            hi0[bound.channels, 0] += up
            lo0[bound.channels, 0] -= down
        self.limits0 = (hi0, lo0)

    # ------------------------------------------------------------------ rows
    def seed_jump_rows(self, prediction: Prediction) -> None:
        """Add the torque rows at the reference jumps (j = 0 of samples 0..Nu-1).

        Right after a jump the PD's torque peaks (the whole new error times M Kp), so in a
        transient these rows are the ones that bind; having them from the first solve
        saves refinements.
        """
        for bound in self.bounds:
            if bound.kind != "torque":
                continue
            cols = range(2 * bound.channels.size)
            self.working.add(
                bound.name, [(i, 0, c) for i in range(prediction.control_horizon) for c in cols]
            )

    def drop_first_sample_joint_rows(self) -> None:
        """The relaxed stage: no joint rows at the first sample (the next Ts), which the
        reference can barely influence."""
        names = [
            b.name for b in self.bounds if b.kind in STATE_KINDS and b.name in self.working.rows
        ]
        if names:
            working = WorkingSet(dict(self.working.rows))
            for name in names:
                rows = working.rows[name]
                working.rows[name] = rows[rows[:, 0] > 0]
            self.working = working

    def output_rows(self, prediction: View) -> list[tuple[np.ndarray, np.ndarray]]:
        """(G, h) of every bound's working-set rows (G z <= h)."""
        return [
            self.rows(prediction, bound)
            for bound in self.bounds
            if self.working.get(bound.name).size
        ]

    def row_samples(self) -> np.ndarray:
        """The sample index i of every row :meth:`output_rows` returns, in its order."""
        parts = [
            self.working.get(bound.name)[:, 0]
            for bound in self.bounds
            if self.working.get(bound.name).size
        ]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=int)

    def row_models(self) -> np.ndarray:
        """The model (0 nominal, s > 0 the set's vertex s) of every row :meth:`output_rows`
        returns, in its order."""
        parts = [
            np.full(len(self.working.get(bound.name)), bound.model)
            for bound in self.bounds
            if self.working.get(bound.name).size
        ]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=int)

    def size(self) -> int:
        """Output rows in the working set."""
        return self.working.size()

    def rows(self, prediction: View, bound: OutputBound) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) of ``bound``'s working-set rows, computing only rows added since last call.

        Within one step the working set only grows by appending, so the rows built for it
        stay valid; a new prediction, a changed prediction (its ``version``) or a
        replaced working set starts the cache afresh.
        """
        rows = self.working.get(bound.name)
        key = (id(prediction), prediction.version, id(self.working), bound.name, bound.rows_version)
        cached = self._row_cache.get(bound.name)
        if cached is not None and cached[0] == key and cached[1] <= len(rows):
            _, done, G, h = cached
            if done < len(rows):
                G_new, h_new = self._bound_rows(prediction, bound, rows[done:])
                G, h = np.concatenate((G, G_new)), np.concatenate((h, h_new))
        else:
            G, h = self._bound_rows(prediction, bound, rows)
        self._row_cache[bound.name] = (key, len(rows), G, h)
        return G, h

    def _bound_rows(
        self, prediction: View, bound: OutputBound, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``bound.rows`` of (i, j, col) ``rows``, the applied sample's (i = 0) with its
        room (:data:`VERIFIED_SLACK`)."""
        G, h = bound.rows(prediction, *rows.T)
        first = rows[:, 0] == 0
        if first.any():
            h = h + np.where(first, self._rooms[bound.name][rows[:, 2]], 0.0)
        return G, h

    def box_subset(
        self, box: tuple[np.ndarray, np.ndarray], have_rows: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """The box rows in the QP: those a candidate broke or that were near-active (the
        whole box if the QP would otherwise have no constraint at all)."""
        G_box, h_box = box
        if not self.box_rows:
            return (G_box[:0], h_box[:0]) if have_rows else box
        idx = sorted(self.box_rows)
        return G_box[idx], h_box[idx]

    # ------------------------------------------------------------------ screening
    def screen(
        self,
        prediction: View,
        z: np.ndarray,
        skip_first: bool,
        xa: np.ndarray | None = None,
    ) -> tuple[int, int]:
        """Check ``z`` against the increment box and at every physics step; add the broken
        box rows and the worst violated step per sample and column to the QP's rows.
        Returns (violated box rows and (sample, column) pairs, new rows).

        A violated row may already be in the working set (a QP enforces it, a closed-form
        candidate does not), so "no new rows" does not mean "feasible": use the first count.
        Rows beyond :data:`MAX_ROWS` are not added (the worst ones are kept).
        """
        violated = added = 0
        over = self.increment.broken(z)
        if over.size:  # the increment box, whose rows also join the QP when broken
            nz = z.size
            for k in over.tolist():
                row = k if z[k] > 0 else nz + k
                added += row not in self.box_rows
                self.box_rows.add(row)
            violated += int(over.size)
        if not self.bounds:
            return violated, added
        Y = prediction.outputs_by_step(z, xa)  # (m, ny, Np)
        if self.derived:  # the speeds and distances, after every model's outputs
            xa = prediction.augmented(z) if xa is None else xa
            parts = [b.values(prediction, xa, Y) for b in self.bounds if b.derived]
            Y = np.concatenate((Y, *parts), axis=1)
        # the current angle y(0, 0) cannot be changed by any reference: leave it out (of
        # every model), and a worst step found there is its next one (same value)
        jc = self.joint_channels
        if jc is not None:
            Y[0, jc, 0] = Y[1, jc, 0]
        hi, lo = self.limits
        y_max, y_min = Y.max(axis=0), Y.min(axis=0)
        above = y_max > hi  # (ny, Np): some physics step of sample i is over
        below = y_min < lo
        hi0, lo0 = self.limits0  # the applied sample has its room
        above[:, 0] = y_max[:, 0] > hi0[:, 0]
        below[:, 0] = y_min[:, 0] < lo0[:, 0]
        if not (above.any() or below.any()):
            return violated, added  # the common case: nothing violated anywhere
        if skip_first and self.joint_channels is not None:
            # the relaxed stage: no joint rows at the first sample
            above[self.joint_channels, 0] = below[self.joint_channels, 0] = False
        new: dict[str, list[tuple[int, int, int]]] = {}
        excess: dict[str, list[float]] = {}
        for side, mask in ((0, above), (1, below)):
            c_idx, i_idx = np.nonzero(mask)
            if not i_idx.size:
                continue
            steps = Y[:, c_idx, i_idx]  # (m, hits)
            j_idx = steps.argmax(axis=0) if side == 0 else steps.argmin(axis=0)
            if jc is not None:
                j_idx[(i_idx == 0) & (j_idx == 0) & np.isin(c_idx, jc)] = 1
            worst = (
                steps.max(axis=0) - hi[c_idx, 0] if side == 0 else lo[c_idx, 0] - steps.min(axis=0)
            )
            for c, i, j, e in zip(
                c_idx.tolist(), i_idx.tolist(), j_idx.tolist(), worst.tolist(), strict=True
            ):
                name, col, k = self.channel_col[c]
                new.setdefault(name, []).append((i, j, col + side * k))
                excess.setdefault(name, []).append(e)
        needed = sum(1 for rows in new.values() for r in rows if r[0] > 0)
        room = self._make_room(prediction, z, needed)
        for name, rows in new.items():
            violated += len(rows)
            # the applied sample's rows always join (at most one per channel and side:
            # the soft stages keep them hard, and a full working set must not hide them)
            later = [k for k, r in enumerate(rows) if r[0] > 0]
            if len(later) > max(room, 0):  # keep the worst violations only (bounded size)
                worst = sorted(later, key=lambda k: -excess[name][k])[: max(room, 0)]
                keep = set(worst) | {k for k, r in enumerate(rows) if r[0] == 0}
                rows = [r for k, r in enumerate(rows) if k in keep]
            if not rows:
                continue
            fresh = self.working.add(name, rows)
            added += fresh
            room -= fresh
        return violated, added

    def _make_room(self, prediction: View, z: np.ndarray, needed: int) -> int:
        """Room for ``needed`` new rows under :data:`MAX_ROWS`: when full, the working
        rows with the most slack at ``z`` (beyond KEEP_TOL) leave first. Returns the room.

        Rows a far-off candidate added (the closed form's, with several models hundreds
        at once) would otherwise fill the set, and the QP's plan, over rows it could not
        add, would be used unverified (see M-031)."""
        room = MAX_ROWS - self.working.size()
        if needed <= room:
            return room
        slack = []  # (slack, bound name, position)
        for bound in self.bounds:
            if self.working.get(bound.name).size:
                G, h = self.rows(prediction, bound)
                s = h - G @ z
                slack += [(float(s[k]), bound.name, int(k)) for k in np.flatnonzero(s > KEEP_TOL)]
        slack.sort(key=lambda e: -e[0])
        drop: dict[str, list[int]] = {}
        for _, name, k in slack[: needed - room]:
            drop.setdefault(name, []).append(k)
        for name, positions in drop.items():
            self.working.remove(name, np.asarray(positions, dtype=int))
            self._row_cache.pop(name, None)  # the cache holds appended rows only
        return MAX_ROWS - self.working.size()

    # ------------------------------------------------------------------ after a step
    def _keep_box_rows(self, z: np.ndarray) -> int:
        """Carry the near-active box rows; return how many are active."""
        if not self.box_rows:
            return 0
        nz = z.size
        active = 0
        keep = set()
        for row in self.box_rows:
            k = row % nz
            slack = self.increment.max_rad - (z[k] if row < nz else -z[k])
            if slack <= ACTIVE_TOL:
                active += 1
                self.active_rows[k % self.n, ROW_KINDS["increment"], int(row < nz)] += 1
            if slack <= KEEP_TOL:
                keep.add(row)
        self.box_rows = keep
        return int(active)

    def keep_active(self, prediction: View, z: np.ndarray) -> int:
        """Count active rows (also by joint, kind and side: :attr:`active_rows`); carry
        near-active ones to the next step."""
        self.active_rows = np.zeros((self.n, len(ROW_KINDS), 2), dtype=int)
        box_active = self._keep_box_rows(z)
        if not any(rows.size for rows in self.working.rows.values()):
            return box_active  # nothing to count or carry (the empty set stays empty)
        active = box_active
        keep: dict[str, np.ndarray] = {}
        for bound in self.bounds:
            rows = self.working.get(bound.name)
            if not rows.size:
                continue
            G, h = self.rows(prediction, bound)
            slack = h - G @ z
            hit = slack <= ACTIVE_TOL
            active += int(np.sum(hit))
            if hit.any():  # column c: channel c % k's upper side when c < k, else its lower
                k = int(bound.channels.size)
                cols = rows[hit, 2]
                kind = ROW_KINDS["angle" if bound.kind == "joint" else "torque"]
                np.add.at(self.active_rows, ((cols % k) % self.n, kind, (cols < k).astype(int)), 1)
            near = np.nonzero(slack <= KEEP_TOL)[0]
            # carry at most one row per (sample, column): the tightest. An arm resting on a
            # limit otherwise binds a new physics step of every sample at every step, and
            # the working set grows without bound (see M-027).
            tightest: dict[tuple[int, int], tuple[float, int]] = {}
            near_rows = rows[near].tolist()
            for pos, (row, value) in enumerate(zip(near_rows, slack[near].tolist(), strict=True)):
                pair = (row[0], row[2])
                if pair not in tightest or value < tightest[pair][0]:
                    tightest[pair] = (value, pos)
            chosen = sorted(pos for _, pos in tightest.values())
            keep[bound.name] = rows[near[chosen]] if chosen else rows[:0]
        self.working = self.working.shifted(keep)
        for bound in self.bounds:
            joint = self.working.rows.get(bound.name) if bound.kind in STATE_KINDS else None
            if joint is not None and joint.size:
                # (0, 0) is the next step's current angle: no reference can change it
                self.working.rows[bound.name] = joint[~((joint[:, 0] == 0) & (joint[:, 1] == 0))]
        return active


def channel_limits(bounds: list[OutputBound], ny: int) -> tuple[np.ndarray, np.ndarray]:
    """(hi, lo), each (ny, 1): y > hi or y < lo is a violation beyond ``FEASIBILITY_TOL``
    of a scaled row (the same test as ``excess > FEASIBILITY_TOL``); +-inf elsewhere."""
    hi = np.full((ny, 1), np.inf)
    lo = np.full((ny, 1), -np.inf)
    for bound in bounds:
        hi[bound.channels, 0] = bound.hi + FEASIBILITY_TOL * bound.scale
        lo[bound.channels, 0] = bound.lo - FEASIBILITY_TOL * bound.scale
    return hi, lo
