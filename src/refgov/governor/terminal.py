"""Where holding a reference keeps every limit for ever: :class:`TerminalSet`.

Under the computed-torque PD law with an exact model, a held reference r makes each
joint's error e_i = r_i - q_i obey e'' + Kd_i e' + Kp_i e = 0, so each joint's energy

    V_i(x) = (qd_i^2 + Kp_i e_i^2) / 2

never grows, and every box of levels {x : V_i(x) <= c_i for all i} is invariant while r is
held. On such a set

    |e_i| <= sqrt(2 c_i / Kp_i),   |qd_i| <= sqrt(2 c_i),
    |Kp_i e_i - Kd_i qd_i| <= U_i = sqrt(2 c_i (Kp_i + Kd_i^2))

(the last: Cauchy-Schwarz on (sqrt(Kp_i) e_i, qd_i)). The commanded torque is
tau = M(q) u + g(q) + C(q, qd) qd + fd qd + fs sign(qd) with u_i = Kp_i e_i - Kd_i qd_i, so

    |tau_j| <= sum_i (|M_ji(r)| + sum_k LM_jik E_k) U_i + |g_j(r)| + sum_k LG_jk E_k
               + sum_ik CBAR_jik W_i W_k + fd_j W_j + fs_j,

E_k = sqrt(2 c_k / Kp_k) and W_k = sqrt(2 c_k) the set's error and speed bounds (the
mean value theorem on M and g; C(q, qd) qd = sum_ik C_jik qd_i qd_k, the velocity's
quadratic part of the bias). The constants LM_jik >= sup |dM_ji/dq_k|,
LG_jk >= sup |dg_j/dq_k| and CBAR_jik >= sup |C_jik| over the joint ranges are
:class:`refgov.model_bounds.ModelBounds` (estimated once per arm, with their safety
factor; what makes them sound or conservative is said there).

A set of levels c keeps every limit (:meth:`TerminalSet.holds`) when each c_i is within
the joint-limit level Kp_i dist_i^2 / 2 (dist_i the distance from r_i to its nearer joint
limit, less :data:`JOINT_MARGIN_RAD`, at most :data:`MAX_ERROR_RAD`) and the torque bound
keeps every limit (less :data:`TORQUE_MARGIN_FRACTION`); where the run has them, each
speed bound W_i = sqrt(2 c_i) within the joint's speed limit, and every geom pair the arm
can bring into contact clear of the minimum distance over the set's error box: a pair's
distance at r, less sum_i L_pi E_i (its levers times the error bounds,
:class:`refgov.collision.CollisionPairs`: how far the box can move it), at least the
minimum distance. That is conservative: the levers bound the distance's rate at every
configuration. A state x is in the terminal set
of r (:meth:`TerminalSet.contains`) when the level set through it, c_i = V_i(x) /
(1 - :data:`SHRINK`), keeps every limit: it is invariant, holds x, and its bounds hold.

Friction: the plant's Coulomb friction (MuJoCo's ``frictionloss``) and the PD's
compensation fs sign(qd), off in its dead band, differ by at most 2 fs; it acts against
the motion on the plant, so it only takes energy out of the physical motion, but through
M(q)^-1 it couples into the other joints' error dynamics. :data:`SHRINK` leaves room for
that, and the tests hold references for 10 s from random states inside the set on the
plant, friction and all. The argument needs the PD at every physics step
(``pd_mode="physics"``) and the governor's model to be the plant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.collision import CollisionPairs
from refgov.model_bounds import ModelBounds, cached_bounds

__all__ = [
    "JOINT_MARGIN_RAD",
    "MAX_ERROR_RAD",
    "SHRINK",
    "TORQUE_MARGIN_FRACTION",
    "TerminalSet",
    "error_energy",
]

JOINT_MARGIN_RAD = 1e-5
"""The set keeps this far inside each joint limit (the certification's joint margin)."""

TORQUE_MARGIN_FRACTION = 1e-5
"""The set's torque bound keeps this fraction of each limit free."""

MAX_ERROR_RAD = np.pi
"""Largest |e_i| the set allows (the bound is global, so only its tightness suffers)."""

SHRINK = 0.1
"""A state is in the set when V_i <= (1 - SHRINK) c_i: room for the friction's coupling."""

CACHE_SIZE = 64
"""References whose levels are kept (a plan's few references, over a few steps)."""


def error_energy(q: np.ndarray, qd: np.ndarray, r: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """V_i = (qd_i^2 + Kp_i (r_i - q_i)^2) / 2 per joint, (n,) (or (..., n))."""
    e = r - q
    return 0.5 * (qd * qd + kp * e * e)


@dataclass(eq=False)
class TerminalSet:
    """The level sets of the computed-torque loop that keep every limit (module docstring).

    Attributes:
        arm: the arm (its limits, friction and model).
        kp, kd: (n,) the PD gains.
        bounds: the model's constants (:func:`refgov.model_bounds.cached_bounds`).
        velocity_limit: (n,) the joint speed limits, rad/s (inf: none); None: none.
        collision: the geom pairs that must stay ``min_distance_m`` apart; None: none.
        min_distance_m: the minimum distance between them, m.
    """

    arm: Arm
    kp: np.ndarray
    kd: np.ndarray
    velocity_limit: np.ndarray | None = None
    collision: CollisionPairs | None = None
    min_distance_m: float = 0.0
    bounds: ModelBounds = field(init=False)
    _cache: dict[bytes, tuple[np.ndarray, ...] | None] = field(
        init=False, default_factory=dict, repr=False
    )

    def __post_init__(self) -> None:
        self.kp = np.asarray(self.kp, dtype=float)
        self.kd = np.asarray(self.kd, dtype=float)
        self._model = self.arm.new_model()
        self._data = mujoco.MjData(self._model)
        self._mass = np.zeros((self._model.nv, self._model.nv))
        self.bounds = cached_bounds(self.arm)

    def mass_gravity(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """M(q) (n, n) and the bias at rest g(q) (n,) of the arm's joints."""
        model, data, arm = self._model, self._data, self.arm
        data.qpos[arm.qpos_ids] = q
        data.qvel[:] = 0.0
        mujoco.mj_fwdPosition(model, data)
        mujoco.mj_fwdVelocity(model, data)
        mujoco.mj_fullM(model, data, self._mass)
        dof = arm.dof_ids
        return self._mass[np.ix_(dof, dof)].copy(), data.qfrc_bias[dof].copy()

    def _bound(self, mass: np.ndarray, grav: np.ndarray, levels: np.ndarray) -> np.ndarray:
        """(n,) the torque bound over {V_i <= levels_i} about a reference where M = ``mass``
        and g = ``grav`` (module docstring)."""
        kp, kd = self.kp, self.kd
        return self._bound_of(
            mass,
            grav,
            np.sqrt(2.0 * levels / kp),
            np.sqrt(2.0 * levels),
            np.sqrt(2.0 * levels * (kp + kd * kd)),
        )

    def _bound_of(
        self, mass: np.ndarray, grav: np.ndarray, err: np.ndarray, speed: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        """(n,) the torque bound over the states within ``err`` of the reference where
        M = ``mass`` and g = ``grav``, with speeds within ``speed`` and |u_i| within ``u``."""
        bounds, arm = self.bounds, self.arm
        return (
            bounds.mass_bound(mass, err) @ u
            + bounds.gravity_bound(grav, err)
            + bounds.coriolis_bound(speed)
            + arm.viscous_nms * speed
            + arm.coulomb_nm
        )

    def torque_bound(self, r: np.ndarray, levels: np.ndarray) -> np.ndarray:
        """(n,) the bound of |tau| over {V_i <= levels_i} holding ``r``, N m."""
        return self._bound(*self.mass_gravity(r), np.asarray(levels, dtype=float))

    def _at(self, r: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """(M(r), g(r), the joint-limit levels, the pairs' distances at r) of reference
        ``r``; None when r is not inside its joint limits (less the margin). Cached per
        reference."""
        key = r.tobytes()
        if key not in self._cache:
            if len(self._cache) >= CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            lim = self.arm.joint_limits_rad
            with np.errstate(invalid="ignore"):
                dist = np.minimum(r - lim[:, 0], lim[:, 1] - r) - JOINT_MARGIN_RAD
            dist = np.where(np.isnan(dist), np.inf, dist)
            if np.any(dist <= 0.0):
                self._cache[key] = None
            else:
                joint = 0.5 * self.kp * np.minimum(dist, MAX_ERROR_RAD) ** 2
                if self.velocity_limit is not None:  # W_i = sqrt(2 c_i) within the limit
                    speed = np.asarray(self.velocity_limit, dtype=float)
                    joint = np.minimum(joint, 0.5 * (speed * (1.0 - TORQUE_MARGIN_FRACTION)) ** 2)
                pairs = (
                    self.collision.distances(r)
                    if self.collision is not None and len(self.collision)
                    else np.zeros(0)
                )
                self._cache[key] = (*self.mass_gravity(r), joint, pairs)
        return self._cache[key]

    def holds(self, r: np.ndarray, energy: np.ndarray) -> bool:
        """Whether the set {V_i <= energy_i / (1 - SHRINK)} about ``r`` keeps every limit
        while r is held: its errors inside the joint limits, its torque bound inside
        the torque limits."""
        at = self._at(np.asarray(r, dtype=float))
        if at is None:
            return False
        mass, grav, joint, pairs = at
        levels = np.asarray(energy, dtype=float) / (1.0 - SHRINK)
        if np.any(levels > joint):
            return False
        if pairs.size and self.collision is not None:  # the error box clear of every pair
            error = np.sqrt(2.0 * levels / self.kp)
            if np.any(pairs - np.dot(self.collision.levers, error) < self.min_distance_m):
                return False
        bound = self._bound(mass, grav, levels)
        return bool(np.all(bound <= self.arm.torque_limits_nm * (1.0 - TORQUE_MARGIN_FRACTION)))

    def contains(self, x: np.ndarray, r: np.ndarray) -> bool:
        """Whether holding ``r`` from state ``x`` = [q; qd] keeps every limit for ever:
        the level set through x (and :data:`SHRINK` more) keeps them."""
        n = self.arm.n
        return self.holds(r, error_energy(x[:n], x[n:], r, self.kp))

    def chain(self, x: np.ndarray, refs: np.ndarray) -> bool:
        """Whether the references ``refs`` (L, n), each held a sample and the last for
        ever, keep every limit from state ``x`` without a simulation: the energy about
        each reference, bounded through the switches, stays in that reference's set.

        While r_k is held, V about r_k does not grow; switching to r_{k+1} changes each
        error by the jump, so sqrt(V) grows by at most sqrt(Kp / 2) |r_{k+1} - r_k| per
        joint. Starting from V about r_0 at ``x``, every sample's bound must lie inside
        the set of r_k that keeps every limit (:meth:`holds`).

        The check first tries one evaluation at r_0 (:meth:`_widened`): it covers every
        r_k's set at once, so a plan of nearly equal references (an arm at rest) costs
        one model evaluation instead of one per reference; only when it fails are the
        references checked one by one."""
        n = self.arm.n
        refs = np.atleast_2d(np.asarray(refs, dtype=float))
        energy = error_energy(x[:n], x[n:], refs[0], self.kp)
        half_kp = np.sqrt(0.5 * self.kp)
        levels = [energy]
        kept = [refs[0]]
        for r in refs[1:]:
            jump = np.abs(r - kept[-1])
            if not jump.any():
                continue
            energy = (np.sqrt(energy) + half_kp * jump) ** 2
            levels.append(energy)
            kept.append(r)
        if len(kept) > 1 and self._widened(np.array(kept), np.array(levels)):
            return True
        return all(self.holds(r, c) for r, c in zip(kept, levels, strict=True))

    def _widened(self, refs: np.ndarray, energies: np.ndarray) -> bool:
        """Whether the sets {V_i <= energies_ki / (1 - SHRINK)} about each ``refs[k]``
        all keep every limit, judged at refs[0] alone: a state within E_k of r_k is
        within E_k + |r_k - r_0| of r_0, so the bounds about r_0 with the widened error
        E* = max_k (E_k + |r_k - r_0|), the largest speed bound W* and the largest
        |u| bound U* cover every set (the mean value theorem on M and g, as in the
        module docstring). Sound and conservative; cheap: one cached model evaluation."""
        at = self._at(refs[0])
        if at is None:
            return False
        mass, grav, joint, pairs = at
        kp, kd = self.kp, self.kd
        levels = energies / (1.0 - SHRINK)
        speed = np.sqrt(2.0 * levels).max(axis=0)
        err = (np.sqrt(2.0 * levels / kp) + np.abs(refs - refs[0])).max(axis=0)
        if np.any(0.5 * kp * err * err > joint) or np.any(0.5 * speed * speed > joint):
            return False
        if (
            pairs.size
            and self.collision is not None
            and np.any(pairs - np.dot(self.collision.levers, err) < self.min_distance_m)
        ):
            return False
        u = np.sqrt(2.0 * levels * (kp + kd * kd)).max(axis=0)
        bound = self._bound_of(mass, grav, err, speed, u)
        return bool(np.all(bound <= self.arm.torque_limits_nm * (1.0 - TORQUE_MARGIN_FRACTION)))
