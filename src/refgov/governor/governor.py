"""The integrated MPC-NSL reference governor (paper Sec. 4, scenarios 3 and 4).

Every Ts the governor

1. reads the state x = [q; qdot] and updates the disturbance estimate v (paper eq. 4):
   v <- v + alpha (x - x_pred), x_pred being the applied plan's prediction of it;
2. plans (:mod:`refgov.governor.planner`): linearises the closed loop (arm + PD) with
   MuJoCo (:mod:`refgov.governor.linearization`), predicts Np samples ahead at every
   physics step (:mod:`refgov.governor.prediction`), with ``prediction="nsl"`` the free
   response the nonlinear model's along the nominal plan and the moves linearised along
   it (:mod:`refgov.governor.free_response`), solves the QP for Nu reference increments
   with its fallbacks (:mod:`refgov.governor.fallback`, each plan's applied sample checked
   on the nonlinear model by :mod:`refgov.governor.verify`), and certifies the plan over
   its whole horizon on the nonlinear closed loop (:mod:`refgov.governor.certified`);
3. applies the plan's first move, r = r_prev + dr_0, or, when its plan is not ready or
   not certified, the certified plan one sample on.

The planning is a job of units of work (:mod:`refgov.governor.job`): without a budget
it runs to its end within the step, from the measured state; with ``deadline_ms`` or
``work_budget`` (:mod:`refgov.governor.budget`) a step does what fits and the job plans
for a later step, from the state the certified plan leads to there.

:class:`Governor` composes those parts: it owns the state between steps (the reference,
the disturbance estimate, the last plan and its certificate, the working set, the job)
and the run's :class:`~refgov.governor.log.GovernorLog`. With an uncertainty set, the
set's models are :class:`~refgov.governor.robust.RobustModels`.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError
from refgov.governor.budget import Budget
from refgov.governor.certified import (
    CertifiedPlans,
)
from refgov.governor.certify import Certificate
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
)
from refgov.governor.job import JOB_HISTORY, Job, Planned, drive, plan_delay
from refgov.governor.linearization import Linearizer
from refgov.governor.log import EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource, shifted_moves
from refgov.governor.planner import Planner
from refgov.governor.refinement import Refiner
from refgov.governor.robust import RobustModels, Vertex, shrink
from refgov.governor.settings import GovernorSettings
from refgov.governor.simulate import SampleSimulator
from refgov.governor.solver import check_solver
from refgov.governor.step import StepContext
from refgov.governor.summary import governor_summary, linearization_drift
from refgov.governor.uncertainty import SIGMAS
from refgov.governor.verify import PlanVerifier
from refgov.pd import PDGains, PDMode
from refgov.reference import Reference, Step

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
    budget: Budget = field(init=False)
    _job: Job | None = field(init=False, default=None, repr=False)
    _job_costs: deque[tuple[int, float]] = field(init=False, repr=False)
    _pred: np.ndarray = field(init=False, repr=False)
    log: GovernorLog = field(init=False, default_factory=GovernorLog)
    planner: Planner = field(init=False, repr=False)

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
        self.chain = FallbackChain.build(
            self.arm,
            s,
            self.kp,
            self.kd,
            self.linearizer,
            self.simulator,
            self.increment,
            self.robust_models,
            self.log,
        )
        self.verifier, self.cost = self.chain.verifier, self.chain.cost
        self.v = np.zeros(2 * n)
        self.budget = Budget(deadline_ms=s.deadline_ms, work=s.work_budget)
        self._job_costs = deque(maxlen=JOB_HISTORY)
        self._pred = np.zeros((s.horizon, n))
        self.certified = CertifiedPlans.build(
            self.arm,
            self.kp,
            self.kd,
            s,
            self.substeps,
            self.chain,
            self.robust_models,
            self.log,
            self.noise_sigmas,
        )
        self.planner = Planner(
            self.arm,
            s,
            self.substeps,
            self.linearizer,
            self.free_response,
            self.robust_models,
            self.cost,
            self.increment,
            self.chain,
            self.certified,
            self.log,
            self.noise_sigmas,
        )

    @property
    def last_step(self) -> StepContext | None:
        """The last plan's context (for inspection)."""
        return self.planner.last_step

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
        spent = drive(job, budget, log)
        if job.result is not None:
            self._job_costs.append((job.units, job.ms))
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
        ready = held is not None and self.certified is not None
        delay = plan_delay(self.budget, self._job_costs, ready)
        r_prev = self.r_prev if self.r_prev is not None else x[: self.arm.n]
        work = self.planner.plan(
            t_s, x, held, delay, r_prev.copy(), self.last_plan, self.refiner, self.v, self.reference
        )
        return Job(step + delay, r_prev.copy(), work)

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

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict[str, Any]:
        """The ``governor`` entry of ``metrics.json``."""
        return governor_summary(self.log, self.settings, self.robust_models, self.arm.n)


LOGGED = (
    ("t_log", "Step times, s."),
    ("r_log", "Applied references, one (n,) per step."),
    ("pred_log", "The applied plans' predicted angles, one (Np, n) per step."),
    ("active_log", "Active rows per step."),
    ("nsl_log", "The free response's information per step."),
    ("verify_log", "The verification's largest torque correction, N m."),
    ("simulated_log", "Whether the step simulated the closed loop."),
    ("events", "The run's events (t_s, kind, detail)."),
    ("timings", "Step, linearise, build and solve times, ms."),
    ("refinements", "Re-solves per step."),
    ("solve_calls_ms", "Every QP solve's time, ms."),
    ("qp_failures", "Steps whose hard QP failed."),
    ("box_active_steps", "Steps with the increment box active."),
    ("box_applied_steps", "Steps applying a move on the box."),
    ("closed_form_steps", "Steps that took the closed form."),
    ("refinement_cap_steps", "Steps at the re-solve cap."),
    ("deadline_steps", "Steps that reached the deadline."),
)
"""The log's records the governor shows under their own names (read-only views)."""

for _name, _doc in LOGGED:
    setattr(Governor, _name, _logged(_name, _doc))
