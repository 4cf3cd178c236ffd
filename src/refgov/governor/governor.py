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

How each step's QP is solved, and what it does when a solve fails or its budget is spent:
:mod:`refgov.governor.stages`; the check of a plan on the nonlinear model (MPC-NSL):
:mod:`refgov.governor.checks`; the uncertainty set's models (``robust``):
:mod:`refgov.governor.robust`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError
from refgov.governor.checks import VERIFY_FRACTION, PlanChecks
from refgov.governor.constraints import TORQUE_MARGIN, IncrementBound, joint_limits, torque_limits
from refgov.governor.free_response import (
    SKIP_FRACTION,
    FreeResponse,
    FreeResponseInfo,
    nominal_plan,
)
from refgov.governor.linearization import Linearization, Linearizer
from refgov.governor.prediction import Prediction, predict
from refgov.governor.qp import CostWeights, check_weights, tracking_cost
from refgov.governor.refinement import Refiner
from refgov.governor.report import governor_summary, governor_trace, linearization_drift
from refgov.governor.robust import RobustModels, Vertex, shrink
from refgov.governor.solver import check_solver
from refgov.governor.stages import FallbackChain, Plan
from refgov.governor.uncertainty import SIGMAS, MultiPrediction, UncertaintySet
from refgov.governor.verification import SampleCheck
from refgov.pd import COULOMB_DEADBAND_RAD_S, PDGains, PDMode
from refgov.reference import Reference

