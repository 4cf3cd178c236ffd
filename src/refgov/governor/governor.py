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
from refgov.governor.qp import CostWeights, assemble, check_weights, tracking_cost
from refgov.governor.refinement import Refiner
from refgov.governor.report import governor_summary, governor_trace, linearization_drift
from refgov.governor.solver import QPResult, check_solver, solve_qp
from refgov.governor.uncertainty import (
    SIGMAS,
    MultiPrediction,
    PlantEstimate,
    UncertaintySet,
)
from refgov.governor.verification import SampleCheck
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

STAGES = ("qp", "softened", "relaxed", "soft")
"""The QP stages of a step, in order, each tried when the one before it fails: all rows
hard; the rows after the applied sample soft (a plan whose applied sample keeps every
row although a later one cannot: measured, a later sample 9 um past its 1 mrad back-off
made the hard QP infeasible, and the all-soft QP then let the applied sample pass the
limit by 0.5 mrad); no joint rows in the applied sample; every row soft."""

ROBUST_STAGES = ("qp", "likely", "softened", "relaxed", "soft")
"""The stages with an uncertainty set: after the hard QP over every model, "likely" keeps
hard only the rows of the models the estimate of the plant weighs (at least
LIKELY_SHARE of the heaviest weight), the others' rows soft. From a state the measured
motion reached, a model the motion contradicts may have no safe plan at all: a light
plant (inertia x0.7) swinging at speed, the heavy vertex from its state could not keep
the torque limit in the very next sample under any reference (335 N m), and the
"softened" stage that keeps every model's next sample hard found nothing better than
22.8 N m over on the real plant."""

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
class Plan:
    """A solved step: increments z, the prediction they were computed on, how."""

    z: np.ndarray
    prediction: Prediction
    how: str  # "closed-form", "qp", "relaxed", "soft", "shifted", "hold", "deadline"
    active: int
    refinements: int
    xa: np.ndarray | None = None  # prediction.augmented(z), when already computed


@dataclass
class Vertex:
    """A corner of the uncertainty set: that plant under the governor's PD law."""

    inertia: float
    payload_kg: float
    linearizer: Linearizer
    check: SampleCheck
    simulations: int = 0


class _DeadlineError(Exception):
    """The step's real-time budget is spent (internal: caught by the fallback chain)."""


@dataclass
class Governor(PlanChecks):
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
        for stage in ROBUST_STAGES if self.vertices else STAGES:
            try:
                plan, b_ms, s_ms, result = self._refine(
                    prediction,
                    P,
                    qv,
                    box,
                    soft={"soft": True, "softened": "later", "likely": "models"}.get(stage, False),
                    skip_first=stage in ("relaxed", "soft"),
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
            if stage == "softened" and self._shift_is_safe(prediction):
                # the previous plan's next sample keeps every row on the nonlinear model,
                # where the linearised QP found none: a safer move than relaxing a row
                self.events.append((t_s, "shifted", "its next sample verified"))
                return (
                    Plan(self._shifted(prediction.nz), prediction, "shifted", 0, 0),
                    (build_ms),
                    solve_ms,
                )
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

    def _shift_is_safe(self, prediction: Prediction) -> bool:
        """Whether the previous plan, shifted, keeps every row over the sample it would
        apply, simulated on the nonlinear closed loop (MPC-NSL only), of the nominal and
        of every member vertex."""
        z = self._shifted(prediction.nz)
        if z is None or self.sample_check is None or not self.refiner.bounds:
            return False
        n = self.arm.n
        xa = prediction.augmented(z)
        x0, r0 = xa[: 2 * n, 0], xa[2 * n : 3 * n, 0][None, :]
        # with an uncertainty set, on every plant that keeps rows (the member vertices)
        checks = [self.sample_check, *(self.vertices[k].check for k in self.members)]
        for check in checks:
            q_sim, _, tau_sim, _ = check.simulate(x0, r0, prediction.substeps)
            if self._sample_excess(np.concatenate((q_sim, tau_sim), axis=1)) > 0.0:
                return False
        return True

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
        if self._screen(prediction, z, False, xa)[0]:  # the box included
            return None
        version = self._view(prediction).version
        resolve = self._verify(prediction, xa, z=z)
        if self._view(prediction).version != version:
            xa = prediction.augmented(z)
        if resolve:
            self._screen(prediction, z, False, xa)  # the rows it now breaks
            return None
        active = self.refiner.keep_active(self._view(prediction), z)  # carry near-active rows
        return Plan(z, prediction, "closed-form", active, 0, xa)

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
        soft: bool | str,
        skip_first: bool = False,
    ) -> tuple[Plan | None, float, float, QPResult | None]:
        """Solve with the working set, add violated rows, verify, repeat. None if a solve
        fails (or the step's solve budget is spent).

        ``skip_first`` leaves out the joint rows of the first sample (the next Ts), which
        the reference can barely influence: the relaxed stage of the fallback chain.
        """
        refiner = self.refiner
        self._hard_models = self._likely() if soft == "models" else None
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
            rows = refiner.output_rows(self._view(prediction))
            # "later": the rows after the applied sample soft, the applied sample's hard;
            # "models": the rows of the models the estimate finds unlikely soft
            if soft == "later":
                mask = refiner.row_samples() > 0
            elif soft == "models":
                mask = ~self._likely()[refiner.row_models()]
            else:
                mask = bool(soft)
            Pa, qa, G, h = assemble(P, qv, refiner.box_subset(box, bool(rows)), rows, soft=mask)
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
            violated, added = self._screen(prediction, z, skip_first, xa)
            version = self._view(prediction).version
            # a soft stage's plan may leave rows violated (their slack): its applied
            # sample is verified all the same once no row is missing
            checked = not violated or (bool(soft) and not added)
            if checked and self._verify(prediction, xa, skip_first, z):
                xa = prediction.augmented(z)
                violated, added = self._screen(prediction, z, skip_first, xa)
                added = max(added, violated, 1)  # rows already present changed: solve again
            elif self._view(prediction).version != version:
                xa = prediction.augmented(z)  # the verified plan, on the moved free response
            if self._cost_stale:  # the free response moved: so did the cost's linear term
                qv = self._cost(prediction)[1]
                self._cost_stale = False
            build_ms += (time.perf_counter() - tb) * 1e3
            if added and refinement == MAX_REFINEMENTS:
                # the plan is used, but it was not checked clean: say so
                self.refinement_cap_steps += 1
            if added == 0 or refinement == MAX_REFINEMENTS:
                active = refiner.keep_active(self._view(prediction), z)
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
