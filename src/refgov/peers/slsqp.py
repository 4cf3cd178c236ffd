"""SlsqpNMPC: the same nonlinear governor problem, solved by scipy's SLSQP.

SLSQP is the dense SQP method closest to MATLAB's ``fmincon`` (which the paper used for
its nonlinear case). The problem is :mod:`refgov.peers.nmpc`'s, in single shooting:
the decision is only z = [dr_0; ...; dr_{Nu-1}] (n Nu = 8 numbers); the closed loop is
rolled out from the measured state through all Np m = 3000 physics steps (CasADi
``mapaccum`` of the 50-step sample function), and

    f(z) = sum_i ||q_d,i - q_i(z)||^2_psi + ||dr||^2_lambda
    c(z) = [tau(z) / limit at every physics step;  q(z) after every physics step]

with lo <= c(z) <= hi passed to SLSQP as one-sided rows hi - c >= 0, c - lo >= 0
(24000 rows on the paper's case). f, its gradient, c and its dense Jacobian come from
one CasADi function (exact derivatives), cached per z so SLSQP's callbacks share one
evaluation.

Conditioning (same problem, other coordinates): SLSQP's ftol is absolute and its BFGS
matrix starts at the identity, while f is ~1e3 and its Hessian in z has a condition
number ~4e5 (the increments act through their cumulative sum). SLSQP therefore sees
f / (sum(psi) Np) in coordinates u = L' z, L L' = the Gauss-Newton Hessian of the
scaled f at the guess (exact here: the rollout is linear in z), and the increment box
|dr| <= 0.5 as 16 linear rows. Measured on the paper's case: 20-50 iterations per step
in z (and exit mode 8 at ftol 1e-9 unscaled), 2-6 in u.

Warm start: the previous increments shifted by one sample (last one 0). Status: SLSQP's
``success`` flag (exit mode 0); anything else is a failure and the previous reference is
held. After a successful exit the plan is re-checked against every row; a scaled excess
above :data:`PLAN_FEAS_TOL` also counts as a failure. The worst excess is reported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from refgov.peers.base import PeerGovernor, Solution
from refgov.peers.model import PLAN_FEAS_TOL, import_casadi, references_mx, sample_function

FTOL = 1e-10
"""SLSQP's ``ftol``: the change of the *scaled* objective f / f_unit at convergence."""


