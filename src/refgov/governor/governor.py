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
from collections import deque
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError
from refgov.governor.budget import RESERVE_MS, Budget, Work
from refgov.governor.certified import (
    BUDGET_ROUNDS,
    CERTIFY_ROUNDS,
    Admission,
    CertifiedPlans,
)
from refgov.governor.certify import Certificate, Certifier
from refgov.governor.constraints import (
    TORQUE_MARGIN,
    IncrementBound,
    OutputBound,
    joint_limits,
    torque_limits,
)
from refgov.governor.cost import TrackingCost
from refgov.governor.fallback import FallbackChain
from refgov.governor.free_response import (
    SKIP_FRACTION,
    FreeResponse,
    FreeResponseInfo,
    nominal_plan,
)
from refgov.governor.linearization import Linearizer
from refgov.governor.log import EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource, shifted_moves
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
from refgov.reference import Reference, Step

__all__ = ["Governor"]


PREDICT = Work("predict")
"""The unit of a linearisation with its prediction, free response and cost."""

MAX_DELAY = 30
"""Most steps a budgeted job plans ahead."""

BUDGET_COLLECT = 10
"""A budgeted governor's samples simulated past a rejected plan's first broken one."""

JOB_HISTORY = 5
"""Recent jobs' costs kept (the last one sets how far ahead the next one plans)."""


@dataclass(frozen=True)
class Planned:
    """What a planning job found: the plan to apply at its step, its admission (None
    without certification), whether its prediction was finite, the plan's augmented
    states, the job's context and its free response's information."""

    plan: Plan
    admission: Admission | None
    finite: bool
    xa: np.ndarray
    ctx: StepContext
    nsl: FreeResponseInfo | None


