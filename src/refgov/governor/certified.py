"""The plan a governor applies, always a certified one: :class:`CertifiedPlans`.

The governor keeps the last plan certified on the nonlinear closed loop
(:mod:`refgov.governor.certify`), one sample on at each step. A step's own plan replaces
it only once certified: its moves followed by its last reference held; else its first
move followed by the braking tail; else its moves scaled back toward the certified plan
(:data:`SCALES`). A plan the certification rejects has its models corrected to the
simulated plants and the hard QP solved again, at most :data:`CERTIFY_ROUNDS` times (on
an arm with speed limits or collision geometry, a re-solve that fails leaves the
scaled-back moves of the plan at hand: there the QP's model of the speeds and distances
is further from the plant's, and a step at rest that falls back to its certified plan
meets the same plan again at the next). When
none is certified the step applies the certified plan one sample on (``certified`` event,
``certified_fallback_steps``); when there is none (an arm that started past a limit, or
whose state left the certificate), the braking tail from the measured state, once
certified (also a ``certified`` event); else its own plan unchecked (``uncertified``
event, ``uncertified_steps``). At the start, the certified plan is holding the initial
pose, when the arm rests inside its limits.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from refgov.arm import Arm
from refgov.collision import CollisionPairs
from refgov.governor.budget import Work
from refgov.governor.certify import Certificate, Certification, Certifier
from refgov.governor.fallback import FallbackChain
from refgov.governor.log import EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource
from refgov.governor.prediction import Prediction
from refgov.governor.robust import RobustModels, model_view
from refgov.governor.settings import GovernorSettings
from refgov.governor.step import StepContext
from refgov.governor.terminal import TerminalSet
from refgov.governor.uncertainty import MultiPrediction
from refgov.pd import PDGains, PDMode

__all__ = [
    "BUDGET_COLLECT",
    "BUDGET_ROUNDS",
    "CERTIFY_ROUNDS",
    "SAME_PLAN_RAD",
    "SCALES",
    "Admission",
    "CertifiedPlans",
    "Outcome",
]

CERTIFY_ROUNDS = 3
"""Re-solves of a step whose plan the certification rejects, its models corrected each
time; :data:`BUDGET_ROUNDS` for a governor with a budget."""

BUDGET_ROUNDS = 0
"""The re-solves of a budgeted governor: none (its planning time is the budget's; a
rejected plan goes straight to its scaled variants)."""

BUDGET_COLLECT = 10
"""A budgeted governor's samples simulated past a rejected plan's first broken one (an
unbudgeted one simulates to the horizon)."""

SCALES = (0.5, 0.25)
"""The fractions of a rejected plan's moves, from the certified plan, tried in turn."""

SAME_PLAN_RAD = 1e-5
"""A step's plan this close to the certified plan one sample on (every reference, rad)
is taken for it: the certified plan is applied, with no certification (near rest the
QP's plan moves by less from step to step)."""


class Outcome(StrEnum):
    """What the admission of a step's plan found."""

    SAME = "same"  # the step's plan is the certified plan one sample on
    OWN = "own"  # the step's plan, certified
    SCALED = "scaled"  # the step's plan scaled back toward the certified one, certified
    HELD = "held"  # not certified: the certified plan one sample on
    BRAKING = "braking"  # not certified, no certified plan: the braking tail, certified
    UNCERTIFIED = "uncertified"  # nothing certified: the step's plan, unchecked


@dataclass(frozen=True)
class Admission:
    """The plan to apply, the certificate that comes with it, and how they were found.

    Attributes:
        plan: the plan to apply.
        certificate: its certificate (None when uncertified).
        outcome: what the admission found.
        detail: why (the certification's reason, for an event).
        simulated: physics steps the certification simulated.
        by_terminal_sets: the certificate needed no simulation.
    """

    plan: Plan
    certificate: Certificate | None
    outcome: Outcome
    detail: str = ""
    simulated: int = 0
    by_terminal_sets: bool = False


