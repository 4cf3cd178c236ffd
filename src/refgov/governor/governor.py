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
4. finds the plan: the QP for Nu reference increments, its fallbacks when a solve fails
   or the budget is spent (:mod:`refgov.governor.fallback`), each plan checked on the
   nonlinear model (:mod:`refgov.governor.verify`), and applies its first move:
   r = r_prev + dr_0.

:class:`Governor` composes those parts: it owns the state between steps (the reference,
the disturbance estimate, the last plan, the working set) and the run's
:class:`~refgov.governor.log.GovernorLog`; each step's working values live in a
:class:`~refgov.governor.step.StepContext`. With an uncertainty set, the set's models
are :class:`~refgov.governor.robust.RobustModels`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from refgov.arm import Arm
from refgov.collision import CollisionPairs
from refgov.errors import ConfigError
from refgov.governor.certified import CertifiedPlans
from refgov.governor.certify import Certifier
from refgov.governor.constraints import (
    TORQUE_MARGIN,
    IncrementBound,
    OutputBound,
    joint_limits,
    torque_limits,
    velocity_limits,
)
from refgov.governor.cost import TrackingCost
from refgov.governor.distance import DistanceBound, distance_limits, middle_angles
from refgov.governor.fallback import FallbackChain
from refgov.governor.free_response import SKIP_FRACTION, FreeResponse, nominal_plan
from refgov.governor.linearization import Linearizer
from refgov.governor.log import EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource
from refgov.governor.prediction import predict
from refgov.governor.qp import CostWeights
from refgov.governor.refinement import Refiner
from refgov.governor.robust import RobustModels, Vertex, shrink
from refgov.governor.settings import GovernorSettings
from refgov.governor.simulate import SampleSimulator
from refgov.governor.solver import check_solver
from refgov.governor.step import StepContext
from refgov.governor.summary import governor_summary, linearization_drift
from refgov.governor.terminal import TerminalSet
from refgov.governor.uncertainty import SIGMAS
from refgov.governor.verify import VERIFY_FRACTION, PlanVerifier
from refgov.pd import PDGains, PDMode
from refgov.reference import Reference

__all__ = ["Governor"]


def _logged(name: str, doc: str) -> Any:
    """A read-only view of the log's ``name`` (the governor's records, by their old names)."""
    return property(lambda self: getattr(self.log, name), doc=doc)


