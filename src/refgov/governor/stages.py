"""The governor's QP stages: the closed form, the refinement of the working set, the
fallback chain and the step's bounded work (:class:`FallbackChain`, a mixin of
:class:`refgov.governor.governor.Governor`), and the :class:`Plan` a step applies.

Closed form first: the QP is convex, so if the unconstrained minimiser -P^-1 q satisfies
the increment box and every physics-step row it is the optimum, and no solver is called
(``closed_form_steps``). Otherwise the rows it violates, plus the torque rows at the
reference jumps, seed the working set (:mod:`refgov.governor.refinement`).

After each solve the plan is checked at every physics step of the horizon; the worst
violated row of each sample and channel is added and the QP solved again (at most
``MAX_REFINEMENTS`` times). With MPC-NSL every plan that passes is then **verified** on the
sample it is about to apply: the nonlinear PD torque at each of its m physics steps
(:meth:`refgov.governor.checks.PlanChecks._verify`). Where the model was off, sample 0's
outputs are corrected to the nonlinear values and the plan is screened again (and
re-solved if it now breaks a row), so the applied move keeps the torque rows of the
nonlinear model at every physics step. A step that reaches the cap with rows still over
uses its last plan and is counted in ``refinement_cap_steps``.

Failures are events, never crashes: a failed hard solve falls back to the *relaxed* QP
(the same hard QP without the joint rows of the first sample, which the reference can
barely move: typically the arm creeping over the margin at rest), then to the soft QP
(one penalised slack per output row), then to the previous plan shifted by one sample,
then to holding the reference. Each is counted and logged with its time. The work of a
step is bounded: at most ``MAX_SOLVES`` QP solves, at most ``MAX_ROWS`` output rows per QP,
and, with ``deadline_ms`` set, the step stops solving when its budget is spent and applies
the best fallback (counted in ``deadline_steps``).

:class:`FallbackChain`'s methods use the governor's state (``arm``, ``settings``,
``refiner``, ``last_plan``, the step's counters) and its screening, cost and checks
(``_view``, ``_screen``, ``_cost``, ``_verify``, ``_sample_excess``,
``_first_sample_excess``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv

from refgov.governor.prediction import Prediction
from refgov.governor.qp import assemble
from refgov.governor.solver import QPResult, solve_qp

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


@dataclass
class Plan:
    """A solved step: increments z, the prediction they were computed on, how."""

    z: np.ndarray
    prediction: Prediction
    how: str  # "closed-form", "qp", "relaxed", "soft", "shifted", "hold", "deadline"
    active: int
    refinements: int
    xa: np.ndarray | None = None  # prediction.augmented(z), when already computed


class _DeadlineError(Exception):
    """The step's real-time budget is spent (internal: caught by the fallback chain)."""


class FallbackChain:
    """How a step finds its plan: the closed form, the QP stages with their refinement,
    the shifted previous plan, holding the reference (mixed into
    :class:`refgov.governor.governor.Governor`; see the module docstring)."""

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
        for stage in ROBUST_STAGES if self.robust_models is not None else STAGES:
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
        robust = self.robust_models
        if robust is not None:
            robust.hard = robust.likely() if soft == "models" else None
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
                mask = ~robust.likely()[refiner.row_models()]  # only with a set's models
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
                if self.increment.broken(z).size:
                    # past the increment box (whose rows join when broken) it is no plan:
                    # the next stage (measured: a 1.32 rad move, 1,846 N m commanded)
                    return None, build_ms, solve_ms, result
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
