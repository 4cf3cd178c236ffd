"""The check of a plan on the nonlinear model (MPC-NSL): :class:`PlanVerifier`.

Every plan that passes the screening is **verified** on the sample it is about to apply
(:meth:`PlanVerifier.verify`): the nonlinear PD torque at its physics steps, and, where
the sample comes within the friction bounds of a row, a simulation of the closed loop
(:mod:`refgov.governor.simulate`). Where the model was off, sample 0's outputs are
corrected to the nonlinear values and the plan is screened again (and re-solved if it
now breaks a row), so the applied move keeps the torque rows of the nonlinear model at
every physics step. Also here: the excess of a verified sample over the rows
(:meth:`PlanVerifier.sample_excess`), the test for coming near a bound
(:meth:`PlanVerifier.near_bounds`), the binding physics steps relinearised
(:meth:`PlanVerifier.binding_steps`), and the first sample's excess by which the deadline
fallback picks its plan (:meth:`PlanVerifier.first_sample_excess`).

The verifier holds what is fixed for a governor's life (the arm, the gains, the
linearizer, the closed-loop simulator, the set's models); what a step computes comes in
its :class:`~refgov.governor.step.StepContext` (the linearisation, the working set, the
friction bounds, the step's counters).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from refgov.arm import Arm
from refgov.governor.constraints import OutputBound
from refgov.governor.linearization import Linearizer
from refgov.governor.log import GovernorLog
from refgov.governor.prediction import Prediction
from refgov.governor.refinement import Refiner
from refgov.governor.robust import RobustModels
from refgov.governor.simulate import SAFETY, SampleSimulator, friction_bounds
from refgov.governor.step import StepContext

__all__ = ["MAX_RELINEARIZED", "NEXT_SAMPLE_CHECKS", "VERIFY_FRACTION", "PlanVerifier"]

VERIFY_FRACTION = 0.02
"""The verification's tolerance, as a fraction of the torque rows' margin (0.1 % of the
limit: 4.5e-3 and 7.3e-4 N m on the paper's arm): corrections below it change nothing.
It first evaluates the state at the end of sample 0 (the farthest from the current one);
when that is within it, the sample is (the affine model's error is second order in that
distance), and the other physics steps are not evaluated. Measured on the paper's case:
at rest the corrections are 1e-4 to 6e-4 N m on joint 1, in the transient up to 3 N m."""

NOMINAL_MATCH_RAD = 1e-3
"""A plan whose first reference is this close to the nominal plan's needs no probe of
its linearisation when the free response found the nominal plan linear enough."""

MAX_RELINEARIZED = 8
"""Most physics steps of the applied sample relinearised per verification."""

NEXT_SAMPLE_CHECKS = 2
"""Re-solves per step that the verified next sample may ask for (see PlanChecks._verify)."""


@dataclass(eq=False)
class PlanVerifier:
    """The verification of the sample a plan applies (see the module docstring).

    Attributes:
        arm: the governor's nominal arm.
        kp, kd: (n,) the PD gains.
        sample_time_s: Ts.
        linearizer: the closed loop's linearizer (the nonlinear PD torque too).
        simulator: the closed loop's simulator; None with ``prediction="point"`` (then
            nothing is verified).
        tol_nm: (n,) the verification's tolerance on the torque, N m.
        robust: the set's models (their vertices are verified too); None if nominal.
        log: where the torque corrections are recorded (``verify_log``).
    """

    arm: Arm
    kp: np.ndarray
    kd: np.ndarray
    sample_time_s: float
    linearizer: Linearizer
    simulator: SampleSimulator | None
    tol_nm: np.ndarray
    robust: RobustModels | None
    log: GovernorLog

    def verify(
        self,
        ctx: StepContext,
        prediction: Prediction,
        xa: np.ndarray,
        skip_first: bool = False,
        z: np.ndarray | None = None,
    ) -> bool:
        """MPC-NSL's check of the sample about to be applied; True if the plan must be
        solved again (a verified sample passes a row beyond the applied sample's room,
        :data:`refgov.governor.refinement.VERIFIED_SLACK`).

        1. The linearisation: the nonlinear PD torque (Coulomb term aside) from MuJoCo's
           inverse dynamics at the states the plan ``xa`` predicts in sample 0, first at
           its end (its farthest point from the linearisation's), at every physics step
           when that is off by more than the tolerance.
        2. The friction: where the predicted sample comes within
           :func:`refgov.governor.simulate.friction_bounds` of a joint or torque
           bound (or of a speed bound, :meth:`near_speeds`), the sample is simulated on
           the nonlinear closed loop (the arm's model with its friction, under the PD
           law) and its joint angles, torques and speeds replace the model's.

        Corrections go into ``prediction.offset`` (sample 0), so that the model of the
        applied sample is the nonlinear one at this plan; the caller then screens the
        plan again. Nothing to do with ``prediction="point"``.
        """
        if self.simulator is None or not ctx.refiner.bounds:
            return False
        n = self.arm.n
        nx = 2 * n
        m = prediction.substeps
        y = prediction.sample_outputs(xa, 0)
        r0 = xa[nx : nx + n, 0]
        x0 = xa[:nx, 0]
        correction = np.zeros_like(y)
        speed_excess = -np.inf  # the simulated speeds' excess (with a speed limit)
        near = self.near_bounds(ctx, y) or self.near_speeds(ctx, prediction, xa)
        # the free response found the linearisation exact enough along the nominal plan,
        # and this plan moves the reference as that one (to 1 mrad): no probe needed (its
        # error is second order in the difference)
        nominal = prediction.linear_enough and bool(
            np.abs(xa[nx : nx + n, 0] - ctx.nominal_r0).max() <= NOMINAL_MATCH_RAD
        )
        if not near and not nominal:  # far from the bounds: the linearisation may be off
            # its farthest point first, the sample's end (X_1 with r_0): when that is exact
            # to the tolerance, so is the sample (its error is second order in the
            # distance from x0); else every physics step
            end = np.concatenate((xa[:nx, 1], r0))
            gap = np.abs(
                self.linearizer.torques(end[None, :nx], end[None, nx:])[0]
                - (
                    np.dot(ctx.lin.torque, np.concatenate((end, [1.0])))
                    + (0.0 if prediction.offset is None else prediction.offset[-1, n:, 0])
                )
            )
            if not np.all(gap <= self.tol_nm):
                states = prediction.sample_states(xa, 0)
                exact = self.linearizer.torques(states, np.broadcast_to(r0, (m, n)))
                correction[:, n:] = exact - y[:, n:]
                near = self.near_bounds(ctx, y + correction)
        # the next sample too, where it comes near a bound: the step after this one must
        # find its planned sample where the plan put it, or it may start where braking
        # cannot keep a row (measured: a shoulder 0.5 mrad past its limit, 1 case in 300)
        y1 = prediction.sample_outputs(xa, 1)
        both = prediction.horizon > 1 and self.near_bounds(ctx, y1, samples=2)
        correction1 = np.zeros_like(y1)
        if near or both:  # the friction could carry it over: what the plant will do
            refs = xa[nx : nx + n, :2].T if both else r0[None, :]
            q_sim, qd_sim, tau_sim, x_end = self.simulator.simulate(x0, refs, m)
            ctx.simulated = True
            v = prediction.v
            if v.any():  # the disturbance estimate rides on top, as in the prediction
                share = (np.arange(len(refs) * m) / m)[:, None]
                q_sim = q_sim + share * v[None, :n]
                qd_sim = qd_sim + share * v[None, n:]
                tau_sim = tau_sim + share * np.dot(ctx.lin.T_x, v)[None, :]
                x_end = x_end + len(refs) * v
            # the rows that bind, relinearised where the plant will be (the moves' effect
            # along the trajectory): with the current state's map the re-solves closed a
            # 6 N m gap by only 20-50 % each (measured on a UR5e swing, 12 re-solves)
            steps = self.binding_steps(ctx, tau_sim[:m])
            if steps.size:
                maps = [
                    self.linearizer.torque_map_at(np.concatenate((q_sim[j], qd_sim[j], r0)))
                    for j in steps.tolist()
                ]
                prediction.relinearize_first(steps, np.asarray(maps))
                y = prediction.sample_outputs(xa, 0)
                correction[:, n:] = 0.0  # the model of sample 0 is the new one
            speed_excess = self.correct_speeds(ctx, prediction, xa, qd_sim, both)
            # the samples after the simulated ones start where the plant will be
            prediction.shift_free(len(refs), x_end - xa[:nx, len(refs)])
            ctx.cost_stale = True
            correction[:, :n] = q_sim[:m] - y[:, :n]
            correction[:, n:] = tau_sim[:m] - y[:, n:]
            if both:
                correction1[:, :n] = q_sim[m:] - y1[:, :n]
                correction1[:, n:] = tau_sim[m:] - y1[:, n:]
        self.log.verify_log.append(float(np.abs(correction[:, n:]).max()))
        excess = -np.inf
        if (
            np.any(np.abs(correction[:, n:]) > self.tol_nm)
            or np.any(correction[:, :n])
            or near
            or both
        ):
            if prediction.offset is None:
                prediction.offset = np.zeros((m, 2 * n, prediction.horizon))
            prediction.offset[:, :, 0] += correction
            if both:
                prediction.offset[:, :, 1] += correction1
            prediction.version += 1
            # the verified samples may use a tenth of the rows' margins: a re-solve would
            # not get closer (near a limit at rest the friction makes the arm answer the
            # reference less than the model does, so each re-solve gains a few per cent)
            excess = self.sample_excess(ctx.refiner, y + correction, skip_first)
            if both and ctx.next_checks < NEXT_SAMPLE_CHECKS:
                # held to the applied sample's bound (it is the applied one next step),
                # for the first re-solves only: its corrections need not converge (the
                # moves' effect is linearised there; on the UR5e: 12 re-solves, 1e-4 over)
                ctx.next_checks += 1
                excess = max(
                    excess,
                    self.sample_excess(
                        ctx.refiner, y1 + correction1, False, current=False, share=0.5
                    ),
                )
        if not skip_first:  # the relaxed stage has no speed rows in the applied sample
            excess = max(excess, speed_excess)
        robust = self.robust
        if z is not None and robust is not None and robust.view(prediction) is not prediction:
            # the set's vertices
            excess = max(
                excess,
                robust.verify_vertices(
                    z,
                    skip_first,
                    partial(self.near_bounds, ctx),
                    partial(self.sample_excess, ctx.refiner),
                ),
            )
        return excess > 0.0

    @staticmethod
    def _speed_bound(ctx: StepContext) -> OutputBound | None:
        return next((b for b in ctx.refiner.bounds if b.kind == "velocity"), None)

    def near_speeds(self, ctx: StepContext, prediction: Prediction, xa: np.ndarray) -> bool:
        """Whether the applied sample's predicted speeds come within what the unmodelled
        friction can change over it (|M^-1| 2 fs Ts, times the friction bounds' safety
        factor) of the speed rows' bound (then the sample is simulated); False without a
        speed limit."""
        bound = self._speed_bound(ctx)
        if bound is None:
            return False
        n = self.arm.n
        speeds = np.abs(prediction.sample_states(xa, 0)[1:, n:]).max(axis=0)
        lin = ctx.lin
        inv_mass = lin.inv_mass if lin.inv_mass is not None else np.linalg.inv(lin.T_r / self.kp)
        slack = np.dot(np.abs(inv_mass), self.arm.coulomb_nm) * 2.0 * SAFETY * self.sample_time_s
        return bool(np.any(speeds + slack > bound.hi))

    def correct_speeds(
        self,
        ctx: StepContext,
        prediction: Prediction,
        xa: np.ndarray,
        qd_sim: np.ndarray,
        both: bool,
    ) -> float:
        """Make the simulated samples' speeds the speed rows' (``velocity_offset``); the
        applied sample's largest excess over its bound beyond its room (rad/s; <= 0
        passes, -inf without a speed limit)."""
        bound = self._speed_bound(ctx)
        if bound is None:
            return -np.inf
        n, m = self.arm.n, prediction.substeps
        if prediction.velocity_offset is None:
            prediction.velocity_offset = np.zeros((m, n, prediction.horizon))
        for i in range(2 if both else 1):
            model = prediction.sample_states(xa, i)[:, n:] + prediction.velocity_offset[:, :, i]
            prediction.velocity_offset[:, :, i] += qd_sim[i * m : (i + 1) * m] - model
        prediction.version += 1
        up, _ = ctx.refiner.room(bound)
        return float((np.abs(qd_sim[1:m]) - (bound.hi + up)).max())

    def first_sample_excess(self, ctx: StepContext, prediction: Prediction, z: np.ndarray) -> float:
        """Largest scaled excess of plan ``z`` over the output rows in its first sample
        (<= 0: inside), torques from the nonlinear model when MPC-NSL has one."""
        if not ctx.refiner.bounds:
            return 0.0
        n = self.arm.n
        xa = prediction.augmented(z)
        has_z = prediction.Z is not None or prediction.Zj is not None
        states, y = prediction.first_sample(xa) if has_z else (None, None)
        if states is None or y is None:
            y = prediction.outputs_by_step(z, xa)[:, :, 0]
        elif self.simulator is not None:
            refs = np.broadcast_to(xa[2 * n : 3 * n, 0], (states.shape[0], n))
            y = y.copy()
            y[:, n:] = self.linearizer.torques(states, refs)
        worst = -np.inf
        for bound in ctx.refiner.bounds:
            if not bound.nominal or bound.derived:  # outputs only: y holds no speeds
                continue
            excess = bound.excess(y.max(axis=0)[:, None], y.min(axis=0)[:, None])
            worst = max(worst, float(excess.max()))
        return worst

    @staticmethod
    def sample_excess(
        refiner: Refiner,
        y: np.ndarray,
        skip_first: bool = False,
        current: bool = True,
        share: float = 1.0,
    ) -> float:
        """Largest excess of a verified sample's outputs ``y`` (m, ny) over the rows beyond
        ``share`` of the applied sample's room (:meth:`Refiner.room`), in the rows'
        units; <= 0 passes. For sample 0 (``current``) the current angle (j = 0) is left out (no
        reference can change it), and with ``skip_first`` (the relaxed stage) every
        joint row."""
        worst = -np.inf
        for bound in refiner.bounds:
            if not bound.nominal or bound.derived:  # outputs only: y holds no speeds
                continue
            if bound.kind == "joint" and skip_first:
                continue
            first = 1 if bound.kind == "joint" and current else 0
            values = y[first:, bound.channels]
            up, down = (share * r for r in refiner.room(bound))
            over = np.maximum(
                values.max(axis=0) - bound.hi - up, bound.lo - down - values.min(axis=0)
            )
            worst = max(worst, float(over.max()))
        return worst

    def binding_steps(self, ctx: StepContext, tau: np.ndarray) -> np.ndarray:
        """Physics steps of sample 0 whose torque rows bind or may: each torque
        channel's extreme steps within the friction bound of a limit, and the steps of
        the working set's rows there."""
        bound = next((b for b in ctx.refiner.bounds if b.name == "torque"), None)
        if bound is None:
            return np.zeros(0, dtype=int)
        dtau = ctx.friction_by[1][1]
        steps = set()
        for c, channel in enumerate(bound.channels - bound.channels[0]):
            col = tau[:, channel]
            j_hi, j_lo = int(col.argmax()), int(col.argmin())
            if col[j_hi] + dtau[c] > bound.hi[c]:
                steps.add(j_hi)
            if col[j_lo] - dtau[c] < bound.lo[c]:
                steps.add(j_lo)
        rows = ctx.refiner.working.get("torque")
        steps.update(rows[rows[:, 0] == 0, 1].tolist())
        return np.asarray(sorted(steps)[:MAX_RELINEARIZED], dtype=int)

    def near_bounds(self, ctx: StepContext, y: np.ndarray, samples: int = 1) -> bool:
        """Whether the outputs ``y`` (m, ny) of sample ``samples - 1`` come within the
        friction bounds over ``samples`` samples of a joint or torque bound (then the
        friction could carry them over)."""
        if samples not in ctx.friction_by:  # once per step each, when first needed
            lin = ctx.lin
            mass = lin.T_r / self.kp[None, :]
            inv_mass = lin.inv_mass if lin.inv_mass is not None else np.linalg.inv(mass)
            bounds = friction_bounds(
                mass,
                inv_mass,
                self.kp,
                self.kd,
                self.arm.coulomb_nm,
                self.sample_time_s,
                samples,
            )
            # with the channels' slack laid out as the outputs: angles, then torques
            ctx.friction_by[samples] = (*bounds, np.concatenate(bounds))
        slack = ctx.friction_by[samples][2]
        ny = y.shape[1]  # one model's outputs (the limits' first model is the nominal)
        hi, lo = (a[:ny, 0] for a in ctx.refiner.limits)
        return bool(np.any(y.max(axis=0) + slack > hi) or np.any(y.min(axis=0) - slack < lo))