@dataclass(eq=False)
class CertifiedPlans:
    """The certified plan between steps, and the admission of each step's plan.

    Attributes:
        certifier: the certification on the nonlinear closed loop.
        chain: the QP stages (their hard QP solves a corrected model again).
        robust: the set's models (their vertex predictions are corrected too).
        log: where the certification's counts and events go (:meth:`record`).
        control_horizon: Nu.
        rounds: the re-solves of a rejected plan (:data:`CERTIFY_ROUNDS`).
        collect: samples simulated past a rejected plan's first broken one, to correct
            its model there too (the certifier's ``collect``).
        certificate: the certified plan applied at the last step (None before the
            first step, or when none was).
    """

    certifier: Certifier
    chain: FallbackChain
    robust: RobustModels | None
    log: GovernorLog
    control_horizon: int
    rounds: int = CERTIFY_ROUNDS
    collect: int = 0
    certificate: Certificate | None = field(default=None, init=False)

    @classmethod
    def build(
        cls,
        arm: Arm,
        kp: np.ndarray,
        kd: np.ndarray,
        settings: GovernorSettings,
        substeps: int,
        chain: FallbackChain,
        robust: RobustModels | None,
        log: GovernorLog,
        noise: np.ndarray,
    ) -> CertifiedPlans | None:
        """The certification of a governor: on the nominal arm and the set's vertices,
        with fewer rounds under a budget; None where there is nothing to certify (the
        unconstrained governor, the single-point prediction, the zero-order-hold PD,
        whose loop the terminal sets do not describe)."""
        s = settings
        if not s.constrained or s.prediction != "nsl" or PDMode(s.pd_mode) is not PDMode.PHYSICS:
            return None
        speed = None if s.velocity_limit_rad_s is None else np.asarray(s.velocity_limit_rad_s)
        pairs = CollisionPairs(arm) if s.collisions else None
        pairs = pairs if pairs is not None and len(pairs) else None
        terminal = TerminalSet(
            arm, kp, kd, velocity_limit=speed, collision=pairs, min_distance_m=s.min_distance_m
        )
        certifier = Certifier(
            arm=arm,
            gains=PDGains(kp, kd),
            mode=PDMode(s.pd_mode),
            coulomb_deadband=s.coulomb_deadband_rad_s,
            terminal=terminal,
            substeps=substeps,
            horizon=s.horizon,
            plants=[] if robust is None else [v.plant for v in robust.vertices],
            noise=noise,
            velocity_limit=speed,
            collision=pairs,
            min_distance_m=s.min_distance_m,
        )
        unlimited = s.deadline_ms is None and s.work_budget is None
        return cls(
            certifier,
            chain,
            robust,
            log,
            s.control_horizon,
            rounds=CERTIFY_ROUNDS if unlimited else BUDGET_ROUNDS,
            collect=s.horizon if unlimited else BUDGET_COLLECT,
        )

    def held(self, x: np.ndarray, first: bool) -> Certificate | None:
        """The certified plan one sample on, if it covers the measured state ``x`` (at
        the first step: holding the initial pose)."""
        terminal = self.certifier.terminal
        n = self.certifier.arm.n
        if first:
            held: Certificate | None = Certificate(
                x[None, :n].copy(), None, 0, self.certifier.noise_sigmas
            )
        else:
            held = None if self.certificate is None else self.certificate.shifted()
        if held is not None and not held.covers(x, terminal):
            return None
        return held

    def admission(
        self,
        ctx: StepContext,
        x: np.ndarray,
        plan: Plan,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
        last: Plan | None,
        members: tuple[int, ...],
        held: Certificate | None,
    ) -> Generator[Work, None, Admission]:
        """What to apply from state ``x`` (see the module docstring): ``plan`` is the
        step's own, ``last`` the previous step's, ``held`` the certified plan one sample
        on (:meth:`held`). Announces each unit of work; changes no state but the
        prediction's corrections (:meth:`record` keeps the outcome)."""
        prediction = plan.prediction  # the step's own plan: it has its prediction
        if prediction is None:  # pragma: no cover - only held plans have none
            raise ValueError("a plan to admit needs its prediction")
        r_prev = prediction.r_prev
        n, nu = r_prev.size, self.control_horizon
        plants = [0, *(1 + k for k in members)]
        reason = ""
        simulated = 0
        rounds = self.rounds
        scaled_only = False  # a re-solve failed: the plan's scaled-back moves are left
        for round_ in range(rounds + 1):
            last_round = scaled_only or round_ == rounds
            refs = r_prev + np.cumsum(plan.z.reshape(nu, n), axis=0)
            base = _padded(held.refs, nu) if held is not None else np.repeat(r_prev[None], nu, 0)
            if held is not None and np.allclose(refs, base, rtol=0.0, atol=SAME_PLAN_RAD):
                same = replace(plan, z=held.moves(r_prev, nu), xa=None)
                return Admission(same, held, Outcome.SAME, simulated=simulated)
            variants = [] if scaled_only else [(refs, 1.0), (refs[:1], 1.0)]
            if last_round:
                variants += [(base + a * (refs - base), a) for a in SCALES]
            full: Certification | None = None
            for k, (variant, scale) in enumerate(variants):
                collect = self.collect if k == 0 and not last_round else 0
                result = yield from self.certifier.certify(x, variant, plants, collect=collect)
                simulated += result.simulated
                certificate = result.certificate
                if certificate is not None and scale == 1.0:
                    return Admission(
                        plan, certificate, Outcome.OWN, "", simulated, result.simulated == 0
                    )
                if certificate is not None:
                    moves = certificate.moves(r_prev, nu)
                    scaled = replace(plan, z=moves, source=PlanSource.SCALED, xa=None)
                    detail = f"the {plan.how} plan scaled by {scale:g}"
                    return Admission(scaled, certificate, Outcome.SCALED, detail, simulated)
                full = full or result
            if full is None:  # pragma: no cover - there is always a variant
                break
            reason = reason if scaled_only else full.reason
            own = plan.source in (PlanSource.QP, PlanSource.CLOSED_FORM)
            if last_round or not full.outputs[0].shape[2] or not own:
                break
            # the models of the simulated samples made the nonlinear plants', then the
            # hard QP again (a vertex's model is the set's view's, its members in order)
            view = model_view(self.robust, prediction)
            models = view.models if isinstance(view, MultiPrediction) else [view]
            for model, outputs in zip(models, full.outputs, strict=False):
                _correct(model, plan.z, outputs[:, :, : model.horizon])
            again = yield from self.chain.resolve(ctx, prediction, P, qv, box, last)
            if again is None and self.certifier.extra_limits:
                scaled_only = True
                continue
            if again is None:
                break
            plan = again
        if held is not None:
            moves = held.moves(r_prev, nu)
            detail = f"the {plan.how} plan is not certified ({reason}): the certified plan"
            applied = Plan(moves, plan.prediction, PlanSource.CERTIFIED, 0, 0)
            return Admission(applied, held, Outcome.HELD, detail, simulated)
        stop = yield from self.certifier.certify(x, np.zeros((0, n)), plants)
        simulated += stop.simulated
        if stop.certificate is not None:  # no certified plan left: brake where it is
            detail = (
                f"the {plan.how} plan is not certified ({reason}) and no certified plan "
                "covers the state: braking"
            )
            moves = stop.certificate.moves(r_prev, nu)
            applied = Plan(moves, plan.prediction, PlanSource.CERTIFIED, 0, 0)
            return Admission(applied, stop.certificate, Outcome.BRAKING, detail, simulated)
        detail = f"no certified plan ({reason})"
        return Admission(plan, None, Outcome.UNCERTIFIED, detail, simulated)

    def record(self, t_s: float, admission: Admission) -> None:
        """The admission applied at ``t_s``: keep its certificate, count and log it."""
        log = self.log
        self.certificate = admission.certificate
        log.certified_physics_steps += admission.simulated
        outcome = admission.outcome
        if outcome in (Outcome.OWN, Outcome.SCALED):
            log.certified_steps += 1
            log.chain_certified_steps += admission.by_terminal_sets
        if outcome is Outcome.SCALED:
            log.scaled_steps += 1
            log.event(t_s, EventKind.SCALED, admission.detail)
        elif outcome in (Outcome.HELD, Outcome.BRAKING):
            log.certified_fallback_steps += 1
            log.event(t_s, EventKind.CERTIFIED, admission.detail)
        elif outcome is Outcome.UNCERTIFIED:
            log.uncertified_steps += 1
            log.event(t_s, EventKind.UNCERTIFIED, admission.detail)


def _padded(refs: np.ndarray, count: int) -> np.ndarray:
    """``refs`` (L, n) as ``count`` references, the last one repeated."""
    return np.vstack([refs[:count], np.repeat(refs[-1:], count, axis=0)])[:count]


def _correct(prediction: Prediction, z: np.ndarray, outputs: np.ndarray) -> None:
    """Make ``prediction``'s outputs along plan ``z`` the simulated ``outputs`` (m, ny, S)
    over the S samples simulated (the offset's correction, as the verification's)."""
    count = outputs.shape[2]
    model = prediction.outputs_by_step(z)[:, :, :count]
    if prediction.offset is None:
        prediction.offset = np.zeros((prediction.substeps, 2 * prediction.n, prediction.horizon))
    prediction.offset[:, :, :count] += outputs - model
    prediction.version += 1
