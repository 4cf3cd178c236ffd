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

import numpy as np

from refgov.governor.certify import Certificate, Certification, Certifier
from refgov.governor.fallback import FallbackChain
from refgov.governor.log import EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource
from refgov.governor.prediction import Prediction
from refgov.governor.robust import RobustModels, model_view
from refgov.governor.step import StepContext
from refgov.governor.uncertainty import MultiPrediction

__all__ = ["CERTIFY_ROUNDS", "SAME_PLAN_RAD", "SCALES", "CertifiedPlans"]

CERTIFY_ROUNDS = 3
"""Re-solves of a step whose plan the certification rejects, its models corrected each time."""

SCALES = (0.5, 0.25)
"""The fractions of a rejected plan's moves, from the certified plan, tried in turn."""

SAME_PLAN_RAD = 1e-9
"""A step's plan this close to the certified plan one sample on is that plan."""


@dataclass(eq=False)
class CertifiedPlans:
    """The certified plan between steps, and the admission of each step's plan.

    Attributes:
        certifier: the certification on the nonlinear closed loop.
        chain: the QP stages (their hard QP solves a corrected model again).
        robust: the set's models (their vertex predictions are corrected too).
        log: where the certification's counts and events go.
        control_horizon: Nu.
        certificate: the certified plan applied at the last step (None before the
            first step, or when none was).
    """

    certifier: Certifier
    chain: FallbackChain
    robust: RobustModels | None
    log: GovernorLog
    control_horizon: int
    certificate: Certificate | None = field(default=None, init=False)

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

    def admit(
        self,
        ctx: StepContext,
        x: np.ndarray,
        plan: Plan,
        P: np.ndarray,
        qv: np.ndarray,
        box: tuple[np.ndarray, np.ndarray],
        last: Plan | None,
        members: tuple[int, ...],
    ) -> Plan:
        """The plan to apply at this step (see the module docstring), the certificate
        kept for the next; ``plan`` is the step's own, ``last`` the previous step's."""
        log = self.log
        r_prev = plan.prediction.r_prev
        n, nu = r_prev.size, self.control_horizon
        held = self.held(x, first=not log.t_log)
        plants = [0, *(1 + k for k in members)]
        reason = ""
        scaled_only = False  # a re-solve failed: the plan's scaled-back moves are left
        for round_ in range(CERTIFY_ROUNDS + 1):
            last_round = scaled_only or round_ == CERTIFY_ROUNDS
            refs = r_prev + np.cumsum(plan.z.reshape(nu, n), axis=0)
            base = _padded(held.refs, nu) if held is not None else np.repeat(r_prev[None], nu, 0)
            if held is not None and np.allclose(refs, base, rtol=0.0, atol=SAME_PLAN_RAD):
                self.certificate = held
                return plan
            variants = [] if scaled_only else [(refs, 1.0), (refs[:1], 1.0)]
            if last_round:
                variants += [(base + a * (refs - base), a) for a in SCALES]
            full: Certification | None = None
            for k, (variant, scale) in enumerate(variants):
                collect = k == 0 and not last_round
                result = _finish(self.certifier.certify(x, variant, plants, collect=collect))
                log.certified_physics_steps += result.simulated
                if result.certificate is not None:
                    return self._adopt(ctx, plan, result, scale, r_prev)
                full = full or result
            if full is None:  # pragma: no cover - there is always a variant
                break
            reason = reason if scaled_only else full.reason
            own = plan.source in (PlanSource.QP, PlanSource.CLOSED_FORM)
            if last_round or not full.outputs[0].shape[2] or not own:
                break
            # the models of the simulated samples made the nonlinear plants', then the
            # hard QP again (a vertex's model is the set's view's, its members in order)
            view = model_view(self.robust, plan.prediction)
            models = view.models if isinstance(view, MultiPrediction) else [view]
            for model, outputs in zip(models, full.outputs, strict=False):
                _correct(model, plan.z, outputs[:, :, : model.horizon])
            again = self.chain.resolve(ctx, plan.prediction, P, qv, box, last)
            if again is None and self.certifier.extra_limits:
                scaled_only = True
                continue
            if again is None:
                break
            plan = again
        if held is not None:
            log.certified_fallback_steps += 1
            log.event(
                ctx.t_s,
                EventKind.CERTIFIED,
                f"the {plan.how} plan is not certified ({reason}): the certified plan",
            )
            self.certificate = held
            return Plan(held.moves(r_prev, nu), plan.prediction, PlanSource.CERTIFIED, 0, 0)
        stop = _finish(self.certifier.certify(x, np.zeros((0, n)), plants))
        log.certified_physics_steps += stop.simulated
        if stop.certificate is not None:  # no certified plan left: brake where it is
            log.certified_fallback_steps += 1
            log.event(
                ctx.t_s,
                EventKind.CERTIFIED,
                f"the {plan.how} plan is not certified ({reason}) and no certified plan "
                "covers the state: braking",
            )
            self.certificate = stop.certificate
            moves = stop.certificate.moves(r_prev, nu)
            return Plan(moves, plan.prediction, PlanSource.CERTIFIED, 0, 0)
        log.uncertified_steps += 1
        log.event(ctx.t_s, EventKind.UNCERTIFIED, f"no certified plan ({reason})")
        self.certificate = None
        return plan

    def _adopt(
        self, ctx: StepContext, plan: Plan, result: Certification, scale: float, r_prev: np.ndarray
    ) -> Plan:
        """Keep ``result``'s certificate; the plan to apply (``plan``, or its moves
        scaled back when the certificate is of a scaled variant)."""
        certificate = result.certificate
        if certificate is None:  # pragma: no cover - called with a certificate
            raise ValueError("no certificate to adopt")
        log = self.log
        self.certificate = certificate
        log.certified_steps += 1
        log.chain_certified_steps += result.simulated == 0
        if scale == 1.0:
            return plan
        log.scaled_steps += 1
        log.event(ctx.t_s, EventKind.SCALED, f"the {plan.how} plan scaled by {scale:g}")
        moves = certificate.moves(r_prev, self.control_horizon)
        return replace(plan, z=moves, source=PlanSource.SCALED, xa=None)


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


def _finish(job: Generator[None, None, Certification]) -> Certification:
    """Run a certification to its end."""
    while True:
        try:
            next(job)
        except StopIteration as done:
            return done.value