@dataclass(eq=False)
class Governor:
    """The MPC-NSL governor as the PD layer's supervisor (see the module docstring).

    Attributes:
        arm, reference, settings, kp, kd, substeps: what defines it (its inputs).
        linearizer, increment, free_response, simulator, robust_models, verifier, cost,
            chain: its parts (``free_response`` and ``simulator`` None with
            ``prediction="point"``, ``robust_models`` None for the nominal governor).
        noise_sigmas: (nx,) SIGMAS standard deviations of the measurement noise on
            [q; qdot], by which the rows are tightened.
        certified: the certified plan and the certification of new ones on the nonlinear
            closed loop (None for the unconstrained governor, the single-point
            prediction and the zero-order-hold PD).
        refiner, r_prev, v, x_pred, last_plan: the state between steps (the working set,
            the reference, the disturbance estimate, the one-sample prediction, the
            applied plan).
        log: the run's records.
    """

    arm: Arm
    reference: Reference
    settings: GovernorSettings
    kp: np.ndarray
    kd: np.ndarray
    substeps: int
    linearizer: Linearizer = field(init=False)
    increment: IncrementBound = field(init=False)
    noise_sigmas: np.ndarray = field(init=False, repr=False)
    free_response: FreeResponse | None = field(init=False, default=None)
    simulator: SampleSimulator | None = field(init=False, default=None)
    robust_models: RobustModels | None = field(init=False, default=None)
    verifier: PlanVerifier = field(init=False)
    cost: TrackingCost = field(init=False)
    chain: FallbackChain = field(init=False)
    refiner: Refiner = field(init=False)
    r_prev: np.ndarray | None = field(init=False, default=None)
    v: np.ndarray = field(init=False)
    x_pred: np.ndarray | None = field(init=False, default=None)
    last_plan: Plan | None = field(init=False, default=None)
    certified: CertifiedPlans | None = field(init=False, default=None)
    distance: DistanceBound | None = field(init=False, default=None, repr=False)
    _distance_models: dict[int, Any] = field(init=False, default_factory=dict, repr=False)
    log: GovernorLog = field(init=False, default_factory=GovernorLog)
    last_step: StepContext | None = field(init=False, default=None, repr=False)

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
        self.noise_sigmas = SIGMAS * np.repeat(np.asarray(noise), n)  # (nx,) on [q; qdot]
        self.robust_models = RobustModels.build(self.arm, self.kp, self.kd, s, self.noise_sigmas)
        pairs = CollisionPairs(self.arm) if s.constrained and s.collisions else None
        pairs = pairs if pairs is not None and len(pairs) else None
        if pairs is not None:
            self.distance = distance_limits(pairs, s.min_distance_m, 0)
        self.refiner = self._new_refiner()
        margin_nm = TORQUE_MARGIN * self.arm.torque_limits_nm
        if s.prediction == "nsl":
            self.free_response = FreeResponse(self.linearizer, SKIP_FRACTION * margin_nm)
            self.simulator = SampleSimulator(
                self.arm,
                PDGains(self.kp, self.kd),
                PDMode(s.pd_mode),
                s.coulomb_deadband_rad_s,
            )
        self.verifier = PlanVerifier(
            arm=self.arm,
            kp=self.kp,
            kd=self.kd,
            sample_time_s=s.sample_time_s,
            linearizer=self.linearizer,
            simulator=self.simulator,
            tol_nm=VERIFY_FRACTION * margin_nm,
            robust=self.robust_models,
            log=self.log,
        )
        weights = CostWeights.build(s.psi, s.lam, s.horizon, s.control_horizon)
        self.cost = TrackingCost(n, weights, self.robust_models)
        self.chain = FallbackChain(
            arm=self.arm,
            settings=s,
            increment=self.increment,
            verifier=self.verifier,
            cost=self.cost,
            robust=self.robust_models,
            log=self.log,
        )
        self.v = np.zeros(2 * n)
        if s.constrained and s.prediction == "nsl" and PDMode(s.pd_mode) is PDMode.PHYSICS:
            speed = None if s.velocity_limit_rad_s is None else np.asarray(s.velocity_limit_rad_s)
            checked = None if pairs is None else CollisionPairs(self.arm)
            terminal = TerminalSet(
                self.arm,
                self.kp,
                self.kd,
                velocity_limit=speed,
                collision=checked,
                min_distance_m=s.min_distance_m,
            )
            certifier = Certifier(
                arm=self.arm,
                gains=PDGains(self.kp, self.kd),
                mode=PDMode(s.pd_mode),
                coulomb_deadband=s.coulomb_deadband_rad_s,
                terminal=terminal,
                substeps=self.substeps,
                horizon=s.horizon,
                plants=[v.plant for v in self.vertices],
                noise=self.noise_sigmas,
                velocity_limit=speed,
                collision=checked,
                min_distance_m=s.min_distance_m,
            )
            self.certified = CertifiedPlans(
                certifier, self.chain, self.robust_models, self.log, s.control_horizon
            )

    @property
    def horizon_t(self) -> np.ndarray:
        """(Np,) the predicted samples' times after the step, s."""
        s = self.settings
        return s.sample_time_s * np.arange(1, s.horizon + 1)

    def _new_refiner(self) -> Refiner:
        """The working set over the nominal's rows and those of the member vertices
        (model s of the view: the s-th member)."""
        n, s = self.arm.n, self.settings
        bounds: list[OutputBound] = []
        if s.constrained:
            for model in range(1 + len(self.members)):
                bounds.append(joint_limits(n, self.arm.joint_limits_rad, model=model))
                bounds.append(
                    torque_limits(n, self.arm.torque_limits_nm, self.arm.coulomb_nm, model=model)
                )
            # the derived bounds (each model's speeds and distances) after every output
            first = 2 * n * (1 + len(self.members))
            for model in range(1 + len(self.members)):
                if s.velocity_limit_rad_s is not None:
                    speed = np.asarray(s.velocity_limit_rad_s)
                    bounds.append(velocity_limits(speed, first, model=model))
                    first += n
                if self.distance is not None and self.distance.distances is not None:
                    k = self.distance.channels.size
                    vertex = -1 if model == 0 else self.members[model - 1]
                    distances = self._distance_models.setdefault(
                        vertex, replace(self.distance.distances)
                    )
                    bounds.append(
                        replace(
                            self.distance,
                            name="distance" if model == 0 else f"distance@{model}",
                            channels=np.arange(k) + first,
                            distances=distances,
                        )
                    )
                    first += k
        return Refiner(n, bounds, self.increment, self.arm.joint_limits_rad)

    # ------------------------------------------------------------------ the step
    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One governor step at time ``t_s``; returns the PD reference (r, 0, 0)."""
        t0 = time.perf_counter()
        n = self.arm.n
        s = self.settings
        log = self.log
        x = np.concatenate((q, qd))
        if self.r_prev is None:
            self.r_prev = q.copy()  # the reference starts where the arm rests
        if self.x_pred is not None and s.disturbance_gain > 0:
            self.v = self.v + s.disturbance_gain * (x - self.x_pred)
        robust = self.robust_models
        if robust is not None and robust.observe(x, s.sample_time_s, t_s):
            self.refiner = self._new_refiner()  # the rows of the vertices now members

        lin = self.linearizer.linearize(x, self.r_prev)
        self.refiner.start_step(q, shrink(self.noise_sigmas, lin, 1 + len(self.members)), qd)
        log.drift_log.append((lin.closed, lin.torque))  # fresh arrays, never written
        ctx = StepContext(
            t_s=t_s,
            started_s=t0,
            lin=lin,
            refiner=self.refiner,
            q_des=np.zeros((s.horizon + 1, n)),
            nominal_r0=np.zeros(n),
        )
        self.last_step = ctx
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
                previous = None if last is None or last.source is PlanSource.HOLD else last.z
                z_nominal = nominal_plan(previous, n, prediction.nz)
                ctx.nominal_r0 = self.r_prev + z_nominal[:n]
                log.nsl_log.append(self.free_response.apply(prediction, lin, z_nominal))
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
            if self.distance is not None and finite:
                # each model's distance rows are linearised along its nominal plan
                view = robust.multi if robust is not None and robust.multi is not None else None
                for bound in self.refiner.base_bounds:
                    if isinstance(bound, DistanceBound) and bound.distances is not None:
                        own = prediction if view is None else view.models[bound.model]
                        bound.distances.nominal = middle_angles(own, z_nominal)
            q_des = self.reference.positions(t_s + s.sample_time_s * np.arange(0, s.horizon + 1))
            if robust is not None and s.constrained:
                q_des = robust.admissible(q_des)
            ctx.q_des = q_des
            P, qv = self.cost(prediction, q_des, self.last_plan)
        box = self.increment.box(prediction.nz)
        t2 = time.perf_counter()

        if finite and np.isfinite(P).all() and np.isfinite(qv).all():
            plan, build_extra, solve_ms = self.chain.plan(
                ctx, prediction, P, qv, box, self.last_plan
            )
        else:  # never a silent garbage plan: say why the reference is held
            finite = False
            detail = f"prediction not finite at q = {np.round(q, 6).tolist()} rad"
            log.event(t_s, EventKind.HOLD, detail)
            plan = Plan(np.zeros(prediction.nz), prediction, PlanSource.HOLD, 0, 0)
            build_extra, solve_ms = 0.0, 0.0
        if self.certified is not None and finite:
            plan = self.certified.admit(ctx, x, plan, P, qv, box, self.last_plan, self.members)
        z = plan.z
        dr0 = z[:n]
        at_bound = s.max_increment_rad * (1 - 1e-6)
        if float(np.abs(z).max()) >= at_bound:
            log.box_active_steps += 1
            if float(np.abs(dr0).max()) >= at_bound:
                log.box_applied_steps += 1
        r = self.r_prev + dr0
        xa = plan.xa if plan.xa is not None else plan.prediction.augmented(z)
        # the next step's disturbance estimate compares its state with this one-sample
        # prediction; an overflowed one would poison v (and every later prediction)
        self.x_pred = xa[: 2 * n, 1] if finite else None  # this step's own array
        if robust is not None:
            robust.record(xa, z, finite, s.horizon)
        self.r_prev = r
        self.last_plan = plan

        log.t_log.append(t_s)
        log.r_log.append(r)  # a new array every step (r_prev + dr0), never written
        log.pred_log.append(xa[:n, 1:].T.copy())
        log.active_log.append(plan.active)
        log.refinements.append(plan.refinements)
        log.simulated_log.append(ctx.simulated)
        t3 = time.perf_counter()
        log.timings["linearize_ms"].append((t1 - t0) * 1e3)
        log.timings["build_ms"].append((t2 - t1) * 1e3 + build_extra)
        log.timings["solve_ms"].append(solve_ms)
        log.timings["step_ms"].append((t3 - t0) * 1e3)
        return r, np.zeros(n), np.zeros(n)

    # ------------------------------------------------------------------ views
    @property
    def vertices(self) -> list[Vertex]:
        """The uncertainty set's corners (empty for the nominal governor)."""
        return [] if self.robust_models is None else self.robust_models.vertices

    @property
    def members(self) -> tuple[int, ...]:
        """The vertices whose rows the QP keeps (indices into :attr:`vertices`)."""
        return () if self.robust_models is None else self.robust_models.members

    @property
    def bounds(self) -> list[OutputBound]:
        """This step's output bounds (joint, torque; empty when unconstrained)."""
        return self.refiner.bounds

    @property
    def lin_drift(self) -> dict[str, float]:
        """Largest change of A_h, B_h, T_x, T_r along the run (see
        :func:`refgov.governor.summary.linearization_drift`)."""
        return linearization_drift(self.log.drift_log, 2 * self.arm.n)

    t_log = _logged("t_log", "Step times, s.")
    r_log = _logged("r_log", "Applied references, one (n,) per step.")
    pred_log = _logged("pred_log", "The applied plans' predicted angles, one (Np, n) per step.")
    active_log = _logged("active_log", "Active rows per step.")
    nsl_log = _logged("nsl_log", "The free response's information per step.")
    verify_log = _logged("verify_log", "The verification's largest torque correction, N m.")
    simulated_log = _logged("simulated_log", "Whether the step simulated the closed loop.")
    events = _logged("events", "The run's events (t_s, kind, detail).")
    timings = _logged("timings", "Step, linearise, build and solve times, ms.")
    refinements = _logged("refinements", "Re-solves per step.")
    solve_calls_ms = _logged("solve_calls_ms", "Every QP solve's time, ms.")
    qp_failures = _logged("qp_failures", "Steps whose hard QP failed.")
    box_active_steps = _logged("box_active_steps", "Steps with the increment box active.")
    box_applied_steps = _logged("box_applied_steps", "Steps applying a move on the box.")
    closed_form_steps = _logged("closed_form_steps", "Steps that took the closed form.")
    refinement_cap_steps = _logged("refinement_cap_steps", "Steps at the re-solve cap.")
    deadline_steps = _logged("deadline_steps", "Steps that reached the deadline.")

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict[str, Any]:
        """The ``governor`` entry of ``metrics.json``."""
        return governor_summary(self.log, self.settings, self.robust_models, self.arm.n)
