"""Baseline governors that refgov's integrated MPC-NSL governor is compared against.

Both plug into :func:`refgov.simulation.run` as ``supervisor=`` factories, act every Ts
like the integrated governor, and run on the same torque-saturated plant.

**Conventional (non-integrated) governor** — the layered scheme the paper contrasts
with: the same MPC (cost, Np, Nu, psi, lambda, increment box, qpsolvers backend), but
its layers are independent, so its prediction model ignores the PD dynamics: the
reference is taken as reached at once, q_{i+1} = r_i. That is the fair reading of
"independent layers": the outer layer knows only what a layered design hands it, the
inner loop as an ideal tracker plus its static stiffness. Its constraints are what it
can express on that model: joint limits on the predicted angles (= the references),
and the torque limit on the PD's *static* response to a reference jump from rest,
|M(q) Kp dr_p| <= limit - fs per move (M from MuJoCo at the current state). It cannot
see the torque the PD spends on velocity and acceleration, which is what the integrated
governor adds.

**Scalar reference governor** (Bemporad 1998; Gilbert and Kolmanovsky): r(k) = r(k-1)
+ kappa(k) (q_d - r(k-1)) with kappa(k) the largest value in [0, 1] for which the
predicted closed-loop response from the current state under the constant reference r(k)
satisfies every joint and torque constraint at every physics step of the horizon (Np
samples), and the resulting steady state q = r lies within the joint limits. It uses
the same MuJoCo linearisation of the closed loop as the integrated governor. The response
is affine in kappa, so kappa is found exactly from two predictions (no bisection).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.config import RunConfig, increment_bound
from refgov.governor.constraints import IncrementBound, joint_limits, torque_limits
from refgov.governor.linearization import Linearizer
from refgov.governor.prediction import move_matrix, predict
from refgov.governor.solver import check_solver, solve_qp
from refgov.metrics import percentiles
from refgov.reference import Reference


@dataclass
class ConventionalGovernor:
    """The non-integrated MPC governor (see module docstring)."""

    arm: Arm
    reference: Reference
    config: RunConfig
    r_prev: np.ndarray | None = field(init=False, default=None)
    timings: dict[str, list[float]] = field(init=False)
    failures: int = field(init=False, default=0)
    events: list[tuple[float, str, str]] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        check_solver(self.config.solver)
        self.timings = {"step_ms": [], "solve_ms": []}
        self._model = self.arm.new_model()
        self._data = mujoco.MjData(self._model)
        self._mass = np.zeros((self._model.nv, self._model.nv))
        n, Np, Nu = self.arm.n, int(self.config.horizon), int(self.config.control_horizon)
        # q_{i+1} = r_i = r_prev + E_i z for i = 0..Np-1
        self._E = move_matrix(Np, Nu, n)  # (Np n, Nu n)
        self._box = IncrementBound(increment_bound(self.config)).box(n * Nu)
        # the same torque budget as the integrated governor: limit (1 - margin) - fs
        budget = torque_limits(n, self.arm.torque_limits_nm, self.arm.coulomb_nm).hi
        self._jump_bound = np.tile(budget / self.arm.torque_limits_nm, Nu)
        psi = np.tile(np.asarray(self.config.psi), Np)
        lam = np.tile(np.asarray(self.config.lam), Nu)
        self._P = 2.0 * (self._E.T * psi) @ self._E + 2.0 * np.diag(lam)
        self._psi = psi
        self._t = self.config.sample_time_s * np.arange(1, Np + 1)

    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        arm, cfg = self.arm, self.config
        n, Nu = arm.n, int(cfg.control_horizon)
        if self.r_prev is None:
            self.r_prev = q.copy()
        r_prev = self.r_prev
        q_des = self.reference.positions(t_s + self._t).reshape(-1)
        err = q_des - np.tile(r_prev, len(self._t))
        qv = -2.0 * self._E.T @ (self._psi * err)
        rows: list[np.ndarray] = [self._box[0]]
        bounds: list[np.ndarray] = [self._box[1]]
        # joint limits on r_i (= the predicted angles)
        lo = np.tile(arm.joint_limits_rad[:, 0], len(self._t)) - np.tile(r_prev, len(self._t))
        hi = np.tile(arm.joint_limits_rad[:, 1], len(self._t)) - np.tile(r_prev, len(self._t))
        rows += [self._E, -self._E]
        bounds += [hi, -lo]
        # static PD torque of each reference jump from rest: |M(q) Kp dr_p| <= limit - fs
        self._data.qpos[arm.qpos_ids] = q
        mujoco.mj_fwdPosition(self._model, self._data)
        mujoco.mj_fullM(self._model, self._data, self._mass)
        stiff = self._mass[np.ix_(arm.dof_ids, arm.dof_ids)] * np.asarray(cfg.kp)[None, :]
        jump = np.kron(np.eye(Nu), stiff) / np.tile(arm.torque_limits_nm, Nu)[:, None]
        rows += [jump, -jump]
        bounds += [self._jump_bound] * 2
        G = np.vstack(rows)
        h = np.concatenate(bounds)
        result = solve_qp(self._P, qv, G, h, cfg.solver)
        self.timings["solve_ms"].append(result.solve_ms)
        if result.found and result.x is not None:
            dr = result.x[:n]
        else:
            self.failures += 1
            self.events.append((t_s, "hold", result.status))
            dr = np.zeros(n)
        r = r_prev + dr
        self.r_prev = r
        self.timings["step_ms"].append((time.perf_counter() - t0) * 1e3)
        zero = np.zeros(n)
        return r, zero, zero.copy()

    def summary(self) -> dict[str, Any]:
        return {
            "solver": self.config.solver,
            "method": "conventional",
            "steps": len(self.timings["step_ms"]),
            "qp_failures": self.failures,
            "fallbacks": {"hold": self.failures} if self.failures else {},
            "step_ms": percentiles(self.timings["step_ms"]),
            "solve_ms": percentiles(self.timings["solve_ms"]),
        }


@dataclass
class ScalarGovernor:
    """The classical scalar reference governor (see module docstring)."""

    arm: Arm
    reference: Reference
    config: RunConfig
    r_prev: np.ndarray | None = field(init=False, default=None)
    timings: dict[str, list[float]] = field(init=False)
    kappas: list[float] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        self.linearizer = Linearizer(
            self.arm, np.asarray(self.config.kp), np.asarray(self.config.kd)
        )
        n = self.arm.n
        self.bounds = [
            joint_limits(n, self.arm.joint_limits_rad),
            torque_limits(n, self.arm.torque_limits_nm, self.arm.coulomb_nm),
        ]
        self.timings = {"step_ms": [], "linearize_ms": [], "build_ms": []}
        self._substeps = round(self.config.sample_time_s / self.arm.timestep_s)

    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        n = self.arm.n
        if self.r_prev is None:
            self.r_prev = q.copy()
        r_prev = self.r_prev
        x = np.concatenate([q, qd])
        lin = self.linearizer.linearize(x, r_prev)
        t1 = time.perf_counter()
        pred = predict(
            lin,
            x0=x,
            r_prev=r_prev,
            v=np.zeros(2 * n),
            substeps=self._substeps,
            horizon=int(self.config.horizon),
            control_horizon=1,
        )
        goal = self.reference.sample(t_s)[0]
        d = goal - r_prev
        y0 = pred.outputs(np.zeros(n))
        y1 = pred.outputs(d) - y0  # y(kappa) = y0 + kappa y1
        kappa = 1.0
        for bound in self.bounds:
            c0 = int(bound.channels[0])
            k = bound.channels.size
            base = y0[:, :, c0 : c0 + k]
            slope = y1[:, :, c0 : c0 + k]
            for sign, limit in ((1.0, bound.hi), (-1.0, -bound.lo)):
                g0 = sign * base - limit  # <= 0 required
                g1 = sign * slope
                if bound.name == "joint":
                    g0[0, 0] = -np.inf  # the current angle is not the reference's to change
                grow = g1 > 1e-12
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio = np.where(grow, -g0 / np.where(grow, g1, 1.0), np.inf)
                ratio = np.where(grow & (g0 > 0), 0.0, ratio)  # already violated: do not move
                kappa = min(kappa, float(ratio.min()))
        # the steady state q = r must be admissible too
        lo, hi = self.arm.joint_limits_rad[:, 0], self.arm.joint_limits_rad[:, 1]
        for j in range(n):
            if d[j] > 0:
                kappa = min(kappa, max(0.0, (hi[j] - r_prev[j]) / d[j]))
            elif d[j] < 0:
                kappa = min(kappa, max(0.0, (lo[j] - r_prev[j]) / d[j]))
        kappa = max(0.0, min(1.0, kappa))
        self.kappas.append(kappa)
        r = r_prev + kappa * d
        self.r_prev = r
        t2 = time.perf_counter()
        self.timings["linearize_ms"].append((t1 - t0) * 1e3)
        self.timings["build_ms"].append((t2 - t1) * 1e3)
        self.timings["step_ms"].append((t2 - t0) * 1e3)
        zero = np.zeros(n)
        return r, zero, zero.copy()

    def summary(self) -> dict[str, Any]:
        k = np.asarray(self.kappas) if self.kappas else np.zeros(1)
        return {
            "solver": "closed-form",
            "method": "scalar",
            "steps": len(self.timings["step_ms"]),
            "qp_failures": 0,
            "fallbacks": {},
            "step_ms": percentiles(self.timings["step_ms"]),
            "linearize_ms": percentiles(self.timings["linearize_ms"]),
            "build_ms": percentiles(self.timings["build_ms"]),
            "kappa": {"median": float(np.median(k)), "min": float(k.min())},
        }


def conventional(config: RunConfig, arm: Arm, reference: Reference) -> ConventionalGovernor:
    """Factory for :func:`refgov.simulation.run`."""
    return ConventionalGovernor(arm, reference, config)


def scalar(config: RunConfig, arm: Arm, reference: Reference) -> ScalarGovernor:
    """Factory for :func:`refgov.simulation.run`."""
    return ScalarGovernor(arm, reference, config)
