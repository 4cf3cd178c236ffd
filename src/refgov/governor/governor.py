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

from refgov.arm import Arm, varied_arm
from refgov.errors import ConfigError
from refgov.governor.checks import VERIFY_FRACTION, PlanChecks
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
)
from refgov.governor.linearization import Linearization, Linearizer
from refgov.governor.prediction import Prediction, predict
from refgov.governor.qp import CostWeights, check_weights, tracking_cost
from refgov.governor.refinement import Refiner
from refgov.governor.report import governor_summary, governor_trace, linearization_drift
from refgov.governor.solver import check_solver
from refgov.governor.stages import FallbackChain, Plan
from refgov.governor.uncertainty import (
    SIGMAS,
    MultiPrediction,
    PlantEstimate,
    UncertaintySet,
)
from refgov.governor.verification import SampleCheck
from refgov.pd import COULOMB_DEADBAND_RAD_S, PDGains, PDMode
from refgov.reference import Reference

LIKELY_SHARE = 0.2

PLAN_CONTINUITY = 20.0
"""While vertices keep rows, the cost also weighs the change from the previous plan (one
sample on) by this many times lambda^2. Re-planned from scratch each sample, the plan
flipped between mirror images near a limit whose vertex rows bound it: a period-2 cycle
with the elbow 50 mrad short of its limit. Random battery (100 cases, seed 11): without
it 2 cycles and 4 runs unsettled after 4 s; with 20 times, none; with 100 times the
approach slows (10 runs short of 1 deg after 4 s)."""

MEMBER_FITS = 3
MEMBER_SHARE = 0.05
"""A vertex keeps its rows while the estimate weighs it at least this share of its
heaviest weight, once it has fitted MEMBER_FITS informative samples
(:meth:`Governor._update_members`)."""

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
class Vertex:
    """A corner of the uncertainty set: that plant under the governor's PD law."""

    inertia: float
    payload_kg: float
    linearizer: Linearizer
    check: SampleCheck
    simulations: int = 0


