"""What the two peer governors share: the step, the failure policy, the summary.

Each Ts the governor reads x = [q; qdot], samples the desired trajectory at the Np
future samples, solves its NLP for the increments dr_0..dr_{Nu-1} (warm-started from the
previous solution shifted by one sample) and applies r = r_prev + dr_0. When the solver
does not report success, the previous reference is held (dr = 0) and the failure is
counted and logged with its time and status.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from refgov.arm import Arm
from refgov.metrics import percentiles
from refgov.peers.model import ArmParameters, PeerSettings, arm_parameters
from refgov.reference import Reference


@dataclass
class Solution:
    """One NLP solve: ``dr`` (Nu, n) or None when it failed, and what the solver said."""

    dr: np.ndarray | None
    status: str
    iterations: int
    solve_ms: float
    acceptable: bool = False
    warm: dict[str, Any] = field(default_factory=dict)


@dataclass
class PeerGovernor:
    """Base of :class:`~refgov.peers.nmpc.CasadiNMPC` and :class:`~refgov.peers.slsqp.SlsqpNMPC`.

    Subclasses set ``solver_name`` and implement :meth:`_build` and :meth:`_solve`.
    """

    arm: Arm
    reference: Reference
    settings: PeerSettings
    solver_name: str = field(init=False, default="")
    par: ArmParameters = field(init=False)
    r_prev: np.ndarray | None = field(init=False, default=None)
    last: Solution | None = field(init=False, default=None)
    t_log: list[float] = field(init=False, default_factory=list)
    r_log: list[np.ndarray] = field(init=False, default_factory=list)
    step_ms: list[float] = field(init=False, default_factory=list)
    solve_ms: list[float] = field(init=False, default_factory=list)
    iterations: list[int] = field(init=False, default_factory=list)
    failures: int = field(init=False, default=0)
    acceptable: int = field(init=False, default=0)
    box_active_steps: int = field(init=False, default=0)
    events: list[tuple[float, str, str]] = field(init=False, default_factory=list)
    build_s: float = field(init=False, default=0.0)
    x_pred: np.ndarray | None = field(init=False, default=None)
    max_plan_violation: dict[str, float] = field(
        init=False, default_factory=lambda: {"torque_nm": 0.0, "joint_rad": 0.0}
    )
    prediction_error: list[np.ndarray] = field(init=False, default_factory=list)
    # the model's one-sample map (x, r) -> x+ (a CasADi function), set by _build
    _sample: Any = field(init=False, default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.par = arm_parameters(self.arm)
        s = self.settings
        self._horizon_t = s.sample_time_s * np.arange(1, s.horizon + 1)
        t0 = time.perf_counter()
        self._build()
        self.build_s = time.perf_counter() - t0

    # subclasses -------------------------------------------------------------
    def _build(self) -> None:  # pragma: no cover - abstract
        """Build the solver; must set ``self._sample`` (the model's one-sample map)."""
        raise NotImplementedError

    def _solve(
        self, x: np.ndarray, r_prev: np.ndarray, q_des: np.ndarray, guess: np.ndarray
    ) -> Solution:  # pragma: no cover - abstract
        raise NotImplementedError

    # the step -----------------------------------------------------------------
    def warm_guess(self) -> np.ndarray:
        """The previous increments shifted by one sample (last one 0), (Nu, n)."""
        s = self.settings
        n = self.arm.n
        if self.last is None or self.last.dr is None:
            return np.zeros((s.control_horizon, n))
        return np.vstack([self.last.dr[1:], np.zeros((1, n))])

    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One governor step at ``t_s``; returns the PD reference (r, 0, 0)."""
        t0 = time.perf_counter()
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        if self.r_prev is None:
            self.r_prev = q.copy()  # the reference starts where the arm rests
        x = np.concatenate([q, qd])
        if self.x_pred is not None:
            self.prediction_error.append(x - self.x_pred)
        q_des = self.reference.positions(t_s + self._horizon_t)  # (Np, n)
        sol = self._solve(x, self.r_prev, q_des, self.warm_guess())
        self.solve_ms.append(sol.solve_ms)
        self.iterations.append(sol.iterations)
        if sol.dr is None:
            self.failures += 1
            self.events.append((t_s, "failed", sol.status))
            r = self.r_prev.copy()
        else:
            if sol.acceptable:
                self.acceptable += 1
                self.events.append((t_s, "acceptable", sol.status))
            if np.any(np.abs(sol.dr) >= self.settings.max_increment_rad - 1e-6):
                self.box_active_steps += 1
            r = self.r_prev + sol.dr[0]
        self.last = sol
        self.r_prev = r
        self.x_pred = np.asarray(self._sample(x, r)[0]).ravel()
        self.t_log.append(float(t_s))
        self.r_log.append(r.copy())
        self.step_ms.append((time.perf_counter() - t0) * 1e3)
        zero = np.zeros_like(r)
        return r, zero, zero.copy()

    def _note_plan_violation(self, torque_nm: float, joint_rad: float) -> None:
        """Keep the largest violation of any returned plan, re-checked on every row."""
        v = self.max_plan_violation
        v["torque_nm"] = max(v["torque_nm"], torque_nm)
        v["joint_rad"] = max(v["joint_rad"], joint_rad)

    def summary(self) -> dict[str, Any]:
        """The ``governor`` entry of ``metrics.json``."""
        s = self.settings
        n = self.arm.n
        err = np.abs(np.asarray(self.prediction_error)).reshape(-1, 2 * n)
        return {
            "solver": self.solver_name,
            "steps": len(self.t_log),
            "failures": self.failures,
            "acceptable": self.acceptable,
            "step_ms": percentiles(self.step_ms),
            "solve_ms": percentiles(self.solve_ms),
            "iterations": {
                "median": float(np.median(self.iterations)) if self.iterations else None,
                "max": int(max(self.iterations)) if self.iterations else None,
            },
            "build_s": self.build_s,
            "horizon": s.horizon,
            "control_horizon": s.control_horizon,
            "substeps": s.substeps,
            "max_increment_rad": s.max_increment_rad,
            "increment_bound_active_steps": self.box_active_steps,
            "implicit_damping": s.implicit_damping,
            "max_plan_violation": dict(self.max_plan_violation),
            "joint_rows": "every physics step" if s.joint_rows == "physics" else "every sample",
            "torque_rows": "every physics step",
            "model_p": [float(v) for v in self.par.p],
            # measured minus predicted state one sample later (plant vs model)
            "one_step_error_max": {
                "q_rad": [float(v) for v in err[:, :n].max(axis=0)] if err.size else None,
                "qd_rad_s": [float(v) for v in err[:, n:].max(axis=0)] if err.size else None,
            },
            "events": [
                {"t_s": float(t), "kind": kind, "detail": detail}
                for t, kind, detail in self.events[:100]
            ],
        }
