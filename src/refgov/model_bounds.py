"""Bounds of the computed-torque law's model terms over boxes of joint angles.

The PD law (:mod:`refgov.pd`) commands tau = M(q) a + N(q, qdot) + F(qdot), with M the
joint-space inertia (``mj_fullM``, armature included) and N = ``qfrc_bias``. For rigid
bodies N splits into gravity and a quadratic form in the velocity,

    N_i(q, qdot) = g_i(q) + sum_jk C_ijk(q) qdot_j qdot_k,     C_ijk = C_ikj,

so g_i(q) = N_i(q, 0), C_ijj(q) = N_i(q, u_j) - g_i(q) and, for j != k,
C_ijk(q) = (N_i(q, u_j + u_k) - N_i(q, u_j) - N_i(q, u_k) + g_i(q)) / 2 (u_j the unit
velocity of joint j): n (n + 1) / 2 + 1 evaluations of ``mj_rne`` give C exactly at one q.

:class:`ModelBounds` bounds these terms over a box |q_k - r_k| <= delta_k around a
centre r inside the joint range:

* ``sup |M_ij| <= |M_ij(r)| + sum_k LM_ijk delta_k`` and
  ``sup |g_i| <= |g_i(r)| + sum_k Lg_ik delta_k``: the mean-value theorem along the box's
  coordinate axes, with LM_ijk >= sup |dM_ij/dq_k| and Lg_ik >= sup |dg_i/dq_k| over the
  whole joint range (which holds every box whose centre is in the range and whose
  half-widths are at most the centre's distance to the limits);
* ``sup |C_ijk| <= Cbar_ijk``, one constant over the whole range;
* ``sup |(M^-1)_ij| <= Minv_ij`` over the whole range (for the friction allowance of
  :func:`refgov.invariant.friction_allowance`).

The constants are estimated once per arm: the derivatives by central finite differences
(step :data:`FD_STEP_RAD`) and C exactly, at :data:`SAMPLES` states drawn uniformly (seeded)
from the joint range, and the largest magnitude found is multiplied by a safety factor
(:data:`SAFETY`). What makes this sound: M, g and C of an arm of hinges are trigonometric
polynomials of low degree in q, so their derivatives are smooth and the sampled maximum
is close to the true one; the factor covers the gap. It is an estimate, not a proof:
``tests/test_invariant.py`` checks the bounds against dense independent sampling of
boxes on the paper's arm, the UR5e and the Panda. What makes it conservative: the
triangle inequality over the box (every derivative at its worst at once), one global
constant per derivative and per Coriolis coefficient, and the safety factor.

A hinge without a range is sampled over one turn [-pi, pi] (its terms are periodic); a
slide joint without a range has no finite bound and is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.errors import ModelError

SAMPLES = 1000
"""States drawn from the joint range to estimate the constants."""

SAFETY = 1.5
"""Factor on the sampled maxima of the derivatives and the Coriolis coefficients."""

FD_STEP_RAD = 1e-5
"""Central finite-difference step of the derivatives, rad (or m on a slide)."""


class TermEvaluator:
    """M(q), g(q) and C(q) of the arm's model on a private ``MjData`` (no callback runs:
    only kinematics, ``mj_crb``/``mj_fullM`` and ``mj_rne`` are called)."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        self.model = arm.new_model()
        self.data = mujoco.MjData(self.model)
        nv = self.model.nv
        self._full = np.zeros((nv, nv))
        self._rne = np.zeros(nv)
        self._dof = arm.dof_ids
        self._ix = np.ix_(arm.dof_ids, arm.dof_ids)

    def _position(self, q: np.ndarray) -> None:
        d = self.data
        d.qpos[self.arm.qpos_ids] = q
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)

    def mass_gravity(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M(q) (n, n), g(q) (n,)) at joint angles ``q`` (copies)."""
        self._position(q)
        mujoco.mj_crb(self.model, self.data)
        mujoco.mj_fullM(self.model, self.data, self._full)
        return self._full[self._ix].copy(), self._bias(None)

    def _bias(self, qd: np.ndarray | None) -> np.ndarray:
        d = self.data
        d.qvel[:] = 0.0
        if qd is not None:
            d.qvel[self._dof] = qd
        mujoco.mj_comVel(self.model, d)
        mujoco.mj_rne(self.model, d, 0, self._rne)
        return self._rne[self._dof].copy()

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """N(q, qdot) = ``qfrc_bias`` (gravity, Coriolis, centrifugal), (n,)."""
        self._position(q)
        return self._bias(np.asarray(qd, dtype=float))

    def coriolis(self, q: np.ndarray) -> np.ndarray:
        """C(q) (n, n, n), symmetric in its last two indices: N_i = g_i + qd^T C_i qd."""
        n = self.arm.n
        self._position(q)
        g = self._bias(None)
        unit = np.eye(n)
        single = [self._bias(unit[j]) - g for j in range(n)]
        out = np.zeros((n, n, n))
        for j in range(n):
            out[:, j, j] = single[j]
            for k in range(j + 1, n):
                both = self._bias(unit[j] + unit[k]) - g
                out[:, j, k] = out[:, k, j] = 0.5 * (both - single[j] - single[k])
        return out


def sampling_range(arm: Arm) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the states the constants are estimated over: each joint's range, one
    turn for a hinge without one.

    Raises:
        ModelError: a slide joint has no range (its terms have no finite bound).
    """
    lo = arm.joint_limits_rad[:, 0].copy()
    hi = arm.joint_limits_rad[:, 1].copy()
    hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
    for k, name in enumerate(arm.joint_names):
        if np.isfinite(lo[k]) and np.isfinite(hi[k]):
            continue
        if int(arm.model.jnt_type[arm.model.joint(name).id]) != hinge:
            raise ModelError(
                f"slide joint {name!r} has no range: expected a range (the model terms "
                "of a slide are bounded only over a bounded travel)"
            )
        lo[k], hi[k] = -np.pi, np.pi
    return lo, hi


