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
keeps every limit (less :data:`TORQUE_MARGIN_FRACTION`). A state x is in the terminal set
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
    """

    arm: Arm
    kp: np.ndarray
    kd: np.ndarray
    bounds: ModelBounds = field(init=False)
    _cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = field(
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
        kp, kd, arm, bounds = self.kp, self.kd, self.arm, self.bounds
        err = np.sqrt(2.0 * levels / kp)
        speed = np.sqrt(2.0 * levels)
        u = np.sqrt(2.0 * levels * (kp + kd * kd))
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

    def _at(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(M(r), g(r), the joint-limit levels) of reference ``r``; None when r is not
        inside its joint limits (less the margin). Cached per reference."""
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
                self._cache[key] = (*self.mass_gravity(r), joint)
        return self._cache[key]

    def holds(self, r: np.ndarray, energy: np.ndarray) -> bool:
        """Whether the set {V_i <= energy_i / (1 - SHRINK)} about ``r`` keeps every limit
        while r is held: its errors inside the joint limits, its torque bound inside
        the torque limits."""
        at = self._at(np.asarray(r, dtype=float))
        if at is None:
            return False
        mass, grav, joint = at
        levels = np.asarray(energy, dtype=float) / (1.0 - SHRINK)
        if np.any(levels > joint):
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
        the set of r_k that keeps every limit (:meth:`holds`)."""
        n = self.arm.n
        refs = np.atleast_2d(refs)
        energy = error_energy(x[:n], x[n:], refs[0], self.kp)
        half_kp = np.sqrt(0.5 * self.kp)
        previous = None
        for r in refs:
            if previous is not None:
                jump = np.abs(r - previous)
                if not jump.any():
                    continue
                energy = (np.sqrt(energy) + half_kp * jump) ** 2
            if not self.holds(r, energy):
                return False
            previous = r
        return True