@dataclass(eq=False)
class Job:
    """A planning job: the step it plans for, the reference in force when it was
    started, its generator, the unit it waits to do, its result and its cost so far."""

    start: int
    r_prev: np.ndarray
    work: Generator[Work, None, Planned]
    announced: Work | None = None
    result: Planned | None = None
    units: int = 0
    ms: float = 0.0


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
    budget: Budget = field(init=False)
    _job: Job | None = field(init=False, default=None, repr=False)
    _job_costs: deque[tuple[int, float]] = field(init=False, repr=False)
    _pred: np.ndarray = field(init=False, repr=False)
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
        self.budget = Budget(deadline_ms=s.deadline_ms, work=s.work_budget)
        self._job_costs = deque(maxlen=JOB_HISTORY)
        self._pred = np.zeros((s.horizon, n))
        if s.constrained and s.prediction == "nsl" and PDMode(s.pd_mode) is PDMode.PHYSICS:
            terminal = TerminalSet(self.arm, self.kp, self.kd)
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
            )
            unlimited = self.budget.unlimited
            self.certified = CertifiedPlans(
                certifier,
                self.chain,
                self.robust_models,
                self.log,
                s.control_horizon,
                rounds=CERTIFY_ROUNDS if unlimited else BUDGET_ROUNDS,
                collect=s.horizon if unlimited else BUDGET_COLLECT,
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
        bounds = []
        if s.constrained:
            for model in range(1 + len(self.members)):
                bounds.append(joint_limits(n, self.arm.joint_limits_rad, model=model))
                bounds.append(
                    torque_limits(n, self.arm.torque_limits_nm, self.arm.coulomb_nm, model=model)
                )
        return Refiner(n, bounds, self.increment, self.arm.joint_limits_rad)

    # ------------------------------------------------------------------ the step
    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray, target: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One governor step at time ``t_s`` from the measured ``q`` (rad), ``qd``
        (rad/s); returns the PD reference (r, 0, 0). ``target``: hold the desired
        angles at these from now on (:meth:`retarget`); None keeps the reference.

        The plan is a job (:meth:`_planning`): with no budget it runs to its end within
        the step, from the measured state. With a budget it plans for a later step,
        from the state the certified plan leads to there (:meth:`_delay` samples on),
        and runs unit by unit as the budget allows, over as many steps as it takes;
        meanwhile each step applies the certified plan one sample on."""
        t0 = time.perf_counter()
        n = self.arm.n
        s = self.settings
        log = self.log
        budget = self.budget
        if target is not None:
            self.retarget(target)
        budget.start(t0)
        x = np.concatenate((q, qd))
        step = len(log.t_log)
        if self.r_prev is None:
            self.r_prev = q.copy()  # the reference starts where the arm rests
            self._pred = np.repeat(q[None, :], s.horizon, axis=0)
        if self.x_pred is not None and s.disturbance_gain > 0:
            self.v = self.v + s.disturbance_gain * (x - self.x_pred)
        robust = self.robust_models
        if robust is not None and robust.observe(x, s.sample_time_s, t_s):
            self.refiner = self._new_refiner()  # the rows of the vertices now members
        certified = self.certified
        held = certified.held(x, first=step == 0) if certified is not None else None

        job = self._job
        if job is not None and job.start < step:
            # planned for a step gone by: the next job plans farther ahead (its cost so far
            # is a lower bound of what a job takes)
            self._job_costs.append((2 * job.units, 2 * job.ms))
            job = self._job = None
            log.late_jobs += 1
        if job is None:
            job = self._job = self._new_job(step, t_s, x, held)
        spent = self._drive(job)
        planned = job.result if job.start == step else None
        if job.result is not None and job.start == step:
            self._job = None
        elif job.result is None:
            log.deadline_steps += 1
        applied = self._apply(t_s, x, planned, held)
        z = applied.z
        dr0 = z[:n]
        at_bound = s.max_increment_rad * (1 - 1e-6)
        if float(np.abs(z).max()) >= at_bound:
            log.box_active_steps += 1
            if float(np.abs(dr0).max()) >= at_bound:
                log.box_applied_steps += 1
        r = self.r_prev + dr0
        self.r_prev = r
        self.last_plan = applied
        log.t_log.append(t_s)
        log.r_log.append(r)  # a new array every step (r_prev + dr0), never written
        log.pred_log.append(self._pred.copy())
        log.active_log.append(applied.active)
        rows = applied.active_rows
        log.active_rows_log.append(rows if rows is not None else np.zeros((n, 3, 2), dtype=int))
        log.refinements.append(applied.refinements)
        log.simulated_log.append(bool(spent.get("simulated", 0.0)))
        log.timings["linearize_ms"].append(spent.get("predict", 0.0))
        log.timings["build_ms"].append(spent.get("build", 0.0))
        log.timings["solve_ms"].append(spent.get("solve", 0.0))
        log.timings["certify_ms"].append(spent.get("certify", 0.0))
        step_ms = (time.perf_counter() - t0) * 1e3
        log.timings["step_ms"].append(step_ms)
        if s.deadline_ms is not None and step_ms > s.deadline_ms:
            log.deadline_overruns += 1
        return r, np.zeros(n), np.zeros(n)

    def retarget(self, target: np.ndarray) -> None:
        """Track ``target`` (n,) rad from now on: the desired angles held there.

        Raises:
            ConfigError: not one finite angle per joint.
        """
        goal = np.asarray(target, dtype=float).reshape(-1)
        if goal.size != self.arm.n or not np.all(np.isfinite(goal)):
            raise ConfigError(
                f"target {np.asarray(target).tolist()}: expected {self.arm.n} finite angles "
                f"(rad) for joints {list(self.arm.joint_names)}"
            )
        if not isinstance(self.reference, Step) or not np.array_equal(self.reference.goal, goal):
            self.reference = Step(goal, goal)

    def _new_job(self, step: int, t_s: float, x: np.ndarray, held: Certificate | None) -> Job:
        """A job planning for step ``step + delay``, from the state the certified plan
        ``held`` reaches there (the measured ``x`` now, with no delay)."""
        delay = self._delay(held)
        r_prev = self.r_prev if self.r_prev is not None else x[: self.arm.n]
        work = self._planning(step + delay, t_s, x, held, delay, r_prev.copy())
        return Job(step + delay, r_prev.copy(), work)

    def _delay(self, held: Certificate | None) -> int:
        """Steps ahead a job plans: none without a budget (or without a certified plan
        to apply meanwhile), nor when the last job's work fits in a step; else that work
        over a step's, in steps."""
        budget = self.budget
        if budget.unlimited or held is None or self.certified is None:
            return 0
        if not self._job_costs:
            return 1
        units, ms = self._job_costs[-1]
        if budget.work is not None:
            capacity, expected = float(budget.work), float(units)
        else:
            capacity, expected = float(budget.deadline_ms or 0.0) - RESERVE_MS, ms
        if expected <= capacity:
            return 0
        return int(min(MAX_DELAY, np.ceil(expected / max(capacity, 1e-3))))

    def _drive(self, job: Job) -> dict[str, float]:
        """Run ``job``'s units while the budget allows; returns the step's time by kind
        of unit (ms) and ``simulated`` (samples simulated)."""
        budget = self.budget
        spent: dict[str, float] = {}
        while job.result is None:
            if job.announced is None:
                try:
                    job.announced = next(job.work)
                except StopIteration as done:
                    job.result = done.value
                    break
            work = job.announced
            if not budget.allows(work):
                break
            calls = len(self.log.solve_calls_ms)
            t = time.perf_counter()
            try:
                job.announced = next(job.work)
            except StopIteration as done:
                job.announced = None
                job.result = done.value
            ms = (time.perf_counter() - t) * 1e3
            budget.charge(work, ms)
            job.units += work.units
            job.ms += ms
            if work.kind == "solve":  # the solver's own time, and the rows' and checks'
                solver = sum(self.log.solve_calls_ms[calls:])
                spent["solve"] = spent.get("solve", 0.0) + solver
                spent["build"] = spent.get("build", 0.0) + max(ms - solver, 0.0)
            elif work.kind == "sample":
                spent["certify"] = spent.get("certify", 0.0) + ms
                spent["simulated"] = spent.get("simulated", 0.0) + work.units
            else:
                spent["predict"] = spent.get("predict", 0.0) + ms
        if job.result is not None:
            self._job_costs.append((job.units, job.ms))
        return spent

    def _planning(
        self,
        step: int,
        t_s: float,
        x: np.ndarray,
        held: Certificate | None,
        delay: int,
        r_now: np.ndarray,
    ) -> Generator[Work, None, Planned]:
        """The job planning for step ``step`` (``delay`` steps after ``t_s``): the
        linearisation, the prediction and cost, the QP stages, the certification. Each
        unit announced before it is done (:mod:`refgov.governor.budget`)."""
        n = self.arm.n
        s = self.settings
        log = self.log
        robust = self.robust_models
        last = self.last_plan
        r_prev = r_now
        if delay:  # from where the certified plan leads, with its references
            if held is None or self.certified is None:  # pragma: no cover - delay needs both
                raise RuntimeError("a delayed plan needs a certified plan")
            states = held.states
            if states is not None and states.shape[1] > delay:
                x = states[0, delay].copy()
            else:
                x = yield from self.certified.certifier.advance(x, held.refs, delay)
            r_prev = held.refs[min(delay, len(held.refs)) - 1].copy()
            for _ in range(delay):
                held = held.shifted()
            moves = held.moves(r_prev, s.control_horizon)
            last = Plan(moves, None, PlanSource.CERTIFIED, 0, 0)
            t_s = t_s + delay * s.sample_time_s
        yield PREDICT
        t0 = time.perf_counter()
        q = x[:n]
        lin = self.linearizer.linearize(x, r_prev)
        self.refiner.start_step(q, shrink(self.noise_sigmas, lin, 1 + len(self.members)))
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
        nsl = None
        # a prediction that overflows (an unstable linearisation) is caught below
        with np.errstate(over="ignore", invalid="ignore"):
            prediction = predict(
                lin,
                x0=x,
                r_prev=r_prev,
                v=self.v,
                substeps=self.substeps,
                horizon=s.horizon,
                control_horizon=s.control_horizon,
            )
            finite = bool(np.isfinite(prediction.XA0).all() and np.isfinite(prediction.SA).all())
            if self.free_response is not None and finite:
                previous = None if last is None or last.source is PlanSource.HOLD else last.z
                z_nominal = nominal_plan(previous, n, prediction.nz)
                ctx.nominal_r0 = r_prev + z_nominal[:n]
                nsl = self.free_response.apply(prediction, lin, z_nominal)
            else:
                z_nominal = np.zeros(prediction.nz)
            if robust is not None:
                robust.multi = (
                    robust.vertex_predictions(
                        prediction, x, z_nominal, r_prev, self.v, self.substeps, s
                    )
                    if finite
                    else None
                )
            q_des = self.reference.positions(t_s + s.sample_time_s * np.arange(0, s.horizon + 1))
            if robust is not None and s.constrained:
                q_des = robust.admissible(q_des)
            ctx.q_des = q_des
            P, qv = self.cost(prediction, q_des, last)
        box = self.increment.box(prediction.nz)
        if finite and np.isfinite(P).all() and np.isfinite(qv).all():
            plan, _, _ = yield from self.chain.steps(ctx, prediction, P, qv, box, last)
        else:  # never a silent garbage plan: say why the reference is held
            finite = False
            detail = f"prediction not finite at q = {np.round(q, 6).tolist()} rad"
            log.event(t_s, EventKind.HOLD, detail)
            plan = Plan(np.zeros(prediction.nz), prediction, PlanSource.HOLD, 0, 0)
        admission = None
        if self.certified is not None and finite:
            admission = yield from self.certified.admission(
                ctx, x, plan, P, qv, box, last, self.members, held
            )
            plan = admission.plan
        xa = plan.xa if plan.xa is not None else plan.prediction.augmented(plan.z)
        return Planned(plan, admission, finite, xa, ctx, nsl)

    def _apply(
        self, t_s: float, x: np.ndarray, planned: Planned | None, held: Certificate | None
    ) -> Plan:
        """The plan this step applies: the job's planned for it (when its certificate
        covers the measured state), else the certified plan one sample on, else the last
        plan shifted, unchecked; the records that go with it."""
        n, s, log = self.arm.n, self.settings, self.log
        robust, certified = self.robust_models, self.certified
        r_prev = self.r_prev if self.r_prev is not None else x[:n]
        admission = planned.admission if planned is not None else None
        if (
            planned is not None
            and admission is not None
            and certified is not None
            and admission.certificate is not None
            and not admission.certificate.covers(x, certified.certifier.terminal)
        ):
            log.late_jobs += 1  # planned from a state the arm did not reach
            planned, admission = None, None
        if planned is not None:
            if admission is not None and certified is not None:
                certified.record(t_s, admission)
            plan, xa = planned.plan, planned.xa
            if planned.nsl is not None:
                log.nsl_log.append(planned.nsl)
            # the next step's disturbance estimate compares its state with this one-sample
            # prediction; an overflowed one would poison v (and every later prediction)
            self.x_pred = xa[: 2 * n, 1] if planned.finite else None  # this step's array
            if robust is not None:
                robust.record(xa, plan.z, planned.finite, s.horizon)
            self._pred = xa[:n, 1:].T.copy()
            noise = shrink(self.noise_sigmas, planned.ctx.lin, 1)
            log.noise_torque_log.append(np.zeros(n) if noise is None else noise[n : 2 * n])
            return plan
        log.noise_torque_log.append(np.zeros(n))
        if self.free_response is not None:
            log.nsl_log.append(FreeResponseInfo())  # no plan of its own this step
        self._pred = np.vstack([self._pred[1:], self._pred[-1:]])
        if robust is not None:
            robust.record_held(s.horizon)
        nu, nz = s.control_horizon, n * s.control_horizon
        if held is not None and certified is not None:
            log.held_steps += 1
            certified.certificate = held
            states = held.states
            ahead = states is not None and states.shape[1] > 1
            self.x_pred = states[0, 1].copy() if states is not None and ahead else None
            return Plan(held.moves(r_prev, nu), None, PlanSource.CERTIFIED, 0, 0)
        if certified is not None:
            log.uncertified_steps += 1
            log.event(t_s, EventKind.UNCERTIFIED, "no plan within the budget, none certified")
            certified.certificate = None
        else:
            log.event(t_s, EventKind.DEADLINE, "no plan within the budget: the last one shifted")
        self.x_pred = None
        shifted = shifted_moves(self.last_plan, n, nz)
        moves = shifted if shifted is not None else np.zeros(nz)
        return Plan(moves, None, PlanSource.SHIFTED, 0, 0)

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