@dataclass
class SlsqpNMPC(PeerGovernor):
    """Nonlinear MPC reference governor solved by ``scipy.optimize.minimize(SLSQP)``."""

    ftol: float = FTOL
    evaluations: list[int] = field(init=False, default_factory=list)

    def _build(self) -> None:
        ca = import_casadi()
        self.solver_name = "scipy-slsqp"
        s, par = self.settings, self.par
        n, nx = 2, 4
        Np, Nu, m = s.horizon, s.control_horizon, s.substeps
        F = sample_function(par, s)
        self._sample = F
        rollout = F.mapaccum("rollout", Np)
        z = ca.MX.sym("z", n * Nu)
        x0 = ca.MX.sym("x0", nx)
        r_prev = ca.MX.sym("r_prev", n)
        q_des = ca.MX.sym("q_des", n, Np)
        dr = ca.reshape(z, n, Nu)
        R = references_mx(ca, r_prev, dr, Np)
        X, TAU, Q = rollout(x0, R)
        err = q_des - X[:n, :]
        f = ca.sum2(ca.mtimes(ca.DM(s.psi).T, err**2)) + ca.sum2(ca.mtimes(ca.DM(s.lam).T, dr**2))
        mq = m if s.joint_rows == "physics" else 1  # joint rows per sample
        c = ca.vertcat(
            ca.vec(TAU * ca.repmat(ca.DM(1.0 / par.torque_limit), 1, m * Np)),
            ca.vec(Q if s.joint_rows == "physics" else X[:n, :]),
        )
        p = ca.vertcat(x0, r_prev, ca.vec(q_des))
        fun = ca.Function(
            "slsqp_eval",
            [z, p],
            [f, ca.gradient(f, z), c, ca.jacobian(c, z)],
            ["z", "p"],
            ["f", "grad", "c", "jac"],
        )
        self._eval = fun.expand()
        # f = ||e||^2: its Gauss-Newton Hessian 2 J'J (exact here, the rollout is linear in z)
        e = ca.vertcat(
            ca.vec(ca.repmat(ca.DM(np.sqrt(s.psi)), 1, Np) * err),
            ca.vec(ca.repmat(ca.DM(np.sqrt(s.lam)), 1, Nu) * dr),
        )
        self._res_jac = ca.Function("slsqp_res_jac", [z, p], [ca.jacobian(e, z)]).expand()
        bound = par.torque_bound / par.torque_limit
        q_lo = np.tile(par.joint_limits[:, 0], mq * Np)
        q_hi = np.tile(par.joint_limits[:, 1], mq * Np)
        self._lo = np.concatenate([np.tile(-bound, m * Np), q_lo])
        self._hi = np.concatenate([np.tile(bound, m * Np), q_hi])
        self._n_tau = n * m * Np
        self._nz = n * Nu
        self._cache_key: bytes | None = None
        self._cache: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._p: np.ndarray | None = None
        self._count = 0

    def _values(self, zv: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        key = zv.tobytes()
        if key != self._cache_key or self._cache is None:
            f, g, c, J = self._eval(zv, self._p)
            self._cache = (
                float(f),
                np.asarray(g).ravel(),
                np.asarray(c).ravel(),
                np.asarray(J.full() if hasattr(J, "full") else J),
            )
            self._cache_key = key
            self._count += 1
        return self._cache

    def _solve(
        self, x: np.ndarray, r_prev: np.ndarray, q_des: np.ndarray, guess: np.ndarray
    ) -> Solution:
        s = self.settings
        self._p = np.concatenate([x, r_prev, q_des.T.reshape(-1, order="F")])
        self._cache_key = None
        self._count = 0
        lo, hi = self._lo, self._hi

        # SLSQP's ftol is absolute: scale f by the cost of a unit error on every joint at
        # every sample, sum(psi) Np (1260 on the paper's case), so f / unit is O(1).
        unit = float(np.sum(s.psi)) * s.horizon or 1.0
        # Coordinates u = L' z with L L' = the (Gauss-Newton) Hessian of f / unit at the
        # guess (constant for this model: the closed loop is linear in r). SLSQP starts its
        # BFGS matrix at the identity, and in z the objective's Hessian has a condition
        # number ~4e5 (20-50 iterations per step measured; 2-6 in u).
        z0 = guess.reshape(-1)
        Je = np.asarray(self._res_jac(z0, self._p))
        hess = 2.0 * Je.T @ Je / unit
        L = np.linalg.cholesky(hess + 1e-12 * np.trace(hess) * np.eye(self._nz))
        T = np.linalg.inv(L.T)  # z = T u
        dmax = s.max_increment_rad

        def fun(u: np.ndarray) -> float:
            return self._values(T @ u)[0] / unit

        def jac(u: np.ndarray) -> np.ndarray:
            return T.T @ self._values(T @ u)[1] / unit

        def cons(u: np.ndarray) -> np.ndarray:
            zv = T @ u
            c = self._values(zv)[2]
            return np.concatenate([hi - c, c - lo, dmax - zv, dmax + zv])

        def cons_jac(u: np.ndarray) -> np.ndarray:
            JT = self._values(T @ u)[3] @ T
            return np.vstack([-JT, JT, -T, T])

        t0 = time.perf_counter()
        # scipy-stubs types a constraint's fun as scalar-valued; SLSQP takes a vector
        res = minimize(  # type: ignore[call-overload]
            fun,
            L.T @ z0,
            jac=jac,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}],
            options={"maxiter": s.max_iter, "ftol": self.ftol},
        )
        solve_ms = (time.perf_counter() - t0) * 1e3
        self.evaluations.append(self._count)
        status = f"{res.status}: {res.message}"
        iters = int(getattr(res, "nit", -1))
        if not res.success:
            return Solution(None, status, iters, solve_ms)
        zv = np.clip(T @ np.asarray(res.x, dtype=float), -dmax, dmax)
        c = self._values(zv)[2]
        excess = np.maximum(c - hi, 0.0) + np.maximum(lo - c, 0.0)
        if excess.max(initial=0.0) > PLAN_FEAS_TOL:
            return Solution(
                None, f"infeasible plan ({excess.max():.2e}); {status}", iters, solve_ms
            )
        lim = np.tile(self.par.torque_limit, self._n_tau // 2)
        self._note_plan_violation(
            float((excess[: self._n_tau] * lim).max()),
            float(excess[self._n_tau :].max(initial=0.0)),
        )
        return Solution(zv.reshape(s.control_horizon, 2), status, iters, solve_ms)

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        out["shooting"] = "single (decision = the Nu increments only)"
        out["evaluations"] = {
            "median": float(np.median(self.evaluations)) if self.evaluations else None,
            "max": int(max(self.evaluations)) if self.evaluations else None,
        }
        return out
