"""CasadiNMPC: the reference governor's problem as a nonlinear program, solved by IPOPT.

The problem (refgov's governor's, without linearisation; see :mod:`refgov.peers.model`
for the closed-loop model f and the torque map tau):

    min over dr_0..dr_{Nu-1}, X_1..X_Np
        sum_{i=1..Np} ||q_d(t + i Ts) - q(X_i)||^2_psi + sum_{p<Nu} ||dr_p||^2_lambda
    s.t. X_0 = x (measured),  X_{i+1} = F(X_i, r_i)          (i = 0..Np-1)
         r_i = r_prev + dr_0 + ... + dr_{min(i, Nu-1)}       (r held after Nu)
         |tau(x(i, j), r_i)| <= limit (1 - 1e-3) - fs        every physics step j = 0..m-1
         q_lo <= q(x(i, j)) <= q_hi                           every physics step j = 1..m
         |dr_p| <= 0.5 rad

where F is m = Ts / h = 50 semi-implicit Euler physics steps of the closed loop and
x(i, j) the state j physics steps into sample i (j = 0 is the sample instant: the torque
there is the one the PD commands right after the update).

Multiple shooting at the sample level: the decision vector is [dr; (r_i, X_{i+1}) for
i = 0..Np-1], the held references r_i lifted too (r_i - r_{i-1} = dr_i, 0 after Nu), so
that every torque and joint row touches the variables of one sample only and the KKT
matrix is banded (with dr entering every row the KKT had dense columns). The 50
substeps live inside one SX Function (``sample``, see :func:`sample_function`), mapped
over the Np samples (``Function.map``) and expanded to SX for IPOPT. Torque rows are
scaled by the torque limit (dimensionless, as in refgov's governor). Exact Hessian of
the Lagrangian. Sizes on the paper's case: 368 variables, 360 equality rows, 6000
torque and 6000 joint rows.

Warm start: the previous increments shifted by one sample (last one 0); the sample
states are a rollout of the model from the measured state under those increments (so
the guess satisfies the dynamics), and the constraint and bound multipliers are the
previous ones shifted by one sample (IPOPT ``warm_start_init_point``).

Status: ``Solve_Succeeded`` or ``Solved_To_Acceptable_Level`` (counted apart) with the
plan re-rolled from the measured state and checked at every physics step (scaled
excess <= :data:`PLAN_FEAS_TOL`); anything else is a failure and the previous reference
is held.

Measured alternatives (paper's case, 1 s): single shooting in IPOPT (8 variables, dense
12000 x 8 Jacobian) ~210 ms per one-iteration solve against ~70 ms; JIT-compiling the
sample function and its derivatives (``sample_options={"jit": True, ...}``) ~15 % faster
per step for ~20 s of gcc at build time; shifted multipliers: 1 IPOPT iteration per step
at steady state against 6 without them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from refgov.errors import ConfigError
from refgov.peers.base import PeerGovernor, Solution
from refgov.peers.model import PLAN_FEAS_TOL, import_casadi, references_mx, sample_function

SUCCESS = ("Solve_Succeeded",)
ACCEPTABLE = ("Solved_To_Acceptable_Level",)

IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-6,
    "acceptable_tol": 1e-4,
    "acceptable_iter": 5,
    "constr_viol_tol": 1e-6,
    "acceptable_constr_viol_tol": 1e-6,
    "mu_strategy": "adaptive",
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
    # MUMPS: AMD ordering and no maximum-weight-matching pre-permutation. The defaults
    # (automatic ordering, permuting scaling 7) spend ~250 ms per solve in the symbolic
    # analysis of this KKT system (12k inequality rows); these take ~12 ms (measured).
    "mumps_pivot_order": 0,
    "mumps_permuting_scaling": 0,
}


@dataclass
class CasadiNMPC(PeerGovernor):
    """Nonlinear MPC reference governor in CasADi + IPOPT (see module docstring)."""

    ipopt_options: dict[str, Any] = field(default_factory=dict)
    casadi_options: dict[str, Any] = field(default_factory=dict)
    sample_options: dict[str, Any] = field(default_factory=dict)
    warm_multipliers: bool = True
    shooting: str = "multiple"

    def _build(self) -> None:
        ca = import_casadi()
        self.solver_name = "casadi-ipopt"
        s, par = self.settings, self.par
        n, nx = 2, 4
        Np, Nu, m = s.horizon, s.control_horizon, s.substeps
        F = sample_function(par, s, self.sample_options)
        self._sample = F
        self._rollout = F.mapaccum("rollout", Np)  # (x0, R (n, Np)) -> X_1..X_Np, tau, q

        x0 = ca.MX.sym("x0", nx)
        r_prev = ca.MX.sym("r_prev", n)
        q_des = ca.MX.sym("q_des", n, Np)
        dr = ca.MX.sym("dr", n, Nu)
        nd = nx + n  # multiple shooting, per sample: [r_i; X_{i+1}] and their defects
        if self.shooting == "multiple":
            # the held reference lifted as well: each row then touches one sample (banded KKT)
            Z = ca.MX.sym("Z", nd, Np)
            R, X = Z[:n, :], Z[n:, :]
            X_start = ca.horzcat(x0, X[:, : Np - 1])
            X_next, TAU, Q = F.map(Np, "serial")(X_start, R)
            R_before = ca.horzcat(r_prev, R[:, : Np - 1])
            moves = ca.horzcat(dr, ca.MX.zeros(n, Np - Nu))  # r_i - r_{i-1}: dr_i, 0 after Nu
            defects = [ca.vec(ca.vertcat(X_next - X, R - R_before - moves))]
            w = ca.vertcat(ca.vec(dr), ca.vec(Z))
        elif self.shooting == "single":
            R = references_mx(ca, r_prev, dr, Np)
            X, TAU, Q = self._rollout(x0, R)
            defects = []
            w = ca.vec(dr)
        else:
            raise ConfigError(f"shooting {self.shooting!r}: expected 'multiple' or 'single'")

        err = q_des - X[:n, :]
        cost = ca.sum2(ca.mtimes(ca.DM(s.psi).T, err**2)) + ca.sum2(
            ca.mtimes(ca.DM(s.lam).T, dr**2)
        )
        inv_lim = ca.DM(1.0 / par.torque_limit)
        g = ca.vertcat(
            *defects,
            ca.vec(TAU * ca.repmat(inv_lim, 1, m * Np)),
            ca.vec(Q if s.joint_rows == "physics" else X[:n, :]),
        )
        p = ca.vertcat(x0, r_prev, ca.vec(q_des))
        opts = {f"ipopt.{k}": v for k, v in {**IPOPT_OPTIONS, "max_iter": s.max_iter}.items()}
        opts.update({f"ipopt.{k}": v for k, v in self.ipopt_options.items()})
        opts["print_time"] = False
        opts["error_on_fail"] = False
        opts["expand"] = True
        opts.update(self.casadi_options)
        self._solver = ca.nlpsol("peer_nmpc", "ipopt", {"x": w, "p": p, "f": cost, "g": g}, opts)

        bound = par.torque_bound / par.torque_limit
        tau_lo = np.tile(-bound, m * Np)
        mq = m if s.joint_rows == "physics" else 1  # joint rows per sample
        q_lo = np.tile(par.joint_limits[:, 0], mq * Np)
        q_hi = np.tile(par.joint_limits[:, 1], mq * Np)
        n_def = nd * Np if self.shooting == "multiple" else 0
        self._lbg = np.concatenate([np.zeros(n_def), tau_lo, q_lo])
        self._ubg = np.concatenate([np.zeros(n_def), -tau_lo, q_hi])
        inf = np.full(n_def, np.inf)
        dmax = np.full(n * Nu, s.max_increment_rad)
        self._lbx = np.concatenate([-dmax, -inf])
        self._ubx = np.concatenate([dmax, inf])
        # per-sample block sizes of g and w, to shift multipliers by one sample
        self._g_blocks = [(n * m * Np, n * m), (n * mq * Np, n * mq)]
        self._w_blocks = [(n * Nu, n)]
        if self.shooting == "multiple":
            self._g_blocks.insert(0, (n_def, nd))
            self._w_blocks.append((n_def, nd))
        self._n_def = n_def
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._nz = n * Nu

    @staticmethod
    def _shift(vec: np.ndarray, blocks: list[tuple[int, int]]) -> np.ndarray:
        out = []
        start = 0
        for size, per in blocks:
            b = vec[start : start + size]
            out.append(np.concatenate([b[per:], b[-per:]]))
            start += size
        return np.concatenate(out)

    def _solve(
        self, x: np.ndarray, r_prev: np.ndarray, q_des: np.ndarray, guess: np.ndarray
    ) -> Solution:
        s = self.settings
        Np = s.horizon
        idx = np.minimum(np.arange(Np), s.control_horizon - 1)
        R0 = (r_prev[None, :] + np.cumsum(guess, axis=0)[idx]).T  # (n, Np)
        w0 = guess.reshape(-1)
        if self.shooting == "multiple":
            X0 = np.asarray(self._rollout(x, R0)[0])  # (nx, Np), consistent with the guess
            w0 = np.concatenate([w0, np.vstack([R0, X0]).reshape(-1, order="F")])
        p = np.concatenate([x, r_prev, q_des.T.reshape(-1, order="F")])
        args: dict[str, Any] = {
            "x0": w0,
            "p": p,
            "lbx": self._lbx,
            "ubx": self._ubx,
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        if self.warm_multipliers and self._lam_g is not None and self._lam_x is not None:
            args["lam_g0"] = self._shift(self._lam_g, self._g_blocks)
            args["lam_x0"] = self._shift(self._lam_x, self._w_blocks)
        t0 = time.perf_counter()
        res = self._solver(**args)
        solve_ms = (time.perf_counter() - t0) * 1e3
        st = self._solver.stats()
        status = str(st.get("return_status", "unknown"))
        iters = int(st.get("iter_count", -1))
        if not 0 <= iters <= 100 * s.max_iter:  # not set when IPOPT stops before iterating
            iters = -1
        ok = status in SUCCESS or status in ACCEPTABLE
        if not ok:
            self._lam_g = self._lam_x = None  # cold multipliers next time
            return Solution(None, status, iters, solve_ms)
        w = np.asarray(res["x"]).ravel()
        self._lam_g = np.asarray(res["lam_g"]).ravel()
        self._lam_x = np.asarray(res["lam_x"]).ravel()
        # IPOPT relaxes bounds by 1e-8 (bound_relax_factor): clip back into the box
        dr = np.clip(w[: self._nz], -s.max_increment_rad, s.max_increment_rad)
        dr = dr.reshape(s.control_horizon, 2)
        excess = self._record_violation(x, r_prev, dr)
        if excess > PLAN_FEAS_TOL:
            self._lam_g = self._lam_x = None
            return Solution(None, f"infeasible plan ({excess:.2e}); {status}", iters, solve_ms)
        return Solution(dr, status, iters, solve_ms, acceptable=status in ACCEPTABLE)

    def _record_violation(self, x: np.ndarray, r_prev: np.ndarray, dr: np.ndarray) -> float:
        """Roll the returned plan out again (single shooting), record its worst excess over
        the torque (N m) and joint (rad) rows of the problem; return the worst scaled
        excess (torque / limit, joint in rad)."""
        s, par = self.settings, self.par
        idx = np.minimum(np.arange(s.horizon), s.control_horizon - 1)
        R = (r_prev[None, :] + np.cumsum(dr, axis=0)[idx]).T
        _, tau, q = (np.asarray(v) for v in self._rollout(x, R))
        bound = par.torque_bound[:, None]
        tau_excess = np.maximum(np.abs(tau) - bound, 0.0)
        if s.joint_rows == "sample":
            q = q[:, s.substeps - 1 :: s.substeps]  # the rows of the problem: at the samples
        lim = par.joint_limits
        q_excess = np.maximum(np.maximum(q - lim[:, 1:2], 0.0), np.maximum(lim[:, 0:1] - q, 0.0))
        self._note_plan_violation(
            float(tau_excess.max(initial=0.0)), float(q_excess.max(initial=0.0))
        )
        scaled = tau_excess / par.torque_limit[:, None]
        return max(float(scaled.max(initial=0.0)), float(q_excess.max(initial=0.0)))

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        out["shooting"] = self.shooting
        return out