@dataclass
class Governor(FallbackChain, PlanChecks):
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
        self.increment = IncrementBound(s.max_increment_rad)
        self.vertices = self._build_vertices()
        self.members: tuple[int, ...] = tuple(range(len(self.vertices)))
        self.member_log: list[tuple[float, tuple[int, ...]]] = []
        self.refiner = self._new_refiner()
        self._multi: MultiPrediction | None = None
        self._hard_models: np.ndarray | None = None  # the "likely" stage's hard models
        self._vertex_linear: list[Prediction] = []  # every vertex's prediction
        self.estimate = PlantEstimate.nominal(1 + len(self.vertices)) if self.vertices else None
        self._x_pred_models: np.ndarray | None = None
        self.estimate_log: list[np.ndarray] = []
        self.robust_log: list[tuple[np.ndarray, ...]] = []  # per step, see _envelope
        noise = (0.0, 0.0) if s.robust is None else (s.robust.noise_q_rad, s.robust.noise_qd_rad_s)
        self._noise = SIGMAS * np.repeat(np.asarray(noise), n)  # (nx,) on [q; qdot]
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

    def _update_members(self, t_s: float) -> None:
        """Which vertices the rows keep: all of them until the estimate has fitted
        MEMBER_FITS informative samples, then those it weighs at least MEMBER_SHARE of its
        heaviest weight. A vertex the measured motion rules out keeps no rows: from a
        state the real plant reached its prediction may make every plan look unsafe
        (measured: the heavy corner's elbow, predicted 0.3 mrad under its limit, held a
        plant at inertia x0.83 in a period-2 cycle 55 mrad short of its target)."""
        estimate = self.estimate
        if estimate is None or estimate.fits < MEMBER_FITS:
            return
        w = estimate.weights
        keep = tuple(k for k in range(len(self.vertices)) if w[k + 1] >= MEMBER_SHARE * w.max())
        if keep != self.members:
            self.members = keep
            self.member_log.append((t_s, keep))
            self.refiner = self._new_refiner()
            self._friction_by = {}

    def _cost(self, prediction: Prediction) -> tuple[np.ndarray, np.ndarray]:
        """(P, q) of the tracking cost: on the nominal prediction, or with an uncertainty
        set on the blend of the models that :class:`PlantEstimate` weighs, plus
        PLAN_CONTINUITY lambda^2 |z - z_shifted|^2 / 2 (the previous plan one sample on)."""
        P, q = self._tracking_cost(prediction)
        if not self.members:  # the nominal governor, or a set the motion shrank to it
            return P, q
        lam2 = PLAN_CONTINUITY * self._weights.lam2
        P = P.copy()
        P.flat[:: prediction.nz + 1] += lam2
        shifted = self._shifted(prediction.nz)
        return P, (q if shifted is None else q - lam2 * shifted)

    def _tracking_cost(self, prediction: Prediction) -> tuple[np.ndarray, np.ndarray]:
        """The paper's tracking cost on the nominal prediction, or with member vertices
        on the lightest plant among them and the nominal (:meth:`_cost_vertex`)."""
        light = self._cost_vertex()
        if light is None or self._multi is None or self._multi.models[0] is not prediction:
            return tracking_cost(prediction, self._q_des, self._weights)
        rows = self._vertex_linear[light].angle_rows()
        return tracking_cost(prediction, self._q_des, self._weights, rows=rows)

    def _cost_vertex(self) -> int | None:
        """The member vertex the cost predicts with: the lightest (inertia, then payload),
        if lighter than the nominal (1, 0); None for the nominal.

        The paper's MPC (light lambda) tolerates a plant heavier than its model but not a
        lighter one. Measured, the nominal governor on the paper's arm settles for plant
        inertia x0.85 to x1.3 and falls into a period-2 cycle at x0.8 and below (a step of
        q1 to 0.27 rad, and the paper's step); a cost on a blend of the models fitted to
        the motion, though close to the plant, still cycled where the elbow's share came
        out heavy (plant x0.75 with 0.5 kg). On the lightest member the paper's step
        costs 0.189 / 0.203 rad s of IAE against the nominal governor's 0.188 / 0.198.
        """
        if not self.members:
            return None
        k = min(self.members, key=lambda v: (self.vertices[v].inertia, self.vertices[v].payload_kg))
        lighter = (self.vertices[k].inertia, self.vertices[k].payload_kg) < (1.0, 0.0)
        return k if lighter else None

    def _shrink(self, lin: Linearization) -> np.ndarray | None:
        """Per output channel (every model's), how far the measurement noise can move
        the predicted outputs: SIGMAS standard deviations on the measured angles, and
        through the torque map's state Jacobian on the torques; None without noise."""
        if not self._noise.any():
            return None
        n = self.arm.n
        one = np.concatenate((self._noise[:n], np.dot(np.abs(lin.T_x), self._noise)))
        return np.tile(one, 1 + len(self.members))

    def _vertex_predictions(
        self, prediction: Prediction, x: np.ndarray, z_nominal: np.ndarray
    ) -> MultiPrediction | None:
        """Every vertex's prediction from the measured state, with the nominal's
        nonlinear torque corrections along the nominal plan (their PD law is the same:
        what differs is the plant that answers it)."""
        if not self.vertices:
            return None
        s = self.settings
        n = self.arm.n
        offset = None
        if prediction.offset is not None or prediction.H2s is not None:
            # the nominal's torque along z° with its corrections, less its single map's
            xa = prediction.augmented(z_nominal)
            single = np.dot(prediction.H2, xa[:, : prediction.horizon]).reshape(
                prediction.substeps, 2 * n, prediction.horizon
            )
            offset = prediction.outputs_by_step(z_nominal, xa) - single
            offset[:, :n, :] = 0.0
        models = [prediction]
        for vertex in self.vertices:
            lin_v = vertex.linearizer.linearize(x, self.r_prev)
            p_v = predict(
                lin_v,
                x0=x,
                r_prev=self.r_prev,
                v=self.v,
                substeps=self.substeps,
                horizon=s.horizon,
                control_horizon=s.control_horizon,
            )
            p_v.offset = None if offset is None else offset.copy()
            models.append(p_v)
        self._vertex_linear = models[1:]
        return MultiPrediction([prediction, *(models[1 + k] for k in self.members)])

    def _build_vertices(self) -> list[Vertex]:
        """The uncertainty set's corners as plants under this governor's PD law."""
        s = self.settings
        if s.robust is None:
            return []
        out = []
        gains = PDGains(self.kp, self.kd)
        for inertia, payload in s.robust.vertices():
            plant = varied_arm(self.arm, inertia_scale=inertia, payload_kg=payload)
            out.append(
                Vertex(
                    inertia=inertia,
                    payload_kg=payload,
                    linearizer=Linearizer(self.arm, self.kp, self.kd, plant=plant),
                    check=SampleCheck(
                        self.arm, gains, PDMode(s.pd_mode), s.coulomb_deadband_rad_s, plant=plant
                    ),
                )
            )
        return out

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
        if self.estimate is not None and self._x_pred_models is not None:
            self.estimate.update(
                x, self._x_pred_models, self._noise / SIGMAS, self.settings.sample_time_s
            )
            self._update_members(t_s)

        s = self.settings
        lin = self.linearizer.linearize(x, self.r_prev)
        self.refiner.start_step(q, self._shrink(lin))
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
            self._multi = self._vertex_predictions(prediction, x, z_nominal) if finite else None
            q_des = self.reference.positions(t_s + self._sample_t)
            if self.vertices and s.constrained:
                q_des = self._admissible(q_des)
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
        if self.estimate is not None:
            self._x_pred_models = (
                np.asarray(
                    [xa[: 2 * n, 1], *(p.augmented(z)[: 2 * n, 1] for p in self._vertex_linear)]
                )
                if self._multi is not None and finite
                else None
            )
            self.estimate_log.append(self.estimate.weights.copy())
            self.robust_log.append(self._envelope(z))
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
        multi = self._multi
        return multi if multi is not None and multi.models[0] is prediction else prediction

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
    def bounds(self) -> list[Any]:
        """This step's output bounds (joint, torque; empty when unconstrained)."""
        return self.refiner.bounds

    @property
    def lin_drift(self) -> dict[str, float]:
        """Largest change of A_h, B_h, T_x, T_r along the run (see
        :func:`refgov.governor.report.linearization_drift`)."""
        return linearization_drift(self._drift_log, 2 * self.arm.n)

    def _envelope(self, z: np.ndarray) -> tuple[np.ndarray, ...]:
        """The applied plan's predicted outputs over the set, per predicted sample i
        (Np, n) each: the lowest and highest angle and commanded torque of any model in
        the rows (the nominal and the member vertices) over the sample's physics steps,
        then the nominal's own lowest and highest torque; and the members' count (for
        the recording)."""
        multi = self._multi
        n = self.arm.n
        Y = multi.outputs_by_step(z) if multi is not None else None
        if Y is None:
            nan = np.full((self.settings.horizon, n), np.nan)
            return nan, nan, nan, nan, nan, nan, 0
        models = Y.shape[1] // (2 * n)
        per = Y.reshape(Y.shape[0], models, 2 * n, Y.shape[2])  # (m, S, ny, Np)
        lo, hi = per.min(axis=(0, 1)).T, per.max(axis=(0, 1)).T  # (Np, ny)
        nom_lo, nom_hi = per[:, 0].min(axis=0).T, per[:, 0].max(axis=0).T
        return (
            lo[:, :n],
            hi[:, :n],
            lo[:, n:],
            hi[:, n:],
            nom_lo[:, n:],
            nom_hi[:, n:],
            len(self.members),
        )

    def _admissible(self, q_des: np.ndarray) -> np.ndarray:
        """The desired angles (Np+1, n) within the joint rows' bounds (limits less the
        back-off and the noise's tightening): under an uncertainty set a target beyond a
        limit made the cost pull the models' joint rows taut and the plan alternate
        between their faces (a period-2 cycle with the elbow 50 mrad short)."""
        lo, hi = self.arm.joint_limits_rad[:, 0], self.arm.joint_limits_rad[:, 1]
        back = JOINT_MARGIN_RAD + self._noise[: self.arm.n]
        return np.clip(q_des, lo + back, hi - back)

    def _likely(self) -> np.ndarray:
        """(1 + members,) bool: the models of the view the estimate of the plant weighs
        at least :data:`LIKELY_SHARE` of the heaviest weight (the nominal alone without
        one)."""
        models = 1 + len(self.members)
        if self.estimate is None:
            out = np.zeros(models, dtype=bool)
            out[0] = True
            return out
        w = self.estimate.weights[[0, *(1 + k for k in self.members)]]
        return w >= LIKELY_SHARE * w.max()

    def _verify_vertices(self, z: np.ndarray, skip_first: bool) -> float:
        """The applied sample of every vertex model, simulated where it nears a bound
        (that plant under the PD law); its outputs corrected to the simulation's, and
        the largest excess over the rows (beyond the applied sample's room) returned."""
        multi = self._multi
        if multi is None:
            return -np.inf
        n, m = self.arm.n, multi.substeps
        nx = 2 * n
        worst = -np.inf
        members = [self.vertices[k] for k in self.members]
        for model, (vertex, p_v) in enumerate(zip(members, multi.models[1:], strict=True), start=1):
            xa = p_v.augmented(z)
            y = p_v.sample_outputs(xa, 0)
            if not self._near_bounds(y):
                continue
            q_sim, _, tau_sim, x_end = vertex.check.simulate(
                xa[:nx, 0], xa[nx : nx + n, 0][None, :], m
            )
            vertex.simulations += 1
            correction = np.concatenate((q_sim - y[:, :n], tau_sim - y[:, n:]), axis=1)
            if p_v.offset is None:
                p_v.offset = np.zeros((m, 2 * n, p_v.horizon))
            p_v.offset[:, :, 0] += correction
            p_v.shift_free(1, x_end - xa[:nx, 1])
            hard = self._hard_models
            if hard is None or hard[model]:  # a soft model's rows may be passed
                worst = max(worst, self._sample_excess(y + correction, skip_first))
        return worst

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict[str, Any]:
        """The ``governor`` entry of ``metrics.json``."""
        return governor_summary(self)

    def trace(self) -> Any:
        """The governor's data for the rerun recording."""
        return governor_trace(self)
