"""The scalar reference governor (Bemporad 1998; Gilbert and Kolmanovsky).

r(k) = r(k-1) + kappa(k) (q_d - r(k-1)) with kappa(k) the largest value in [0, 1] for
which the predicted closed-loop response from the current state under the constant
reference r(k) satisfies every joint and torque constraint at every physics step of the
horizon (Np samples), and the resulting steady state q = r lies within the joint limits.
It uses the same MuJoCo linearisation of the closed loop as the integrated governor. The
response is affine in kappa, so kappa is found exactly from two predictions (no
bisection).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from refgov.arm import Arm
from refgov.config import RunConfig
from refgov.governor.constraints import joint_limits, torque_limits
from refgov.governor.linearization import Linearizer
from refgov.governor.prediction import predict
from refgov.metrics import percentiles
from refgov.reference import Reference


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


def scalar(config: RunConfig, arm: Arm, reference: Reference) -> ScalarGovernor:
    """Factory for :func:`refgov.simulation.run`."""
    return ScalarGovernor(arm, reference, config)
