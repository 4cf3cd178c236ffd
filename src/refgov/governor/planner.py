"""A governor step's planning, as a job of units: :class:`Planner`.

From a state (the measured one, or where the certified plan leads a few samples on) the
planner linearises the closed loop, predicts the horizon (MPC-NSL's free response along
the nominal plan), builds the cost, runs the QP stages (:mod:`refgov.governor.fallback`)
and the certification (:mod:`refgov.governor.certified`); each unit is announced before it
is done, so that :func:`refgov.governor.job.drive` can spread a plan over several steps.
The planner keeps no state between plans but the last one's context (``last_step``): the
governor passes what it owns (the working set, the previous plan, the estimate).
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field

import numpy as np

from refgov.arm import Arm
from refgov.governor.budget import Work
from refgov.governor.certified import CertifiedPlans
from refgov.governor.certify import Certificate
from refgov.governor.constraints import IncrementBound
from refgov.governor.cost import TrackingCost
from refgov.governor.distance import DistanceBound, middle_angles
from refgov.governor.fallback import FallbackChain
from refgov.governor.free_response import FreeResponse, nominal_plan
from refgov.governor.job import PREDICT, Planned
from refgov.governor.linearization import Linearizer
from refgov.governor.log import EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource
from refgov.governor.prediction import predict
from refgov.governor.refinement import Refiner
from refgov.governor.robust import RobustModels, shrink
from refgov.governor.settings import GovernorSettings
from refgov.governor.step import StepContext
from refgov.reference import Reference

__all__ = ["Planner"]


@dataclass(eq=False)
class Planner:
    """Plans a step (see the module docstring).

    Attributes:
        arm, settings, substeps: the governor's arm, settings and physics steps per Ts.
        linearizer, free_response, robust, cost, increment, chain, certified: its parts
            (``free_response`` None with the single-point prediction, ``robust`` for the
            nominal governor, ``certified`` where nothing is certified).
        log: the run's records.
        noise_sigmas: (nx,) the measurement noise the rows are tightened by.
        last_step: the last plan's context (for inspection).
    """

    arm: Arm
    settings: GovernorSettings
    substeps: int
    linearizer: Linearizer
    free_response: FreeResponse | None
    robust: RobustModels | None
    cost: TrackingCost
    increment: IncrementBound
    chain: FallbackChain
    certified: CertifiedPlans | None
    log: GovernorLog
    noise_sigmas: np.ndarray
    last_step: StepContext | None = field(default=None, init=False)

    def plan(
        self,
        t_s: float,
        x: np.ndarray,
        held: Certificate | None,
        delay: int,
        r_now: np.ndarray,
        last: Plan | None,
        refiner: Refiner,
        v: np.ndarray,
        reference: Reference,
    ) -> Generator[Work, None, Planned]:
        """The job planning for the step ``delay`` steps after ``t_s``, from the measured
        ``x`` with the reference ``r_now`` in force, the previous plan ``last``, the
        certified plan ``held`` one sample on, the working set ``refiner``, the
        disturbance estimate ``v`` and the desired trajectory ``reference``: the
        linearisation, the prediction and cost, the QP stages, the certification. Each
        unit announced before it is done (:mod:`refgov.governor.budget`)."""
        n = self.arm.n
        s = self.settings
        log = self.log
        robust = self.robust
        r_prev = r_now
        members = () if robust is None else robust.members
        if delay:  # from where the certified plan leads, with its references
            if held is None or self.certified is None:  # pragma: no cover - delay needs both
                raise RuntimeError("a delayed plan needs a certified plan")
            states = held.states
            n_ = self.arm.n
            resting = (
                len(held.refs) == 1 and not x[n_:].any() and np.array_equal(x[:n_], held.refs[0])
            )
            if states is not None and states.shape[1] > delay:
                x = states[0, delay].copy()
            elif not resting:  # (an arm at rest on its held reference stays there)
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
        refiner.start_step(q, shrink(self.noise_sigmas, lin, 1 + len(members)), x[n:])
        log.drift_log.append((lin.closed, lin.torque))  # fresh arrays, never written
        ctx = StepContext(
            t_s=t_s,
            started_s=t0,
            lin=lin,
            refiner=refiner,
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
                v=v,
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
                    robust.vertex_predictions(prediction, x, z_nominal, r_prev, v, self.substeps, s)
                    if finite
                    else None
                )
            if finite:  # each model's distance rows are linearised along its nominal plan
                view = robust.multi if robust is not None else None
                for bound in refiner.base_bounds:
                    if isinstance(bound, DistanceBound) and bound.distances is not None:
                        own = prediction if view is None else view.models[bound.model]
                        bound.distances.nominal = middle_angles(own, z_nominal)
            q_des = reference.positions(t_s + s.sample_time_s * np.arange(0, s.horizon + 1))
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
                ctx, x, plan, P, qv, box, last, members, held
            )
            plan = admission.plan
        xa = plan.xa if plan.xa is not None else prediction.augmented(plan.z)
        return Planned(plan, admission, finite, xa, ctx, nsl)