# Plan (stages) and Vertex (robust) are re-exported: they were defined here
__all__ = ["NOMINAL", "PREDICTIONS", "Governor", "GovernorSettings", "Plan", "Vertex"]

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
        robust: the plants to keep the limits for (:mod:`refgov.governor.uncertainty`);
            None (default): the nominal governor.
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
    robust: UncertaintySet | None = None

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
class Governor(FallbackChain, PlanChecks):
    """The MPC-NSL governor as the PD layer's supervisor (see module docstring).

    Its QP stages and fallbacks are :class:`~refgov.governor.stages.FallbackChain`'s, its
    checks of a plan on the nonlinear model :class:`~refgov.governor.checks.PlanChecks`';
    with an uncertainty set, ``robust_models`` holds the set's models
    (:class:`~refgov.governor.robust.RobustModels`).
    """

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
    robust_models: RobustModels | None = field(init=False, default=None)  # None: nominal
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
        self.increment = IncrementBound(s.max_increment_rad)
        noise = (0.0, 0.0) if s.robust is None else (s.robust.noise_q_rad, s.robust.noise_qd_rad_s)
        self._noise = SIGMAS * np.repeat(np.asarray(noise), n)  # (nx,) on [q; qdot]
        self.robust_models = RobustModels.build(self.arm, self.kp, self.kd, s, self._noise)
        self.refiner = self._new_refiner()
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
        self._friction_by = {}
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
        self._q_des = np.zeros((s.horizon + 1, n))
        self._nominal_r0 = np.zeros(n)
        self._cost_stale = False

    def _new_refiner(self) -> Refiner:
        """The working set over the nominal's rows and those of the member vertices
        (model s of the view: the s-th member)."""
        n, s = self.arm.n, self.settings
        bounds = []
        if s.constrained:
            for model in range(1 + len(self.members)):
                bounds.append(joint_limits(n, self.arm.joint_limits_rad, model=model))
                bounds.append(
                    torque_limits(n, self.arm.torque_limits_nm, self.arm.coulomb_nm, model=model)
                )
        return Refiner(n, bounds, self.increment, self.arm.joint_limits_rad)

    def _cost(self, prediction: Prediction) -> tuple[np.ndarray, np.ndarray]:
        """(P, q) of the tracking cost: on the nominal prediction, or with an uncertainty
        set on the blend of the models that :class:`PlantEstimate` weighs, plus
        PLAN_CONTINUITY lambda^2 |z - z_shifted|^2 / 2 (the previous plan one sample on)."""
        P, q = self._tracking_cost(prediction)
        robust = self.robust_models
        if robust is None or not robust.members:  # nominal, or a set shrunk to it
            return P, q
        shifted = self._shifted(prediction.nz)
        return robust.continuity(P, q, prediction.nz, self._weights.lam2, shifted)

    def _tracking_cost(self, prediction: Prediction) -> tuple[np.ndarray, np.ndarray]:
        """The paper's tracking cost on the nominal prediction, or with member vertices
        on the lightest plant among them and the nominal
        (:meth:`refgov.governor.robust.RobustModels.cost_vertex`)."""
        robust = self.robust_models
        rows = None if robust is None else robust.cost_rows(prediction)
        return tracking_cost(prediction, self._q_des, self._weights, rows=rows)

    # ------------------------------------------------------------------ the step
    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One governor step at time ``t_s``; returns the PD reference (r, 0, 0)."""
        t0 = time.perf_counter()
        self._step_start = t0
        self._solves = 0
        self._next_checks = 0
        self._simulated = False
        n = self.arm.n
        x = np.concatenate((q, qd))
        if self.r_prev is None:
            self.r_prev = q.copy()  # the reference starts where the arm rests
        if self.x_pred is not None and self.settings.disturbance_gain > 0:
            self.v = self.v + self.settings.disturbance_gain * (x - self.x_pred)
        robust = self.robust_models
        if robust is not None and robust.observe(x, self.settings.sample_time_s, t_s):
            self.refiner = self._new_refiner()  # the rows of the vertices now members
            self._friction_by = {}

        s = self.settings
        lin = self.linearizer.linearize(x, self.r_prev)
        self.refiner.start_step(q, shrink(self._noise, lin, 1 + len(self.members)))
        self._drift_log.append((lin.closed, lin.torque))  # fresh arrays, never written
        self._friction = None  # this step's, computed when first needed
        self._friction_by: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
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
                self._nominal_r0 = self.r_prev + z_nominal[:n]
                self.nsl_log.append(self.free_response.apply(prediction, lin, z_nominal))
            else:
                z_nominal = np.zeros(prediction.nz)
            if robust is not None:
                robust.multi = (
                    robust.vertex_predictions(
                        prediction, x, z_nominal, self.r_prev, self.v, self.substeps, s
                    )
                    if finite
                    else None
                )
            q_des = self.reference.positions(t_s + self._sample_t)
            if robust is not None and s.constrained:
                q_des = robust.admissible(q_des)
            self._q_des = q_des
            self._cost_stale = False
            P, qv = self._cost(prediction)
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
        if robust is not None:
            robust.record(xa, z, finite, s.horizon)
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

    def _view(self, prediction: Prediction) -> Prediction | MultiPrediction:
        """What the working set and the screening see: with an uncertainty set the
        nominal and vertex models as one (:class:`MultiPrediction`), else the nominal."""
        robust = self.robust_models
        return prediction if robust is None else robust.view(prediction)

    def _screen(
        self, prediction: Prediction, z: np.ndarray, skip_first: bool, xa: np.ndarray
    ) -> tuple[int, int]:
        """:meth:`Refiner.screen` of plan ``z`` (nominal ``xa``) on every model."""
        view = self._view(prediction)
        if view is not prediction:
            vertices = [p.augmented(z) for p in view.models[1:]]
            xa = np.concatenate([xa, *vertices])
        return self.refiner.screen(view, z, skip_first, xa)

    @property
    def vertices(self) -> list[Vertex]:
        """The uncertainty set's corners (empty for the nominal governor)."""
        return [] if self.robust_models is None else self.robust_models.vertices

    @property
    def members(self) -> tuple[int, ...]:
        """The vertices whose rows the QP keeps (indices into :attr:`vertices`)."""
        return () if self.robust_models is None else self.robust_models.members

    @property
    def bounds(self) -> list[Any]:
        """This step's output bounds (joint, torque; empty when unconstrained)."""
        return self.refiner.bounds

    @property
    def lin_drift(self) -> dict[str, float]:
        """Largest change of A_h, B_h, T_x, T_r along the run (see
        :func:`refgov.governor.report.linearization_drift`)."""
        return linearization_drift(self._drift_log, 2 * self.arm.n)

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict[str, Any]:
        """The ``governor`` entry of ``metrics.json``."""
        return governor_summary(self)

    def trace(self) -> Any:
        """The governor's data for the rerun recording."""
        return governor_trace(self)
