"""How a step finds its plan: the closed form, the QP stages with their refinement of the
working set, the shifted previous plan, holding the reference (:class:`FallbackChain`).

Closed form first: the QP is convex, so if the unconstrained minimiser -P^-1 q satisfies
the increment box and every physics-step row it is the optimum, and no solver is called
(``closed_form_steps``). Otherwise the rows it violates, plus the torque rows at the
reference jumps, seed the working set (:mod:`refgov.governor.refinement`).

After each solve the plan is checked at every physics step of the horizon; the worst
violated row of each sample and channel is added and the QP solved again (at most
``MAX_REFINEMENTS`` times). With MPC-NSL every plan that passes is then **verified** on the
sample it is about to apply (:meth:`refgov.governor.verify.PlanVerifier.verify`). Where
the model was off, sample 0's outputs are corrected to the nonlinear values and the plan
is screened again (and re-solved if it now breaks a row), so the applied move keeps the
torque rows of the nonlinear model at every physics step. A step that reaches the cap
with rows still over uses its last plan and is counted in ``refinement_cap_steps``.

Failures are events, never crashes: a failed hard solve falls back, stage by stage
(:data:`STAGES`), to the QP with the rows after the applied sample soft, to the *relaxed*
QP (the same hard QP without the joint rows of the first sample, which the reference can
barely move: typically the arm creeping over the margin at rest), then to the soft QP
(one penalised slack per output row), then to the previous plan shifted by one sample,
then to holding the reference. Each is counted and logged with its time, and whichever
it is, the plan applied is certified on the nonlinear closed loop first
(:mod:`refgov.governor.certified`). The work of a step is bounded: at most
``MAX_SOLVES`` QP solves and at most ``MAX_ROWS`` output rows per QP; each solve is
announced as a unit of work (:class:`~refgov.governor.budget.Work`) before it is done, so
that a budgeted governor can pause the chain between solves and go on at its next step
(:mod:`refgov.governor.budget`).

The chain's collaborators are explicit: the verifier, the cost, the set's models, the
log, and the QP solver (``solve``, :func:`refgov.governor.solver.solve_qp` by default: a
test may inject another); what a step computes comes in its
:class:`~refgov.governor.step.StepContext`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np
from scipy.linalg.lapack import dposv

from refgov.arm import Arm
from refgov.governor.budget import Work
from refgov.governor.constraints import TORQUE_MARGIN, IncrementBound
from refgov.governor.cost import TrackingCost
from refgov.governor.linearization import Linearizer
from refgov.governor.log import EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource, shifted_moves
from refgov.governor.prediction import Prediction
from refgov.governor.qp import CostWeights, assemble
from refgov.governor.robust import RobustModels, model_view
from refgov.governor.settings import GovernorSettings
from refgov.governor.simulate import SampleSimulator
from refgov.governor.solver import QPResult, solve_qp
from refgov.governor.step import StepContext, finish
from refgov.governor.uncertainty import MultiPrediction
from refgov.governor.verify import VERIFY_FRACTION, PlanVerifier

__all__ = [
    "MAX_REFINEMENTS",
    "MAX_SOLVES",
    "ROBUST_STAGES",
    "STAGES",
    "FallbackChain",
    "Softening",
    "Stage",
]

MAX_REFINEMENTS = 12
"""Most re-solves per stage while adding violated rows. A joint approaching its limit
within a sample is pinned at the worst physics step, which moves the excess to an
earlier one (it roughly halves per re-solve), so the cap leaves room for a dozen halvings
(see M-010)."""

MAX_SOLVES = 24
"""Most QP solves per step over all stages (bounded work); then the plan falls back."""


class Softening(StrEnum):
    """Which output rows a QP stage makes soft (a penalised slack each)."""

    NONE = "none"
    ALL = "all"  # every row
    LATER = "later"  # the rows after the applied sample; the applied sample's stay hard
    MODELS = "models"  # the rows of the models the plant estimate finds unlikely


@dataclass(frozen=True)
class Stage:
    """A QP stage: the plan source it gives, its soft rows, and whether it leaves out the
    joint rows of the first sample (which the reference can barely move)."""

    source: PlanSource
    soft: Softening
    skip_first: bool


STAGES: tuple[Stage, ...] = (
    Stage(PlanSource.QP, Softening.NONE, False),
    Stage(PlanSource.SOFTENED, Softening.LATER, False),
    Stage(PlanSource.RELAXED, Softening.NONE, True),
    Stage(PlanSource.SOFT, Softening.ALL, True),
)
"""The QP stages of a step, in order, each tried when the one before it fails: all rows
hard; the rows after the applied sample soft (a plan whose applied sample keeps every
row although a later one cannot: an all-soft QP would let the applied sample pass the
limit, see M-011); no joint rows in the applied sample; every row soft."""

ROBUST_STAGES: tuple[Stage, ...] = (
    STAGES[0],
    Stage(PlanSource.LIKELY, Softening.MODELS, False),
    *STAGES[1:],
)
"""The stages with an uncertainty set: after the hard QP over every model, "likely" keeps
hard only the rows of the models the estimate of the plant weighs (at least
LIKELY_SHARE of the heaviest weight), the others' rows soft. From a state the measured
motion reached, a model the motion contradicts may have no safe plan at all (a light
plant swinging at speed, the heavy vertex from its state, see M-012)."""

Solve = Callable[[Any, np.ndarray, Any, np.ndarray, str], QPResult]
"""``solve(P, q, G, h, solver) -> QPResult``: :func:`refgov.governor.solver.solve_qp`."""

Step = tuple[Plan, float, float]
"""(plan, build ms, solve ms)."""

SOLVE = Work("solve")
"""The unit of a QP solve (with its screening and verification)."""


@dataclass(eq=False)
class FallbackChain:
    """How a step finds its plan (see the module docstring).

    Attributes:
        arm: the nominal arm.
        settings: the governor's settings (solver, deadline, closed form).
        increment: the increment box.
        verifier: the check of a plan on the nonlinear model.
        cost: the tracking cost (rebuilt when the verification moves the free response).
        robust: the set's models; None for the nominal governor.
        log: where events, counters and solve times go.
        solve: the QP solver.
    """

    arm: Arm
    settings: GovernorSettings
    increment: IncrementBound
    verifier: PlanVerifier
    cost: TrackingCost
    robust: RobustModels | None
    log: GovernorLog
    solve: Solve = solve_qp

    @classmethod
    def build(
        cls,
        arm: Arm,
        settings: GovernorSettings,
        kp: np.ndarray,
        kd: np.ndarray,
        linearizer: Linearizer,
        simulator: SampleSimulator | None,
        increment: IncrementBound,
        robust: RobustModels | None,
        log: GovernorLog,
    ) -> FallbackChain:
        """The chain of a governor, with its verifier and cost."""
        s = settings
        margin_nm = TORQUE_MARGIN * arm.torque_limits_nm
        verifier = PlanVerifier(
            arm=arm,
            kp=kp,
            kd=kd,
            sample_time_s=s.sample_time_s,
            linearizer=linearizer,
            simulator=simulator,
            tol_nm=VERIFY_FRACTION * margin_nm,
            robust=robust,
            log=log,
        )
        weights = CostWeights.build(s.psi, s.lam, s.horizon, s.control_horizon)
        cost = TrackingCost(arm.n, weights, robust)
        return cls(arm, s, increment, verifier, cost, robust, log)

    @property
    def stages(self) -> tuple[Stage, ...]:
        return ROBUST_STAGES if self.robust is not None else STAGES

    def steps(
        self,
        ctx: StepContext,
        prediction: Prediction,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
        last: Plan | None,
    ) -> Generator[Work, None, Step]:
        """Closed form, hard and fallback QP stages, shifted plan, hold, announcing each
        solve (:class:`~refgov.governor.budget.Work`) before it is done; returns (plan,
        build ms, solve ms). ``last`` is the previous step's plan."""
        log = self.log
        t_s = ctx.t_s
        build_ms = 0.0
        solve_ms = 0.0
        ctx.candidate = None
        if self.settings.closed_form:
            yield SOLVE
            tb = time.perf_counter()
            plan = self._closed_form(ctx, prediction, P, qv)
            build_ms += (time.perf_counter() - tb) * 1e3
            if plan is not None:
                log.closed_form_steps += 1
                return plan, build_ms, solve_ms
        ctx.refiner.seed_jump_rows(prediction)
        reason = "hard and soft QP failed"
        for stage in self.stages:
            plan, b_ms, s_ms, result = yield from self._refine(
                ctx, prediction, P, qv, box, last, stage
            )
            build_ms += b_ms
            solve_ms += s_ms
            if plan is not None:
                if stage.source is not PlanSource.QP:
                    plan = replace(plan, source=stage.source)
                    log.event(t_s, EventKind(stage.source.value), result.status if result else "")
                return plan, build_ms, solve_ms
            status = result.status if result is not None else "no result"
            if stage.source is PlanSource.QP:
                log.qp_failures += 1
                log.event(t_s, EventKind.QP_FAILED, status)
            if ctx.solves >= MAX_SOLVES:
                reason = f"{MAX_SOLVES} QP solves in this step"
                break
        nz = prediction.nz
        shifted = shifted_moves(last, self.arm.n, nz)
        if shifted is not None:
            log.event(t_s, EventKind.SHIFTED, reason)
            return Plan(shifted, prediction, PlanSource.SHIFTED, 0, 0), build_ms, solve_ms
        log.event(t_s, EventKind.HOLD, f"{reason}, no plan to shift")
        return Plan(np.zeros(nz), prediction, PlanSource.HOLD, 0, 0), build_ms, solve_ms

    def plan(
        self,
        ctx: StepContext,
        prediction: Prediction,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
        last: Plan | None,
    ) -> Step:
        """:meth:`steps` run to its end."""
        return finish(self.steps(ctx, prediction, P, qv, box, last))

    def resolve(
        self,
        ctx: StepContext,
        prediction: Prediction,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
        last: Plan | None,
    ) -> Generator[Work, None, Plan | None]:
        """The hard QP again, on a prediction whose model was corrected (the
        certification's rounds): its plan, or None when it fails or the step's solves
        are spent (no fallback stage, no event)."""
        plan, _, _, _ = yield from self._refine(ctx, prediction, P, qv, box, last, STAGES[0])
        return plan

    def screen(
        self,
        ctx: StepContext,
        prediction: Prediction,
        z: np.ndarray,
        skip_first: bool,
        xa: np.ndarray,
    ) -> tuple[int, int]:
        """:meth:`Refiner.screen` of plan ``z`` (nominal ``xa``) on every model."""
        view = model_view(self.robust, prediction)
        if isinstance(view, MultiPrediction):  # the nominal's and the member vertices'
            vertices = [p.augmented(z) for p in view.models[1:]]
            xa = np.concatenate([xa, *vertices])
        return ctx.refiner.screen(view, z, skip_first, xa)

    def _closed_form(
        self, ctx: StepContext, prediction: Prediction, P: np.ndarray, qv: np.ndarray
    ) -> Plan | None:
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
        if self.screen(ctx, prediction, z, False, xa)[0]:  # the box included
            return None
        version = model_view(self.robust, prediction).version
        resolve = self.verifier.verify(ctx, prediction, xa, z=z)
        if model_view(self.robust, prediction).version != version:
            xa = prediction.augmented(z)
        if resolve:
            self.screen(ctx, prediction, z, False, xa)  # the rows it now breaks
            return None
        active = ctx.refiner.keep_active(model_view(self.robust, prediction), z)
        rows = ctx.refiner.active_rows.copy()
        return Plan(z, prediction, PlanSource.CLOSED_FORM, active, 0, xa, rows)

    def _refine(
        self,
        ctx: StepContext,
        prediction: Prediction,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
        last: Plan | None,
        stage: Stage,
    ) -> Generator[Work, None, tuple[Plan | None, float, float, QPResult | None]]:
        """Solve with the working set, add violated rows, verify, repeat (announcing each
        solve). None if a solve fails (or the step's solves are spent).

        ``stage.skip_first`` leaves out the joint rows of the first sample (the next Ts),
        which the reference can barely influence: the relaxed stage of the chain.
        """
        refiner = ctx.refiner
        robust = self.robust
        soft, skip_first = stage.soft, stage.skip_first
        if robust is not None:
            robust.hard = robust.likely() if soft is Softening.MODELS else None
        if skip_first:
            refiner.drop_first_sample_joint_rows()
        nz = prediction.nz
        build_ms = 0.0
        solve_ms = 0.0
        result: QPResult | None = None
        for refinement in range(MAX_REFINEMENTS + 1):
            if ctx.solves >= MAX_SOLVES:
                return None, build_ms, solve_ms, result
            yield SOLVE
            tb = time.perf_counter()
            view = model_view(robust, prediction)
            rows = refiner.output_rows(view)
            mask: bool | np.ndarray
            if soft is Softening.LATER:
                mask = refiner.row_samples() > 0
            elif soft is Softening.MODELS and robust is not None:
                mask = ~robust.likely()[refiner.row_models()]
            else:
                mask = soft is Softening.ALL
            Pa, qa, G, h = assemble(P, qv, refiner.box_subset(box, bool(rows)), rows, soft=mask)
            build_ms += (time.perf_counter() - tb) * 1e3
            result = self.solve(Pa, qa, G, h, self.settings.solver)
            ctx.solves += 1
            solve_ms += result.solve_ms
            self.log.solve_calls_ms.append(result.solve_ms)
            if not result.found or result.x is None:
                return None, build_ms, solve_ms, result
            z = result.x[:nz]
            ctx.candidate = z
            tb = time.perf_counter()
            xa = prediction.augmented(z)
            violated, added = self.screen(ctx, prediction, z, skip_first, xa)
            version = model_view(robust, prediction).version
            # a soft stage's plan may leave rows violated (their slack): its applied
            # sample is verified all the same once no row is missing
            checked = not violated or (soft is not Softening.NONE and not added)
            if checked and self.verifier.verify(ctx, prediction, xa, skip_first, z):
                xa = prediction.augmented(z)
                violated, added = self.screen(ctx, prediction, z, skip_first, xa)
                added = max(added, violated, 1)  # rows already present changed: solve again
            elif model_view(robust, prediction).version != version:
                xa = prediction.augmented(z)  # the verified plan, on the moved free response
            if ctx.cost_stale:  # the free response moved: so did the cost's linear term
                qv = self.cost(prediction, ctx.q_des, last)[1]
                ctx.cost_stale = False
            build_ms += (time.perf_counter() - tb) * 1e3
            if added and refinement == MAX_REFINEMENTS:
                if self.increment.broken(z).size:
                    # past the increment box (whose rows join when broken) it is no plan:
                    # the next stage
                    return None, build_ms, solve_ms, result
                # the plan is used, but it was not checked clean: say so
                self.log.refinement_cap_steps += 1
            if added == 0 or refinement == MAX_REFINEMENTS:
                active = refiner.keep_active(model_view(robust, prediction), z)
                source = PlanSource.QP if soft is Softening.NONE else PlanSource.SOFT
                by_row = refiner.active_rows.copy()
                plan = Plan(z, prediction, source, active, refinement, xa, by_row)
                return plan, build_ms, solve_ms, result
        return None, build_ms, solve_ms, result  # pragma: no cover - loop always returns
