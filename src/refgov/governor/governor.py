"""The integrated MPC-NSL reference governor (paper Sec. 4, scenarios 3 and 4).

Every Ts the governor

1. reads the state x = [q; qdot] and updates the disturbance estimate v (paper eq. 4):
   v <- v + alpha (x - x_pred), x_pred being last step's one-sample prediction;
2. linearises the closed loop (arm + PD) about x with MuJoCo
   (:mod:`refgov.governor.linearization`);
3. predicts Np samples ahead, with every physics step inside them
   (:mod:`refgov.governor.prediction`); with ``prediction="nsl"`` (the default) the free
   response is the nonlinear model's along the nominal plan, and the moves' effect is
   linearised along it (:mod:`refgov.governor.free_response`);
4. solves the QP for Nu reference increments (:mod:`refgov.governor.qp`,
   :mod:`refgov.governor.solver`) and applies the first one: r = r_prev + dr_0.

Closed form first: the QP is convex, so if the unconstrained minimiser -P^-1 q satisfies
the increment box and every physics-step row it is the optimum, and no solver is called
(``closed_form_steps``). Otherwise the rows it violates, plus the torque rows at the
reference jumps, seed the working set (:mod:`refgov.governor.refinement`).

After each solve the plan is checked at every physics step of the horizon; the worst
violated row of each sample and channel is added and the QP solved again (at most
``MAX_REFINEMENTS`` times). With MPC-NSL every plan that passes is then **verified** on the
sample it is about to apply: the nonlinear PD torque at each of its m physics steps
(:meth:`Governor._verify`). Where the model was off, sample 0's outputs are corrected to
the nonlinear values and the plan is screened again (and re-solved if it now breaks a
row), so the applied move keeps the torque rows of the nonlinear model at every physics
step. A step that reaches the cap with rows still over uses its last plan and is counted
in ``refinement_cap_steps``.

Failures are events, never crashes: a failed hard solve falls back to the *relaxed* QP
(the same hard QP without the joint rows of the first sample, which the reference can
barely move: typically the arm creeping over the margin at rest), then to the soft QP
(one penalised slack per output row), then to the previous plan shifted by one sample,
then to holding the reference. Each is counted and logged with its time. The work of a
step is bounded: at most ``MAX_SOLVES`` QP solves, at most ``MAX_ROWS`` output rows per QP,
and, with ``deadline_ms`` set, the step stops solving when its budget is spent and applies
the best fallback (counted in ``deadline_steps``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg.lapack import dposv

from refgov.arm import Arm
from refgov.errors import ConfigError
from refgov.governor.constraints import (
    JOINT_MARGIN_RAD,
    TORQUE_MARGIN,
    IncrementBound,
    joint_limits,
    torque_limits,
)
from refgov.governor.free_response import (
    SKIP_FRACTION,
    FreeResponse,
    FreeResponseInfo,
    nominal_plan,
    probe_order,
)
from refgov.governor.linearization import Linearization, Linearizer
from refgov.governor.prediction import Prediction, predict
from refgov.governor.qp import CostWeights, assemble, check_weights, tracking_cost
from refgov.governor.refinement import Refiner
from refgov.governor.report import governor_summary, governor_trace, linearization_drift
from refgov.governor.solver import QPResult, check_solver, solve_qp
from refgov.governor.verification import SampleCheck, friction_bounds
from refgov.pd import COULOMB_DEADBAND_RAD_S, PDGains, PDMode
from refgov.reference import Reference

SEED_JUMP_ROWS = True
"""Start every QP with the torque rows at the reference jumps (see Refiner.seed_jump_rows)."""

MAX_REFINEMENTS = 12
"""Most re-solves per stage while adding violated rows. A joint approaching its limit
within a sample is pinned at the worst physics step, which moves the excess to an
earlier one (it roughly halves per re-solve): measured on target (1.0, 3.1), 8 re-solves
left one step 4e-5 rad over its row; 12 leave none in the test spread."""

MAX_SOLVES = 24
"""Most QP solves per step over all stages (bounded work); then the plan falls back."""

VERIFY_FRACTION = 0.02
"""The verification's tolerance, as a fraction of the torque rows' margin (0.1 % of the
limit: 4.5e-3 and 7.3e-4 N m on the paper's arm): corrections below it change nothing.
It first evaluates the three states of sample 0 farthest from the current one (see
:func:`refgov.governor.free_response.probe_order`); when those are within it, the sample
is (the affine model's error is second order in that distance), and the other physics
steps are not evaluated. Measured on the paper's case: at rest the corrections are
1e-4 to 6e-4 N m on joint 1, in the transient up to 3 N m."""

VERIFIED_SLACK = 0.1
"""A verified sample may pass its rows by this fraction of their margins (0.1 mrad of
the 1 mrad joint margin, 0.01 % of a torque limit): it stays inside the real limits, and
a re-solve would gain little (see :meth:`Governor._verify`)."""

NOMINAL = "shifted"

PREDICTIONS = ("nsl", "point")
"""``"nsl"``: nonlinear free response, moves linearised along it, applied sample verified
(MPC-NSL, the default). ``"point"``: one linearisation at the current state for the whole
horizon (the earlier governor, kept for comparison)."""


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
        prediction: ``"nsl"`` or ``"point"`` (see :data:`PREDICTIONS`).
        deadline_ms: real-time budget of one step, ms; None (default) for none, so that
            runs stay deterministic. A step that would exceed it stops solving and
            applies its best fallback (``deadline_steps``).
        pd_mode, coulomb_deadband_rad_s: the PD layer's, for the verification's
            simulation of the closed loop (:mod:`refgov.governor.verification`).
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
    prediction: str = "nsl"
    deadline_ms: float | None = None
    pd_mode: str = "physics"
    coulomb_deadband_rad_s: float = COULOMB_DEADBAND_RAD_S

    def __post_init__(self) -> None:
        if not 0.0 <= self.disturbance_gain <= 1.0:
            raise ConfigError(
                f"disturbance gain {self.disturbance_gain!r}: expected a number in [0, 1]"
            )
        if self.prediction not in PREDICTIONS:
            raise ConfigError(
                f"prediction {self.prediction!r}: expected one of {', '.join(PREDICTIONS)}"
            )
        if self.deadline_ms is not None and not (
            np.isfinite(self.deadline_ms) and self.deadline_ms > 0
        ):
            raise ConfigError(
                f"deadline {self.deadline_ms!r} ms: expected a positive time in ms or None"
            )
        check_weights(self.psi, self.lam)


@dataclass
class Plan:
    """A solved step: increments z, the prediction they were computed on, how."""

    z: np.ndarray
    prediction: Prediction
    how: str  # "closed-form", "qp", "relaxed", "soft", "shifted", "hold", "deadline"
    active: int
    refinements: int
    xa: np.ndarray | None = None  # prediction.augmented(z), when already computed


class _DeadlineError(Exception):
    """The step's real-time budget is spent (internal: caught by the fallback chain)."""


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
    refiner: Refiner = field(init=False)
    increment: IncrementBound = field(init=False)
    free_response: FreeResponse | None = field(init=False, default=None)
    sample_check: SampleCheck | None = field(init=False, default=None)
    # state between steps
    r_prev: np.ndarray | None = field(init=False, default=None)
    v: np.ndarray = field(init=False)
    x_pred: np.ndarray | None = field(init=False, default=None)
    last_plan: Plan | None = field(init=False, default=None)
    # records
    t_log: list[float] = field(init=False, default_factory=list)
    r_log: list[np.ndarray] = field(init=False, default_factory=list)
    pred_log: list[np.ndarray] = field(init=False, default_factory=list)
    active_log: list[int] = field(init=False, default_factory=list)
    nsl_log: list[FreeResponseInfo] = field(init=False, default_factory=list)
    verify_log: list[float] = field(init=False, default_factory=list)
    simulated_log: list[bool] = field(init=False, default_factory=list)
    events: list[tuple[float, str, str]] = field(init=False, default_factory=list)
    timings: dict[str, list[float]] = field(init=False)
    refinements: list[int] = field(init=False, default_factory=list)
    qp_failures: int = field(init=False, default=0)
    box_active_steps: int = field(init=False, default=0)
    box_applied_steps: int = field(init=False, default=0)
    closed_form_steps: int = field(init=False, default=0)
    refinement_cap_steps: int = field(init=False, default=0)
    deadline_steps: int = field(init=False, default=0)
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
        bounds = (
            [
                joint_limits(n, self.arm.joint_limits_rad),
                torque_limits(n, self.arm.torque_limits_nm, self.arm.coulomb_nm),
            ]
            if s.constrained
            else []
        )
        self.increment = IncrementBound(s.max_increment_rad)
        self.refiner = Refiner(n, bounds, self.increment, self.arm.joint_limits_rad)
        margin_nm = TORQUE_MARGIN * self.arm.torque_limits_nm
        self._verify_tol_nm = VERIFY_FRACTION * margin_nm
        if s.prediction == "nsl":
            self.free_response = FreeResponse(self.linearizer, SKIP_FRACTION * margin_nm)
            self.sample_check = SampleCheck(
                self.arm,
                PDGains(self.kp, self.kd),
                PDMode(s.pd_mode),
                s.coulomb_deadband_rad_s,
            )
        self._friction: tuple[np.ndarray, np.ndarray] | None = None
        self._lin: Linearization | None = None
        self.v = np.zeros(2 * n)
        self._zero = np.zeros(n)
        self._zero.setflags(write=False)  # the PD layer copies its reference
        self.timings = {"step_ms": [], "linearize_ms": [], "build_ms": [], "solve_ms": []}
        self._weights = CostWeights.build(s.psi, s.lam, s.horizon, s.control_horizon)
        self._sample_t = s.sample_time_s * np.arange(0, s.horizon + 1)
        self._horizon_t = s.sample_time_s * np.arange(1, s.horizon + 1)
        self._step_start = 0.0
        self._solves = 0
        self._candidate: np.ndarray | None = None

    # ------------------------------------------------------------------ the step
    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One governor step at time ``t_s``; returns the PD reference (r, 0, 0)."""
        t0 = time.perf_counter()
        self._step_start = t0
        self._solves = 0
        self._simulated = False
        n = self.arm.n
        x = np.concatenate((q, qd))
        if self.r_prev is None:
            self.r_prev = q.copy()  # the reference starts where the arm rests
        if self.x_pred is not None and self.settings.disturbance_gain > 0:
            self.v = self.v + self.settings.disturbance_gain * (x - self.x_pred)

        s = self.settings
        self.refiner.start_step(q)
        lin = self.linearizer.linearize(x, self.r_prev)
        self._drift_log.append((lin.closed, lin.torque))  # fresh arrays, never written
        self._friction = None  # this step's, computed when first needed
        self._lin = lin
        t1 = time.perf_counter()
        # a prediction that overflows (an unstable linearisation) is caught below
        with np.errstate(over="ignore", invalid="ignore"):
            prediction = predict(
                lin,
                x0=x,
                r_prev=self.r_prev,
                v=self.v,
                substeps=self.substeps,
                horizon=s.horizon,
                control_horizon=s.control_horizon,
            )
            finite = bool(np.isfinite(prediction.XA0).all() and np.isfinite(prediction.SA).all())
            if self.free_response is not None and finite:
                last = self.last_plan
                previous = None if last is None or last.how == "hold" else last.z
                if NOMINAL == "held":
                    previous = None
                z_nominal = nominal_plan(previous, n, prediction.nz)
                self.nsl_log.append(self.free_response.apply(prediction, lin, z_nominal))
            q_des = self.reference.positions(t_s + self._sample_t)
            P, qv = tracking_cost(prediction, q_des, self._weights)
        box = self.increment.box(prediction.nz)
        t2 = time.perf_counter()

        if finite and np.isfinite(P).all() and np.isfinite(qv).all():
            plan, build_extra, solve_ms = self._solve(t_s, prediction, P, qv, box)
        else:  # never a silent garbage plan: say why the reference is held
            finite = False
            detail = f"prediction not finite at q = {np.round(q, 6).tolist()} rad"
            self.events.append((t_s, "hold", detail))
            plan, build_extra, solve_ms = (
                Plan(np.zeros(prediction.nz), prediction, "hold", 0, 0),
                0.0,
                0.0,
            )
        z = plan.z
        dr0 = z[:n]
        at_bound = s.max_increment_rad * (1 - 1e-6)
        if float(np.abs(z).max()) >= at_bound:
            self.box_active_steps += 1
            if float(np.abs(dr0).max()) >= at_bound:
                self.box_applied_steps += 1
        r = self.r_prev + dr0
        xa = plan.xa if plan.xa is not None else plan.prediction.augmented(z)
        # the next step's disturbance estimate compares its state with this one-sample
        # prediction; an overflowed one would poison v (and every later prediction)
        self.x_pred = xa[: 2 * n, 1] if finite else None  # this step's own array
        self.r_prev = r
        self.last_plan = plan

        self.t_log.append(t_s)
        self.r_log.append(r)  # a new array every step (r_prev + dr0), never written
        self.pred_log.append(xa[:n, 1:].T.copy())
        self.active_log.append(plan.active)
        self.refinements.append(plan.refinements)
        self.simulated_log.append(self._simulated)
        t3 = time.perf_counter()
        self.timings["linearize_ms"].append((t1 - t0) * 1e3)
        self.timings["build_ms"].append((t2 - t1) * 1e3 + build_extra)
        self.timings["solve_ms"].append(solve_ms)
        self.timings["step_ms"].append((t3 - t0) * 1e3)
        return r, self._zero, self._zero

    @property
    def bounds(self) -> list[Any]:
        """This step's output bounds (joint, torque; empty when unconstrained)."""
        return self.refiner.bounds

    @property
    def lin_drift(self) -> dict[str, float]:
        """Largest change of A_h, B_h, T_x, T_r along the run (see
        :func:`refgov.governor.report.linearization_drift`)."""
        return linearization_drift(self._drift_log, 2 * self.arm.n)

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
        self._candidate = None
        deadline = self.settings.deadline_ms
        if deadline is not None and (time.perf_counter() - self._step_start) * 1e3 >= deadline:
            self.deadline_steps += 1
            return self._deadline_plan(t_s, prediction, "prediction"), build_ms, solve_ms
        if self.settings.closed_form:
            tb = time.perf_counter()
            plan = self._closed_form(prediction, P, qv)
            build_ms += (time.perf_counter() - tb) * 1e3
            if plan is not None:
                self.closed_form_steps += 1
                return plan, build_ms, solve_ms
        if SEED_JUMP_ROWS:
            self.refiner.seed_jump_rows(prediction)
        reason = "hard and soft QP failed"
        for stage in ("qp", "relaxed", "soft"):
            try:
                plan, b_ms, s_ms, result = self._refine(
                    prediction, P, qv, box, soft=stage == "soft", skip_first=stage != "qp"
                )
            except _DeadlineError as late:
                build_ms += late.args[0]
                solve_ms += late.args[1]
                self.deadline_steps += 1
                return self._deadline_plan(t_s, prediction, stage), build_ms, solve_ms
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
            if self._solves >= MAX_SOLVES:
                reason = f"{MAX_SOLVES} QP solves in this step"
                break
        nz = prediction.nz
        shifted = self._shifted(nz)
        if shifted is not None:
            self.events.append((t_s, "shifted", reason))
            return Plan(shifted, prediction, "shifted", 0, 0), build_ms, solve_ms
        self.events.append((t_s, "hold", f"{reason}, no plan to shift"))
        return Plan(np.zeros(nz), prediction, "hold", 0, 0), build_ms, solve_ms

    def _shifted(self, nz: int) -> np.ndarray | None:
        """The previous plan one sample on (its last move zero), None without one."""
        if self.last_plan is None or self.last_plan.how == "hold":
            return None
        n = self.arm.n
        prev = self.last_plan.z.reshape(-1, n)
        return np.vstack([prev[1:], np.zeros((1, n))]).reshape(nz)

    def _deadline_plan(self, t_s: float, prediction: Prediction, stage: str) -> Plan:
        """The best fallback when the step's budget is spent: of this step's last QP
        solution, the shifted previous plan and holding the reference, the one whose
        next sample (the one it applies) is least over the rows, evaluated on the
        nonlinear model at every physics step of it; the first on a tie."""
        nz = prediction.nz
        candidates = [("qp", self._candidate), ("shifted", self._shifted(nz))]
        candidates.append(("hold", np.zeros(nz)))
        best: tuple[float, str, np.ndarray] | None = None
        for how, z in candidates:
            if z is None:
                continue
            excess = self._first_sample_excess(prediction, z)
            if best is None or excess < best[0]:
                best = (excess, how, z)
        assert best is not None  # "hold" is always a candidate
        excess, how, z = best
        detail = (
            f"{self.settings.deadline_ms:g} ms reached in the {stage} stage; applied {how} "
            f"(next-sample excess {max(excess, 0.0):.3g})"
        )
        self.events.append((t_s, "deadline", detail))
        return Plan(z, prediction, "deadline", 0, 0)

    def _first_sample_excess(self, prediction: Prediction, z: np.ndarray) -> float:
        """Largest scaled excess of plan ``z`` over the output rows in its first sample
        (<= 0: inside), torques from the nonlinear model when MPC-NSL has one."""
        if not self.refiner.bounds:
            return 0.0
        n = self.arm.n
        xa = prediction.augmented(z)
        states, y = prediction.first_sample(xa) if prediction.Zj is not None else (None, None)
        if states is None or y is None:
            y = prediction.outputs_by_step(z, xa)[:, :, 0]
        elif self.free_response is not None:
            refs = np.broadcast_to(xa[2 * n : 3 * n, 0], (states.shape[0], n))
            y = y.copy()
            y[:, n:] = self.linearizer.torques(states, refs)
        worst = -np.inf
        for bound in self.refiner.bounds:
            excess = bound.excess(y.max(axis=0)[:, None], y.min(axis=0)[:, None])
            worst = max(worst, float(excess.max()))
        return worst

    def _closed_form(self, prediction: Prediction, P: np.ndarray, qv: np.ndarray) -> Plan | None:
        """The unconstrained minimiser z* = -P^-1 q, if it satisfies every constraint.

        The QP is convex, so a feasible unconstrained minimiser is its optimum: no solver
        call is needed. Feasibility is checked on the increment box and on every physics
        step of the horizon (the same screening as after a QP solve), and with MPC-NSL on
        the nonlinear model over the sample it applies. When it fails, the rows z*
        violates seed the working set and None is returned.
        """
        _, z, info = dposv(P, qv)  # Cholesky solve of P z = q (P is positive definite)
        if info != 0 or not np.isfinite(z).all():
            return None
        z = -z
        xa = prediction.augmented(z)
        if self.refiner.screen(prediction, z, skip_first=False, xa=xa)[0]:  # the box included
            return None
        if self._verify(prediction, xa):
            self.refiner.screen(prediction, z, False, xa)  # the rows it now breaks
            return None
        active = self.refiner.keep_active(prediction, z)  # carry near-active rows onwards
        return Plan(z, prediction, "closed-form", active, 0, xa)

    def _verify(self, prediction: Prediction, xa: np.ndarray, skip_first: bool = False) -> bool:
        """MPC-NSL's check of the sample about to be applied; True if the plan must be
        solved again (its verified sample passes a row by more than ``VERIFIED_SLACK``).

        1. The linearisation: the nonlinear PD torque (Coulomb term aside) from MuJoCo's
           inverse dynamics at the states the plan ``xa`` predicts in sample 0, first at
           three probes (:func:`refgov.governor.free_response.probe_order`), at every
           physics step when a probe is off by more than the tolerance.
        2. The friction: where the predicted sample comes within
           :func:`refgov.governor.verification.friction_bounds` of a joint or torque
           bound, the sample is simulated on the nonlinear closed loop (the arm's model
           with its friction, under the PD law) and its joint angles and torques replace
           the model's.

        Corrections go into ``prediction.offset`` (sample 0), so that the model of the
        applied sample is the nonlinear one at this plan; the caller then screens the
        plan again. Nothing to do with ``prediction="point"``.
        """
        if self.free_response is None or not self.refiner.bounds:
            return False
        n = self.arm.n
        nx = 2 * n
        states, y = prediction.first_sample(xa)
        r0 = xa[nx : nx + n, 0]
        x0 = xa[:nx, 0]
        correction = np.zeros_like(y)
        near = self._near_bounds(y)
        if not near:  # far from the bounds: the linearisation is what may be off
            probes = probe_order(
                np.abs(states[:, :n] - x0[:n]).max(axis=1),
                np.abs(states[:, n:] - x0[n:]).max(axis=1),
            )
            refs = np.broadcast_to(r0, (len(probes), n))
            worst = np.abs(self.linearizer.torques(states[probes], refs) - y[probes, n:])
            if not np.all(worst <= self._verify_tol_nm):
                exact = self.linearizer.torques(states, np.broadcast_to(r0, (states.shape[0], n)))
                correction[:, n:] = exact - y[:, n:]
                near = self._near_bounds(y + correction)
        if near:  # the friction could carry it over: what the plant will do
            q_sim, tau_sim = self.sample_check.simulate(x0, r0, prediction.substeps)
            self._simulated = True
            correction[:, :n] = q_sim - y[:, :n]
            correction[:, n:] = tau_sim - y[:, n:]
        self.verify_log.append(float(np.abs(correction[:, n:]).max()))
        if not np.any(np.abs(correction[:, n:]) > self._verify_tol_nm) and not np.any(
            correction[:, :n]
        ):
            return False
        if prediction.offset is None:
            prediction.offset = np.zeros((prediction.substeps, 2 * n, prediction.horizon))
        prediction.offset[:, :, 0] += correction
        prediction.version += 1
        # the verified sample may use a tenth of the rows' margins: a re-solve would not
        # get closer (near a limit at rest the friction makes the arm answer the reference
        # less than the model does, so each re-solve gains only a few per cent)
        return self._sample_excess(y + correction, skip_first) > 0.0

    def _sample_excess(self, y: np.ndarray, skip_first: bool = False) -> float:
        """Largest excess of sample 0's outputs ``y`` (m, ny) over the rows beyond the
        slack a verified sample may use (``VERIFIED_SLACK`` of each row's margin, never
        past the real limit: a joint bound relaxed onto its limit has none), in the
        rows' units; <= 0 passes. The current angle (j = 0) is left out (no reference can
        change it), and with ``skip_first`` (the relaxed stage) every joint row."""
        worst = -np.inf
        limits = self.arm.joint_limits_rad
        for bound in self.refiner.bounds:
            if bound.name == "joint":
                if skip_first:
                    continue
                values = y[1:, bound.channels]
                # fmin: an unlimited side (inf - inf = nan) keeps the slack
                with np.errstate(invalid="ignore"):
                    room_hi = np.fmin(VERIFIED_SLACK * JOINT_MARGIN_RAD, limits[:, 1] - bound.hi)
                    room_lo = np.fmin(VERIFIED_SLACK * JOINT_MARGIN_RAD, bound.lo - limits[:, 0])
            else:
                values = y[:, bound.channels]
                room_hi = room_lo = VERIFIED_SLACK * TORQUE_MARGIN * bound.scale
            over = np.maximum(
                values.max(axis=0) - bound.hi - room_hi, bound.lo - room_lo - values.min(axis=0)
            )
            worst = max(worst, float(over.max()))
        return worst

    def _near_bounds(self, y: np.ndarray) -> bool:
        """Whether sample 0's outputs ``y`` (m, ny) come within the friction bounds of a
        joint or torque bound (then the friction could carry them over)."""
        if self._friction is None:  # once per step, when first needed
            lin = self._lin
            mass = lin.T_r / self.kp[None, :]
            inv_mass = lin.inv_mass if lin.inv_mass is not None else np.linalg.inv(mass)
            self._friction = friction_bounds(
                mass, inv_mass, self.kp, self.kd, self.arm.coulomb_nm, self.settings.sample_time_s
            )
        dq, dtau = self._friction
        for bound in self.refiner.bounds:
            slack = dq if bound.name == "joint" else dtau
            values = y[:, bound.channels]
            if np.any(values.max(axis=0) + slack > bound.hi) or np.any(
                values.min(axis=0) - slack < bound.lo
            ):
                return True
        return False

    def _check_deadline(self, build_ms: float, solve_ms: float) -> None:
        """Raise :class:`_DeadlineError` if the next QP solve would end past the budget:
        elapsed time plus the quickest of the run's last 20 solves (an optimistic guess,
        so that a loaded machine does not stop every step before its first solve)."""
        deadline = self.settings.deadline_ms
        if deadline is None:
            return
        calls = self.solve_calls_ms
        expected = min(calls[-20:]) if calls else 0.0
        if (time.perf_counter() - self._step_start) * 1e3 + expected >= deadline:
            raise _DeadlineError(build_ms, solve_ms)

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
        """Solve with the working set, add violated rows, verify, repeat. None if a solve
        fails (or the step's solve budget is spent).

        ``skip_first`` leaves out the joint rows of the first sample (the next Ts), which
        the reference can barely influence: the relaxed stage of the fallback chain.
        """
        refiner = self.refiner
        if skip_first:
            refiner.drop_first_sample_joint_rows()
        nz = prediction.nz
        build_ms = 0.0
        solve_ms = 0.0
        result: QPResult | None = None
        for refinement in range(MAX_REFINEMENTS + 1):
            if self._solves >= MAX_SOLVES:
                return None, build_ms, solve_ms, result
            self._check_deadline(build_ms, solve_ms)
            tb = time.perf_counter()
            rows = refiner.output_rows(prediction)
            Pa, qa, G, h = assemble(P, qv, refiner.box_subset(box, bool(rows)), rows, soft=soft)
            build_ms += (time.perf_counter() - tb) * 1e3
            result = solve_qp(Pa, qa, G, h, self.settings.solver)
            self._solves += 1
            solve_ms += result.solve_ms
            self.solve_calls_ms.append(result.solve_ms)
            if not result.found or result.x is None:
                return None, build_ms, solve_ms, result
            z = result.x[:nz]
            self._candidate = z
            tb = time.perf_counter()
            xa = prediction.augmented(z)
            violated, added = refiner.screen(prediction, z, skip_first, xa)
            if not violated and self._verify(prediction, xa, skip_first):
                violated, added = refiner.screen(prediction, z, skip_first, xa)
                added = max(added, violated, 1)  # rows already present changed: solve again
            build_ms += (time.perf_counter() - tb) * 1e3
            if added and refinement == MAX_REFINEMENTS:
                # the plan is used, but it was not checked clean: say so
                self.refinement_cap_steps += 1
            if added == 0 or refinement == MAX_REFINEMENTS:
                active = refiner.keep_active(prediction, z)
                return (
                    Plan(z, prediction, "soft" if soft else "qp", active, refinement, xa),
                    build_ms,
                    solve_ms,
                    result,
                )
        return None, build_ms, solve_ms, result  # pragma: no cover - loop always returns

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict[str, Any]:
        """The ``governor`` entry of ``metrics.json``."""
        return governor_summary(self)

    def trace(self) -> Any:
        """The governor's data for the rerun recording."""
        return governor_trace(self)
