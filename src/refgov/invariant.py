"""Invariant sets of the computed-torque PD loop under a held reference.

**The argument.** With an exact model the PD law of :mod:`refgov.pd` makes every joint's
error e_i = r_i - q_i obey e'' + Kd_i e' + Kp_i e = 0 while the reference r is held
(qd_ref = qdd_ref = 0). The per-joint energy

    V_i = (qd_i^2 + Kp_i e_i^2) / 2,      dV_i/dt = -Kd_i qd_i^2 <= 0,

never grows, so every set S(r, c) = {V_i <= c_i for all i} is invariant while r is held.
This module works with the equivalent *error radius* rho_i = sqrt(2 V_i / Kp_i) =
sqrt(e_i^2 + qd_i^2 / Kp_i) (rad), whose level R_i = sqrt(2 c_i / Kp_i) is the largest
|e_i| in the set. On S(r, c):

* |e_i| <= R_i, so the joint row r_i - R_i >= lo_i, r_i + R_i <= hi_i is exact;
* |qd_i| <= sqrt(2 c_i) = sqrt(Kp_i) R_i;
* |a_i| = |Kp_i e_i - Kd_i qd_i| <= sqrt(2 c_i (Kp_i + Kd_i^2)) (the largest value of a
  linear form on the ellipse), and the commanded torque is
  tau = M(q) a + N(q, qd) + F(qd), F = fd qd + fs sign(qd) (the PD's friction
  compensation, dead band included: |F_i| <= fd_i |qd_i| + fs_i). So
  |tau_i| <= sum_j sup|M_ij| sup|a_j| + sup|g_i| + sum_jk Cbar_ijk |qd_j|max |qd_k|max
  + fd_i |qd_i|max + fs_i, with the sups over the set's box of q, bounded by
  :class:`refgov.model_bounds.ModelBounds` (centre value plus Lipschitz constants times
  the box's half-widths; its docstring says how the constants are estimated and what
  makes them sound or conservative).

**The levels.** For a held r, :class:`HoldSet` returns the largest levels of the form
R_i = min(shape_i u, d_i(r)): a common radius u (``shape`` = 1 by default, the same
|e| allowed on every joint), each joint's capped at d_i(r), its distance to the nearer
limit less ``joint_margin_rad``. The torque bound above is a nondecreasing quadratic in
u between the caps, so the largest u that keeps every |tau_i| <= limit_i (1 - margin)
is found exactly (the root of that quadratic on the piece where the first row binds).
r is *admissible* when it is inside the limits less the margin and its static torque
|g(r)| + fs fits the budget; otherwise there is no set (R = 0, margin -inf).

**Friction.** The argument is exact for the frictionless exact model. The plant's
``frictionloss`` (MuJoCo's soft dry friction, at most fs_i per joint) and the PD's
compensation fs sign(qd) (off inside the dead band |qd| <= 0.01 rad/s) leave a residual
torque d with |d_i| <= fs_i, and dV_i/dt = -Kd_i qd_i^2 + qd_i (M^-1 d)_i, which is not
sign-definite. Joint i's own residual is small in motion (the compensation cancels the
friction) and dissipative at rest (static friction opposes the motion). The one that
breaks invariance is another joint's: a joint held by static friction inside the dead
band does not follow its PD law, and its friction torque, up to fs_j, accelerates joint
i by (M^-1)_ij d_j. That is a bounded disturbance whose static effect on e_i is at most
sum_{j != i} |(M^-1)_ij| fs_j / Kp_i (:func:`friction_allowance`); a
:class:`HoldSet` built with that ``allowance_rad`` keeps the limits for error radii up
to R + allowance, so a state may leave its set by that much. This is a model of the
disturbance's size, not a proof: the claim for the real plant is empirical (holding r
from states on a set's boundary on the MuJoCo plant keeps every limit,
``tests/test_invariant.py``; the ERG's random motions keep every limit,
``tests/baselines/test_explicit_governor.py``). The UR5e and Panda have no ``frictionloss``: their
allowance is 0. The torque rows include the compensation fs itself. The physics step
(semi-implicit Euler, 1 ms) perturbs V by O(h sqrt(Kp)) relative, which the margins and
the bounds' conservatism absorb (same tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError
from refgov.governor.constraints import JOINT_MARGIN_RAD, TORQUE_MARGIN
from refgov.model_bounds import ModelBounds, TermEvaluator, cached_bounds

_ROOT_BACKOFF = 1e-9
"""Relative back-off of the common radius from the exact root (floating point)."""


def error_energy(q: np.ndarray, qd: np.ndarray, r: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """V_i = (qd_i^2 + Kp_i (r_i - q_i)^2) / 2 per joint, (n,) in rad^2/s^2."""
    e = np.asarray(r, dtype=float) - np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    return 0.5 * (qd * qd + np.asarray(kp, dtype=float) * e * e)


def error_radius(q: np.ndarray, qd: np.ndarray, r: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """rho_i = sqrt(2 V_i / Kp_i) = sqrt(e_i^2 + qd_i^2 / Kp_i) per joint, (n,) in rad."""
    return np.sqrt(2.0 * error_energy(q, qd, r, kp) / np.asarray(kp, dtype=float))


def radius_level(radius: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """The level c_i = Kp_i R_i^2 / 2 (rad^2/s^2) of an error radius R_i (rad)."""
    radius = np.asarray(radius, dtype=float)
    return 0.5 * np.asarray(kp, dtype=float) * radius * radius


@dataclass(frozen=True)
class Hold:
    """The set of one held reference.

    Attributes:
        reference: r, (n,) rad.
        radius_rad: R_i, (n,): the set is {error_radius_i <= R_i for all i}.
        levels: c_i = Kp_i R_i^2 / 2, (n,) rad^2/s^2: the set is {V_i <= c_i}.
        admissible: False when r has no set (outside the limits less the margin, or its
            static torque over the budget); then R = 0.
    """

    reference: np.ndarray
    radius_rad: np.ndarray
    levels: np.ndarray
    admissible: bool

    def margin(self, q: np.ndarray, qd: np.ndarray, kp: np.ndarray) -> float:
        """min_i (R_i - error_radius_i(q, qd)), rad: >= 0 inside the set; -inf when
        r is not admissible."""
        if not self.admissible:
            return -np.inf
        return float(np.min(self.radius_rad - error_radius(q, qd, self.reference, kp)))


class HoldSet:
    """The largest invariant, constraint-admissible sets of held references of one arm
    under the computed-torque PD with gains ``kp``, ``kd`` (module docstring).

    Args:
        arm: the controller's (nominal) arm: its M, bias, friction and limits.
        kp, kd: the PD gains, (n,).
        joint_margin_rad: back-off from each joint limit, rad.
        torque_margin: fraction of each torque limit held back.
        shape: (n,) positive weights of the common radius (R_i = min(shape_i u, d_i)).
        allowance_rad: (n,) the limits are kept for every error radius up to
            R_i + allowance_i, not just R_i: room for a state that leaves the set a
            little (friction: module docstring, :func:`friction_allowance`). None: 0,
            the exact sets.
        bounds: the model constants (estimated from ``arm`` when None).
    """

    def __init__(
        self,
        arm: Arm,
        kp: np.ndarray,
        kd: np.ndarray,
        *,
        joint_margin_rad: float = JOINT_MARGIN_RAD,
        torque_margin: float = TORQUE_MARGIN,
        shape: np.ndarray | None = None,
        allowance_rad: np.ndarray | None = None,
        bounds: ModelBounds | None = None,
    ) -> None:
        n = arm.n
        kp = np.asarray(kp, dtype=float)
        kd = np.asarray(kd, dtype=float)
        if kp.shape != (n,) or kd.shape != (n,):
            raise ConfigError(
                f"kp={kp.tolist()} kd={kd.tolist()}: expected {n} gains each (joints "
                f"{list(arm.joint_names)})"
            )
        if not (np.all(np.isfinite(kp)) and np.all(kp > 0) and np.all(np.isfinite(kd))):
            raise ConfigError(f"kp={kp.tolist()} kd={kd.tolist()}: expected kp > 0, finite kd")
        if np.any(kd < 0):
            raise ConfigError(f"kd={kd.tolist()}: expected non-negative gains")
        if not (np.isfinite(joint_margin_rad) and joint_margin_rad >= 0):
            raise ConfigError(f"joint_margin_rad={joint_margin_rad!r}: expected an angle >= 0")
        if not (np.isfinite(torque_margin) and 0 <= torque_margin < 1):
            raise ConfigError(f"torque_margin={torque_margin!r}: expected a fraction in [0, 1)")
        room = np.zeros(n) if allowance_rad is None else np.asarray(allowance_rad, dtype=float)
        if room.shape != (n,) or not (np.all(np.isfinite(room)) and np.all(room >= 0)):
            raise ConfigError(
                f"allowance_rad={np.asarray(allowance_rad).tolist()}: expected {n} angles >= 0"
            )
        weights = np.ones(n) if shape is None else np.asarray(shape, dtype=float)
        if weights.shape != (n,) or not (np.all(np.isfinite(weights)) and np.all(weights > 0)):
            raise ConfigError(f"shape={np.asarray(shape).tolist()}: expected {n} positive weights")
        self.arm = arm
        self.kp, self.kd = kp, kd
        self.shape = weights
        self.allowance = room
        self.terms = TermEvaluator(arm)
        self.bounds = bounds if bounds is not None else cached_bounds(arm, self.terms)
        lim = arm.joint_limits_rad
        self.lo = lim[:, 0] + joint_margin_rad
        self.hi = lim[:, 1] - joint_margin_rad
        self.budget_nm = arm.torque_limits_nm * (1.0 - torque_margin)
        self._budget = self.budget_nm.tolist()
        self.speed_gain = np.sqrt(kp)  # |qd_i| <= sqrt(Kp_i) R_i
        self.accel_gain = np.sqrt(kp * (kp + kd * kd))  # |a_i| <= this R_i
        self.viscous = arm.viscous_nms.copy()
        self.coulomb = arm.coulomb_nm.copy()
        b = self.bounds
        # the constants as matrices: (R @ lm_flat)[i n + j] = sum_k LM_ijk R_k, etc.
        self._lm_flat = b.lipschitz_mass_nms2.reshape(n * n, n).T.copy()
        self._lg_t = b.lipschitz_gravity_nm.T.copy()
        self._cor_flat = b.coriolis_nms2.reshape(n, n * n).T.copy()

    # ------------------------------------------------------------------ the levels
    def limit_distance(self, r: np.ndarray) -> np.ndarray:
        """d_i(r): distance of r_i to its nearer limit less the margin, (n,) rad
        (negative outside, +inf for a joint without limits)."""
        r = np.asarray(r, dtype=float)
        return np.minimum(r - self.lo, self.hi - r)

    def torque_bound(self, r: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """The bound of |tau_i| over the set of radii ``radius`` around ``r``, (n,) N m."""
        mass, gravity = self.terms.mass_gravity(np.asarray(r, dtype=float))
        return self._bound(np.abs(mass), np.abs(gravity), np.atleast_2d(radius))[0]

    def _bound(self, mass: np.ndarray, gravity: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """(G, n) torque bounds for G radius vectors (G, n); |M(r)|, |g(r)| given."""
        n = self.arm.n
        m_hat = mass[None] + (radius @ self._lm_flat).reshape(-1, n, n)
        speed = radius * self.speed_gain
        out = (m_hat @ (radius * self.accel_gain)[:, :, None])[:, :, 0]
        out += gravity[None] + radius @ self._lg_t
        out += (speed[:, :, None] * speed[:, None, :]).reshape(-1, n * n) @ self._cor_flat
        out += self.viscous * speed + self.coulomb
        return out

    def _coefficients(
        self, mass: np.ndarray, gravity: np.ndarray, alpha: np.ndarray, beta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c0, c1, c2): the torque bound c0 + c1 u + c2 u^2 for R = alpha u + beta."""
        n = self.arm.n
        p = mass + (beta @ self._lm_flat).reshape(n, n)
        q = (alpha @ self._lm_flat).reshape(n, n)
        a_alpha, a_beta = self.accel_gain * alpha, self.accel_gain * beta
        w_alpha, w_beta = self.speed_gain * alpha, self.speed_gain * beta
        cor = self._cor_flat
        cross = np.outer(w_alpha, w_beta)
        c0 = p @ a_beta + gravity + beta @ self._lg_t
        c0 += np.outer(w_beta, w_beta).reshape(-1) @ cor + self.viscous * w_beta + self.coulomb
        c1 = p @ a_alpha + q @ a_beta + alpha @ self._lg_t
        c1 += (cross + cross.T).reshape(-1) @ cor + self.viscous * w_alpha
        c2 = q @ a_alpha + np.outer(w_alpha, w_alpha).reshape(-1) @ cor
        return c0, c1, c2

    def hold(self, r: np.ndarray) -> Hold:
        """The largest set of the form R_i = min(shape_i u, d_i(r) - allowance_i) around
        ``r``; the limits hold for error radii up to R + allowance."""
        r = np.array(r, dtype=float)
        n = self.arm.n
        room = self.limit_distance(r) - self.allowance
        zero = np.zeros(n)
        mass, gravity = self.terms.mass_gravity(r)
        mass, gravity = np.abs(mass), np.abs(gravity)
        if np.any(room < 0) or np.any(
            self._bound(mass, gravity, self.allowance[None])[0] > self.budget_nm
        ):
            return Hold(r, zero, zero.copy(), False)
        u = self._common_radius(mass, gravity, room)
        radius = np.minimum(self.shape * u, room)
        return Hold(r, radius, radius_level(radius, self.kp), True)

    def _common_radius(self, mass: np.ndarray, gravity: np.ndarray, room: np.ndarray) -> float:
        """The largest u with every torque bound at R + allowance within the budget,
        R_i = min(shape_i u, room_i). R is affine in u between the caps room_i / shape_i,
        so the bound is a quadratic there: find the first cap where the bound passes the
        budget, then the root of the quadratic on the piece that ends at it. (Python floats
        for the per-row part: a handful of rows costs less this way than numpy calls.)"""
        caps = room / self.shape
        finite = sorted(c for c in caps.tolist() if math.isfinite(c))
        start, end = 0.0, math.inf
        if finite:
            at_caps = np.minimum(self.shape * np.array(finite)[:, None], room) + self.allowance
            over = self._bound(mass, gravity, at_caps) > self.budget_nm
            first = next((k for k, row in enumerate(over.tolist()) if any(row)), None)
            if first is not None:
                start, end = (finite[first - 1] if first > 0 else 0.0), finite[first]
            elif len(finite) == caps.size:
                return finite[-1]  # every joint at its cap and the torque still fits
            else:
                start = finite[-1]
        uncapped = caps > start
        alpha = np.where(uncapped, self.shape, 0.0)
        beta = np.where(uncapped, 0.0, np.where(np.isfinite(room), room, 0.0)) + self.allowance
        c0, c1, c2 = self._coefficients(mass, gravity, alpha, beta)
        u = math.inf
        rows = zip(self._budget, c0.tolist(), c1.tolist(), c2.tolist(), strict=True)
        for budget, a0, a1, a2 in rows:
            if a1 + a2 <= 0.0:
                continue  # a row that does not grow on this piece
            slack = max(budget - a0, 0.0)
            u = min(u, 2.0 * slack / (a1 + math.sqrt(a1 * a1 + 4.0 * a2 * slack)))
        return min(max(u * (1.0 - _ROOT_BACKOFF), start), end)

    # ------------------------------------------------------------- the state test
    def levels(self, r: np.ndarray) -> np.ndarray:
        """c(r), (n,) rad^2/s^2: the set {V_i <= c_i} keeps every limit while r is held."""
        return self.hold(r).levels

    def margin(self, q: np.ndarray, qd: np.ndarray, r: np.ndarray) -> float:
        """min_i (R_i(r) - error_radius_i(q, qd, r)), rad: >= 0 iff the state is in the
        set of r; -inf when r is not admissible."""
        return self.hold(r).margin(q, qd, self.kp)

    def contains(self, q: np.ndarray, qd: np.ndarray, r: np.ndarray) -> bool:
        """Whether the state (q, qd) is in the set of the held reference r."""
        return self.margin(q, qd, r) >= 0.0


def friction_allowance(arm: Arm, kp: np.ndarray, bounds: ModelBounds | None = None) -> np.ndarray:
    """Room for the dry friction of the other joints, (n,) rad: allowance_i =
    sum_{j != i} sup|(M^-1)_ij| fs_j / Kp_i, the static error offset that joint j's
    friction torque (up to fs_j while the joint is held inside the dead band) can force on
    joint i through M^-1. Zero on an arm without ``frictionloss``. A heuristic of the
    disturbance's size, not a bound of its effect: what is tested is that the ERG's random
    motions on the paper's arm keep every limit with it
    (``tests/baselines/test_explicit_governor.py``)."""
    bounds = bounds if bounds is not None else cached_bounds(arm)
    cross = bounds.inverse_mass * (1.0 - np.eye(arm.n))
    return cross @ arm.coulomb_nm / np.asarray(kp, dtype=float)