@dataclass(frozen=True)
class ModelBounds:
    """Constants bounding M, g and C of one arm over its joint range (module docstring).

    Attributes:
        lipschitz_mass_nms2: (n, n, n), LM[i, j, k] >= sup |dM_ij / dq_k|, kg m^2 / rad.
        lipschitz_gravity_nm: (n, n), Lg[i, k] >= sup |dg_i / dq_k|, N m / rad.
        coriolis_nms2: (n, n, n), Cbar[i, j, k] >= sup |C_ijk|, N m s^2 / rad^2.
        inverse_mass: (n, n), Minv[i, j] >= sup |(M^-1)_ij|, 1 / (kg m^2).
        samples, safety, seed: how they were estimated.
    """

    lipschitz_mass_nms2: np.ndarray
    lipschitz_gravity_nm: np.ndarray
    coriolis_nms2: np.ndarray
    inverse_mass: np.ndarray
    samples: int
    safety: float
    seed: int

    @classmethod
    def estimate(
        cls,
        arm: Arm,
        *,
        samples: int = SAMPLES,
        safety: float = SAFETY,
        seed: int = 0,
        evaluator: TermEvaluator | None = None,
    ) -> ModelBounds:
        """Estimate the constants of ``arm`` from ``samples`` seeded uniform states."""
        if int(samples) != samples or samples < 1:
            raise ModelError(f"samples={samples!r}: expected a positive integer")
        if not (np.isfinite(safety) and safety >= 1.0):
            raise ModelError(f"safety={safety!r}: expected a factor >= 1")
        terms = evaluator if evaluator is not None else TermEvaluator(arm)
        lo, hi = sampling_range(arm)
        n = arm.n
        rng = np.random.default_rng(seed)
        lm = np.zeros((n, n, n))
        lg = np.zeros((n, n))
        cbar = np.zeros((n, n, n))
        minv = np.zeros((n, n))
        h = FD_STEP_RAD
        for _ in range(int(samples)):
            q = rng.uniform(lo, hi)
            for k in range(n):
                up, down = q.copy(), q.copy()
                up[k] += h
                down[k] -= h
                m_up, g_up = terms.mass_gravity(up)
                m_down, g_down = terms.mass_gravity(down)
                np.maximum(lm[:, :, k], np.abs(m_up - m_down) / (2 * h), out=lm[:, :, k])
                np.maximum(lg[:, k], np.abs(g_up - g_down) / (2 * h), out=lg[:, k])
            np.maximum(cbar, np.abs(terms.coriolis(q)), out=cbar)
            mass, _ = terms.mass_gravity(q)
            np.maximum(minv, np.abs(np.linalg.inv(mass)), out=minv)
        return cls(
            lipschitz_mass_nms2=safety * lm,
            lipschitz_gravity_nm=safety * lg,
            coriolis_nms2=safety * cbar,
            inverse_mass=safety * minv,
            samples=int(samples),
            safety=float(safety),
            seed=int(seed),
        )

    def mass_bound(self, mass_at_centre: np.ndarray, half_width: np.ndarray) -> np.ndarray:
        """(n, n) bound of |M_ij(q)| over the box of ``half_width`` (n,) around the centre
        where M = ``mass_at_centre``."""
        return np.abs(mass_at_centre) + self.lipschitz_mass_nms2 @ half_width

    def gravity_bound(self, gravity_at_centre: np.ndarray, half_width: np.ndarray) -> np.ndarray:
        """(n,) bound of |g_i(q)| over the box of ``half_width`` (n,) around the centre."""
        return np.abs(gravity_at_centre) + self.lipschitz_gravity_nm @ half_width

    def coriolis_bound(self, speed: np.ndarray) -> np.ndarray:
        """(n,) bound of |qd^T C_i(q) qd| over any q and |qd_j| <= ``speed_j``."""
        return np.einsum("ijk,j,k->i", self.coriolis_nms2, speed, speed)


_CACHE: dict[int, tuple[Arm, ModelBounds]] = {}
_CACHE_SIZE = 8


def cached_bounds(arm: Arm, terms: TermEvaluator | None = None) -> ModelBounds:
    """:meth:`ModelBounds.estimate` of ``arm`` with the defaults, estimated once per arm
    object in this process (the arm is kept alive with its entry, so its id is unique)."""
    key = id(arm)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is arm:
        return hit[1]
    bounds = ModelBounds.estimate(arm, evaluator=terms)
    if len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (arm, bounds)
    return bounds
