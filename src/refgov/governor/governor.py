"""The integrated MPC-NSL reference governor (paper Sec. 4, scenarios 3 and 4).

Every Ts the governor

1. reads the state x = [q; qdot] and updates the disturbance estimate v (paper eq. 4):
   v <- v + alpha (x - x_pred), x_pred being last step's one-sample prediction;
2. linearises the closed loop (arm + PD) about x with MuJoCo
   (:mod:`refgov.governor.linearization`);
3. predicts Np samples ahead, with every physics step inside them
   (:mod:`refgov.governor.prediction`);
4. solves the QP for Nu reference increments (:mod:`refgov.governor.qp`,
   :mod:`refgov.governor.solver`) and applies the first one: r = r_prev + dr_0.

Closed form first: the QP is convex, so if the unconstrained minimiser -P^-1 q satisfies
the increment box and every physics-step row it is the optimum, and no solver is called
(``closed_form_steps``). Otherwise the rows it violates, plus the torque rows at the
reference jumps, seed the working set.

The QP carries only a working set of the output rows, and of the increment box only the
rows a candidate broke or that were near-active. After each solve the plan is checked at
every physics step of the horizon; the worst violated row of each sample and channel is
added and the QP solved again (at most ``MAX_REFINEMENTS`` times). The returned plan
therefore satisfies every modelled joint and torque row, not only those at the samples;
a step that reaches the cap with rows still over uses its last plan and is counted in
``refinement_cap_steps``. Rows that were near-active are carried to the next step.

Failures are events, never crashes: a failed hard solve falls back to the *relaxed* QP
(the same hard QP without the joint rows of the first sample, which the reference can
barely move: typically the arm creeping over the margin at rest), then to the soft QP
(one penalised slack per output row), then to the previous plan shifted by one sample,
then to holding the reference. Each is counted and logged with its time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.linalg.lapack import dposv

from refgov.arm import Arm
from refgov.errors import ConfigError
from refgov.governor.constraints import IncrementBound, OutputBound, joint_limits, torque_limits
from refgov.governor.linearization import Linearization, Linearizer
from refgov.governor.prediction import Prediction, predict
from refgov.governor.qp import (
    CostWeights,
    WorkingSet,
    assemble,
    check_weights,
    tracking_cost,
)
from refgov.governor.solver import FEASIBILITY_TOL, QPResult, check_solver, solve_qp
from refgov.metrics import percentiles
from refgov.reference import Reference

SEED_JUMP_ROWS = True
"""Start every QP with the torque rows at the reference jumps (see _seed_jump_rows)."""

MAX_REFINEMENTS = 12
"""Most re-solves per step while adding violated rows. A joint approaching its limit
within a sample is pinned at the worst physics step, which moves the excess to an
earlier one (it roughly halves per re-solve): measured on target (1.0, 3.1), 8 re-solves
left one step 4e-5 rad over its row; 12 leave none in the test spread."""

ACTIVE_TOL = 1e-5
"""A working-set row whose slack is below this (dimensionless) counts as active."""

KEEP_TOL = 0.05
"""Rows within this (dimensionless) distance of their bound are kept for the next step."""


@dataclass(frozen=True)
class GovernorSettings:
    """What defines a governor (the paper's values are the defaults for its arm).

    Attributes:
        sample_time_s: Ts.
        horizon: Np samples.
        control_horizon: Nu moves.
        psi, lam: (n,) weights on tracking error and on increments, per sample.
        max_increment_rad: the increment box |dr_p| <= max (the paper gives no value).
        constrained: joint and torque rows in the QP (scenario 4) or not (scenario 3).
        solver: qpsolvers backend.
        disturbance_gain: alpha in v <- v + alpha (x - x_pred); 0 disables v.
        closed_form: skip the solver when the unconstrained minimiser is feasible (exact:
            the QP is convex); such steps are counted in ``closed_form_steps``.
    """

    sample_time_s: float = 0.05
    horizon: int = 60
    control_horizon: int = 4
    psi: tuple[float, ...] = (18.0, 3.0)
    lam: tuple[float, ...] = (0.003, 0.01)
    max_increment_rad: float = 1.0
    constrained: bool = True
    solver: str = "clarabel"
    disturbance_gain: float = 0.0
    closed_form: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.disturbance_gain <= 1.0:
            raise ConfigError(
                f"disturbance gain {self.disturbance_gain!r}: expected a number in [0, 1]"
            )
        check_weights(self.psi, self.lam)


@dataclass
class Plan:
    """A solved step: increments z, the prediction they were computed on, how."""

    z: np.ndarray
    prediction: Prediction
    how: str  # "closed-form", "qp", "relaxed", "soft", "shifted", "hold"
    active: int
    refinements: int
    xa: np.ndarray | None = None  # prediction.augmented(z), when already computed


@dataclass
class Governor:
    """The MPC-NSL governor as the PD layer's supervisor (see module docstring)."""

    arm: Arm
    reference: Reference
    settings: GovernorSettings
    kp: np.ndarray
    kd: np.ndarray
    substeps: int
    linearizer: Linearizer = field(init=False)
    bounds: list[OutputBound] = field(init=False)
    increment: IncrementBound = field(init=False)
    # state between steps
    r_prev: np.ndarray | None = field(init=False, default=None)
    v: np.ndarray = field(init=False)
    x_pred: np.ndarray | None = field(init=False, default=None)
    last_plan: Plan | None = field(init=False, default=None)
    working: WorkingSet = field(init=False, default_factory=WorkingSet)
    box_rows: set[int] = field(init=False, default_factory=set)  # rows of the box in the QP
    # records
    t_log: list[float] = field(init=False, default_factory=list)
    r_log: list[np.ndarray] = field(init=False, default_factory=list)
    pred_log: list[np.ndarray] = field(init=False, default_factory=list)
    active_log: list[int] = field(init=False, default_factory=list)
    events: list[tuple[float, str, str]] = field(init=False, default_factory=list)
    timings: dict[str, list[float]] = field(init=False)
    refinements: list[int] = field(init=False, default_factory=list)
    qp_failures: int = field(init=False, default=0)
    box_active_steps: int = field(init=False, default=0)
    box_applied_steps: int = field(init=False, default=0)
    closed_form_steps: int = field(init=False, default=0)
    refinement_cap_steps: int = field(init=False, default=0)
    _row_cache: dict[str, Any] = field(init=False, default_factory=dict, repr=False)
    solve_calls_ms: list[float] = field(init=False, default_factory=list)
    _drift_log: list[tuple[np.ndarray, np.ndarray]] = field(
        init=False, default_factory=list, repr=False
    )

    def __post_init__(self) -> None:
        n = self.arm.n
        s = self.settings
        for name in ("psi", "lam"):
            if len(getattr(s, name)) != n:
                raise ConfigError(
                    f"{name}={list(getattr(s, name))}: expected {n} weights for joints "
                    f"{list(self.arm.joint_names)}"
                )
        check_solver(s.solver)
        self.linearizer = Linearizer(self.arm, self.kp, self.kd)
        self.bounds = (
            [
                joint_limits(n, self.arm.joint_limits_rad),
                torque_limits(n, self.arm.torque_limits_nm, self.arm.coulomb_nm),
            ]
            if s.constrained
            else []
        )
        self._base_bounds = list(self.bounds)
        joint = next((b for b in self._base_bounds if b.name == "joint"), None)
        self._joint_channels = None if joint is None else joint.channels
        # output channel -> (bound, its column for the upper side, its channel count)
        self._channel_col = {
            int(c): (b.name, int(c - b.channels[0]), int(b.channels.size))
            for b in self._base_bounds
            for c in b.channels
        }
        self._base_limits = _channel_limits(self._base_bounds, 2 * n)
        self._limits = self._base_limits
        self._joint_box = (
            None if joint is None else list(zip(joint.lo.tolist(), joint.hi.tolist(), strict=True))
        )
        self.increment = IncrementBound(s.max_increment_rad)
        self.v = np.zeros(2 * n)
        self._zero = np.zeros(n)
        self._zero.setflags(write=False)  # the PD layer copies its reference
        self.timings = {"step_ms": [], "linearize_ms": [], "build_ms": [], "solve_ms": []}
        self._weights = CostWeights.build(s.psi, s.lam, s.horizon, s.control_horizon)
        self._sample_t = s.sample_time_s * np.arange(0, s.horizon + 1)
        self._horizon_t = s.sample_time_s * np.arange(1, s.horizon + 1)

    # ------------------------------------------------------------------ the step
    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One governor step at time ``t_s``; returns the PD reference (r, 0, 0)."""
        t0 = time.perf_counter()
        n = self.arm.n
        x = np.concatenate((q, qd))
        if self.r_prev is None:
            self.r_prev = q.copy()  # the reference starts where the arm rests
        if self.x_pred is not None and self.settings.disturbance_gain > 0:
            self.v = self.v + self.settings.disturbance_gain * (x - self.x_pred)

        self.bounds = self._bounds_at(q)
        lin = self.linearizer.linearize(x, self.r_prev)
        t1 = time.perf_counter()
        self._track_drift(lin)
        s = self.settings
        prediction = predict(
            lin,
            x0=x,
            r_prev=self.r_prev,
            v=self.v,
            substeps=self.substeps,
            horizon=s.horizon,
            control_horizon=s.control_horizon,
        )
        q_des = self.reference.positions(t_s + self._sample_t)
        P, qv = tracking_cost(prediction, q_des, self._weights)
        box = self.increment.box(prediction.nz)
        t2 = time.perf_counter()

        plan, build_extra, solve_ms = self._solve(t_s, prediction, P, qv, box)
        z = plan.z
        dr0 = z[:n]
        at_bound = s.max_increment_rad * (1 - 1e-6)
        if float(np.abs(z).max()) >= at_bound:
            self.box_active_steps += 1
            if float(np.abs(dr0).max()) >= at_bound:
                self.box_applied_steps += 1
        r = self.r_prev + dr0
        xa = plan.xa if plan.xa is not None else plan.prediction.augmented(z)
        self.x_pred = xa[: 2 * n, 1]  # xa is this step's own array, never written
        self.r_prev = r
        self.last_plan = plan

        self.t_log.append(t_s)
        self.r_log.append(r)  # a new array every step (r_prev + dr0), never written
        self.pred_log.append(xa[:n, 1:].T.copy())
        self.active_log.append(plan.active)
        self.refinements.append(plan.refinements)
        t3 = time.perf_counter()
        self.timings["linearize_ms"].append((t1 - t0) * 1e3)
        self.timings["build_ms"].append((t2 - t1) * 1e3 + build_extra)
        self.timings["solve_ms"].append(solve_ms)
        self.timings["step_ms"].append((t3 - t0) * 1e3)
        return r, self._zero, self._zero

    def _bounds_at(self, q: np.ndarray) -> list[OutputBound]:
        """See :meth:`_relaxed_bounds`; the base bounds (cached limits) when q is inside."""
        if self._joint_box is None or all(
            lo <= qi <= hi for qi, (lo, hi) in zip(q.tolist(), self._joint_box, strict=True)
        ):
            self._limits = self._base_limits
            return self._base_bounds
        bounds = self._relaxed_bounds(q)
        self._limits = _channel_limits(bounds, 2 * self.arm.n)
        return bounds

    def _relaxed_bounds(self, q: np.ndarray) -> list[OutputBound]:
        """This step's output bounds: the joint bounds give way, inside the back-off margin
        only, to an arm that already rests in it.

        An arm at rest a few micro-radians into the 1 mrad margin makes every row of the
        first physics steps infeasible, whatever the reference (each step would then fail
        the hard QP and take the relaxed fallback). The bound used is
        min(max(hi - margin, q), hi): never past the real limit.
        """
        out = []
        for bound in self._base_bounds:
            if bound.name == "joint":
                lim = self.arm.joint_limits_rad
                hi = np.minimum(np.maximum(bound.hi, q), lim[:, 1])
                lo = np.maximum(np.minimum(bound.lo, q), lim[:, 0])
                if not (np.array_equal(hi, bound.hi) and np.array_equal(lo, bound.lo)):
                    bound = replace(bound, hi=hi, lo=lo)
            out.append(bound)
        return out

    def _track_drift(self, lin: Linearization) -> None:
        """Keep A_h, B_h, T_x, T_r of this step for :attr:`lin_drift` (a few us)."""
        self._drift_log.append((lin.closed, lin.torque))  # fresh arrays, never written

    @property
    def lin_drift(self) -> dict[str, float]:
        """Largest change of A_h, B_h, T_x, T_r along the run, relative to each matrix's
        largest entry at the first step (0 before the second step)."""
        names = ("A_h", "B_h", "T_x", "T_r")
        if len(self._drift_log) < 2:
            return dict.fromkeys(names, 0.0)
        nx = 2 * self.arm.n
        closed = np.asarray([c for c, _ in self._drift_log])
        torque = np.asarray([t for _, t in self._drift_log])
        flats = np.concatenate(
            [
                closed[:, :, :nx].reshape(len(closed), -1),
                closed[:, :, nx:-1].reshape(len(closed), -1),
                torque[:, :, :nx].reshape(len(torque), -1),
                torque[:, :, nx:-1].reshape(len(torque), -1),
            ],
            axis=1,
        )
        sizes = [closed[0, :, :nx].size, closed[0, :, nx:-1].size]
        sizes += [torque[0, :, :nx].size, torque[0, :, nx:-1].size]
        idx = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        ref = flats[0]
        scale = np.maximum(np.maximum.reduceat(np.abs(ref), idx), 1e-12)
        change = np.maximum.reduceat(np.abs(flats[1:] - ref).max(axis=0), idx)
        return dict(zip(names, (change / scale).tolist(), strict=True))

    # ------------------------------------------------------------ QP + fallbacks
    def _solve(
        self,
        t_s: float,
        prediction: Prediction,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
    ) -> tuple[Plan, float, float]:
        """Hard, relaxed, soft QP, shifted plan, hold. Returns (plan, build ms, solve ms)."""
        build_ms = 0.0
        solve_ms = 0.0
        if self.settings.closed_form:
            tb = time.perf_counter()
            plan = self._closed_form(prediction, P, qv)
            build_ms += (time.perf_counter() - tb) * 1e3
            if plan is not None:
                self.closed_form_steps += 1
                return plan, build_ms, solve_ms
        if SEED_JUMP_ROWS:
            self._seed_jump_rows(prediction)
        for stage in ("qp", "relaxed", "soft"):
            plan, b_ms, s_ms, result = self._refine(
                prediction, P, qv, box, soft=stage == "soft", skip_first=stage != "qp"
            )
            build_ms += b_ms
            solve_ms += s_ms
            if plan is not None:
                if stage != "qp":
                    plan.how = stage
                    self.events.append((t_s, stage, result.status if result else ""))
                return plan, build_ms, solve_ms
            status = result.status if result is not None else "no result"
            if stage == "qp":
                self.qp_failures += 1
                self.events.append((t_s, "qp_failed", status))
        n = self.arm.n
        nz = prediction.nz
        if self.last_plan is not None and self.last_plan.how != "hold":
            prev = self.last_plan.z.reshape(-1, n)
            shifted = np.vstack([prev[1:], np.zeros((1, n))]).reshape(nz)
            self.events.append((t_s, "shifted", "hard and soft QP failed"))
            return Plan(shifted, prediction, "shifted", 0, 0), build_ms, solve_ms
        self.events.append((t_s, "hold", "hard and soft QP failed, no plan to shift"))
        return Plan(np.zeros(nz), prediction, "hold", 0, 0), build_ms, solve_ms

    def _seed_jump_rows(self, prediction: Prediction) -> None:
        """Add the torque rows at the reference jumps (j = 0 of samples 0..Nu-1).

        Right after a jump the PD's torque peaks (the whole new error times M Kp), so in a
        transient these rows are the ones that bind; having them from the first solve
        saves refinements.
        """
        for bound in self.bounds:
            if bound.name != "torque":
                continue
            cols = range(2 * bound.channels.size)
            self.working.add(
                bound.name, [(i, 0, c) for i in range(prediction.control_horizon) for c in cols]
            )

    def _closed_form(self, prediction: Prediction, P: np.ndarray, qv: np.ndarray) -> Plan | None:
        """The unconstrained minimiser z* = -P^-1 q, if it satisfies every constraint.

        The QP is convex, so a feasible unconstrained minimiser is its optimum: no solver
        call is needed. Feasibility is checked on the increment box and on every physics
        step of the horizon (the same screening as after a QP solve). When it fails, the
        rows z* violates seed the working set and None is returned.
        """
        _, z, info = dposv(P, qv)  # Cholesky solve of P z = q (P is positive definite)
        if info != 0 or not np.isfinite(z).all():
            return None
        z = -z
        xa = prediction.augmented(z)
        if self._screen(prediction, z, skip_first=False, xa=xa)[0]:  # the box included
            return None
        active = self._keep_active(prediction, z)  # carry near-active rows onwards
        return Plan(z, prediction, "closed-form", active, 0, xa)

    def _refine(
        self,
        prediction: Prediction,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
        *,
        soft: bool,
        skip_first: bool = False,
    ) -> tuple[Plan | None, float, float, QPResult | None]:
        """Solve with the working set, add violated rows, repeat. None if a solve fails.

        ``skip_first`` leaves out the joint rows of the first sample (the next Ts), which
        the reference can barely influence: the relaxed stage of the fallback chain.
        """
        working = self.working
        if skip_first and "joint" in working.rows:
            joint = working.rows["joint"]
            working = WorkingSet(dict(working.rows))
            working.rows["joint"] = joint[joint[:, 0] > 0]
            self.working = working
        nz = prediction.nz
        build_ms = 0.0
        solve_ms = 0.0
        result: QPResult | None = None
        for refinement in range(MAX_REFINEMENTS + 1):
            tb = time.perf_counter()
            rows = [
                self._rows(prediction, bound)
                for bound in self.bounds
                if self.working.get(bound.name).size
            ]
            Pa, qa, G, h = assemble(P, qv, self._box_subset(box, bool(rows)), rows, soft=soft)
            build_ms += (time.perf_counter() - tb) * 1e3
            result = solve_qp(Pa, qa, G, h, self.settings.solver)
            solve_ms += result.solve_ms
            self.solve_calls_ms.append(result.solve_ms)
            if not result.found or result.x is None:
                return None, build_ms, solve_ms, result
            z = result.x[:nz]
            tb = time.perf_counter()
            xa = prediction.augmented(z)
            added = self._screen(prediction, z, skip_first, xa)[1]
            build_ms += (time.perf_counter() - tb) * 1e3
            if added and refinement == MAX_REFINEMENTS:
                # the plan is used, but it was not checked clean: say so
                self.refinement_cap_steps += 1
            if added == 0 or refinement == MAX_REFINEMENTS:
                active = self._keep_active(prediction, z)
                return (
                    Plan(z, prediction, "soft" if soft else "qp", active, refinement, xa),
                    build_ms,
                    solve_ms,
                    result,
                )
        return None, build_ms, solve_ms, result  # pragma: no cover - loop always returns

    def _rows(self, prediction: Prediction, bound: OutputBound) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) of ``bound``'s working-set rows, computing only rows added since last call.

        Within one step the working set only grows by appending, so the rows built for it
        stay valid; a new prediction or a replaced working set starts the cache afresh.
        """
        rows = self.working.get(bound.name)
        key = (id(prediction), id(self.working), bound.name)
        cached = self._row_cache.get(bound.name)
        if cached is not None and cached[0] == key and cached[1] <= len(rows):
            _, done, G, h = cached
            if done < len(rows):
                G_new, h_new = bound.rows(prediction, *rows[done:].T)
                G, h = np.concatenate((G, G_new)), np.concatenate((h, h_new))
        else:
            G, h = bound.rows(prediction, *rows.T)
        self._row_cache[bound.name] = (key, len(rows), G, h)
        return G, h

    def _screen(
        self,
        prediction: Prediction,
        z: np.ndarray,
        skip_first: bool,
        xa: np.ndarray | None = None,
    ) -> tuple[int, int]:
        """Check ``z`` against the increment box and at every physics step; add the broken
        box rows and the worst violated step per sample and column to the QP's rows.
        Returns (violated box rows and (sample, column) pairs, new rows).

        A violated row may already be in the working set (a QP enforces it, a closed-form
        candidate does not), so "no new rows" does not mean "feasible": use the first count.
        """
        violated = added = 0
        over = np.nonzero(np.abs(z) > self.increment.max_rad + FEASIBILITY_TOL)[0]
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
        n = self.arm.n
        # the current angle y(0, 0) cannot be changed by any reference: leave it out
        Y[0, :n, 0] = Y[1, :n, 0]
        hi, lo = self._limits
        above = Y.max(axis=0) > hi  # (ny, Np): some physics step of sample i is over
        below = Y.min(axis=0) < lo
        if not (above.any() or below.any()):
            return violated, added  # the common case: nothing violated anywhere
        if skip_first and self._joint_channels is not None:
            # the relaxed stage: no joint rows at the first sample
            above[self._joint_channels, 0] = below[self._joint_channels, 0] = False
        new: dict[str, list[tuple[int, int, int]]] = {}
        for side, mask in ((0, above), (1, below)):
            c_idx, i_idx = np.nonzero(mask)
            if not i_idx.size:
                continue
            steps = Y[:, c_idx, i_idx]  # (m, hits)
            j_idx = steps.argmax(axis=0) if side == 0 else steps.argmin(axis=0)
            for c, i, j in zip(c_idx.tolist(), i_idx.tolist(), j_idx.tolist(), strict=True):
                name, col, k = self._channel_col[c]
                new.setdefault(name, []).append((i, j, col + side * k))
        for name, rows in new.items():
            violated += len(rows)
            added += self.working.add(name, rows)
        return violated, added

    def _box_subset(
        self, box: tuple[np.ndarray, np.ndarray], have_rows: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """The box rows in the QP: those a candidate broke or that were near-active (the
        whole box if the QP would otherwise have no constraint at all)."""
        G_box, h_box = box
        if not self.box_rows:
            return (G_box[:0], h_box[:0]) if have_rows else box
        idx = sorted(self.box_rows)
        return G_box[idx], h_box[idx]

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
            active += slack <= ACTIVE_TOL
            if slack <= KEEP_TOL:
                keep.add(row)
        self.box_rows = keep
        return int(active)

    def _keep_active(self, prediction: Prediction, z: np.ndarray) -> int:
        """Count active rows; carry near-active ones to the next step."""
        box_active = self._keep_box_rows(z)
        if not any(rows.size for rows in self.working.rows.values()):
            return box_active  # nothing to count or carry (the empty set stays empty)
        active = box_active
        keep: dict[str, np.ndarray] = {}
        for bound in self.bounds:
            rows = self.working.get(bound.name)
            if not rows.size:
                continue
            G, h = self._rows(prediction, bound)
            slack = h - G @ z
            active += int(np.sum(slack <= ACTIVE_TOL))
            near = np.nonzero(slack <= KEEP_TOL)[0]
            # carry at most one row per (sample, column): the tightest. An arm resting on a
            # limit otherwise binds a new physics step of every sample at every step, and
            # the working set grows without bound (measured: 447 rows, 7 ms steps).
            tightest: dict[tuple[int, int], tuple[float, int]] = {}
            near_rows = rows[near].tolist()
            for pos, (row, value) in enumerate(zip(near_rows, slack[near].tolist(), strict=True)):
                pair = (row[0], row[2])
                if pair not in tightest or value < tightest[pair][0]:
                    tightest[pair] = (value, pos)
            chosen = sorted(pos for _, pos in tightest.values())
            keep[bound.name] = rows[near[chosen]] if chosen else rows[:0]
        self.working = self.working.shifted(keep)
        joint = self.working.rows.get("joint")
        if joint is not None and joint.size:
            # (0, 0) is the next step's current angle: no reference can change it
            self.working.rows["joint"] = joint[~((joint[:, 0] == 0) & (joint[:, 1] == 0))]
        return active

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict[str, Any]:
        """The ``governor`` entry of ``metrics.json``."""
        counts: dict[str, int] = {}
        for _, kind, _ in self.events:
            if kind != "qp_failed":
                counts[kind] = counts.get(kind, 0) + 1
        return {
            "solver": self.settings.solver,
            "steps": len(self.t_log),
            "qp_failures": self.qp_failures,
            "fallbacks": counts,
            "step_ms": percentiles(self.timings["step_ms"]),
            "linearize_ms": percentiles(self.timings["linearize_ms"]),
            "build_ms": percentiles(self.timings["build_ms"]),
            "solve_ms": percentiles(self.timings["solve_ms"]),
            "constrained": self.settings.constrained,
            "max_increment_rad": self.settings.max_increment_rad,
            "increment_bound_active_steps": self.box_active_steps,
            "increment_bound_applied_steps": self.box_applied_steps,
            "closed_form_steps": self.closed_form_steps,
            "refinement_cap_steps": self.refinement_cap_steps,
            "solve_call_ms": percentiles(self.solve_calls_ms),
            "solver_steps": len(self.t_log) - self.closed_form_steps,
            "refinements": {
                "median": float(np.median(self.refinements)) if self.refinements else None,
                "max": int(max(self.refinements)) if self.refinements else None,
            },
            "max_active_constraints": int(max(self.active_log)) if self.active_log else 0,
            "disturbance_gain": self.settings.disturbance_gain,
            "linearization_drift_rel": dict(self.lin_drift),
            "events": [
                {"t_s": float(t), "kind": kind, "detail": detail}
                for t, kind, detail in self.events[:100]
            ],
        }

    def trace(self) -> Any:
        """The governor's data for the rerun recording."""
        from refgov.recording import GovernorTrace

        n = self.arm.n
        K = len(self.t_log)
        t = np.asarray(self.t_log)
        fallback = [(tt, kind) for tt, kind, _ in self.events if kind != "qp_failed"]
        return GovernorTrace(
            t_s=t,
            reference_rad=np.asarray(self.r_log).reshape(K, n),
            predicted_t_s=t[:, None] + self._horizon_t[None, :],
            predicted_q_rad=np.asarray(self.pred_log).reshape(K, self.settings.horizon, n),
            active_constraints=np.asarray(self.active_log, dtype=int),
            fallback_t_s=np.asarray([tt for tt, _ in fallback], dtype=float),
            fallback_kind=[kind for _, kind in fallback],
        )


def _channel_limits(bounds: list[OutputBound], ny: int) -> tuple[np.ndarray, np.ndarray]:
    """(hi, lo), each (ny, 1): y > hi or y < lo is a violation beyond ``FEASIBILITY_TOL``
    of a scaled row (the same test as ``excess > FEASIBILITY_TOL``); +-inf elsewhere."""
    hi = np.full((ny, 1), np.inf)
    lo = np.full((ny, 1), -np.inf)
    for bound in bounds:
        hi[bound.channels, 0] = bound.hi + FEASIBILITY_TOL * bound.scale
        lo[bound.channels, 0] = bound.lo - FEASIBILITY_TOL * bound.scale
    return hi, lo
