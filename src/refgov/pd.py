"""The PD layer: the paper's computed-torque PD law, eq. (11).

    tau = M(q) (qdd_ref + Kp e + Kd edot) + N(q, qdot) + F(qdot),
    e = q_ref - q,  edot = qd_ref - qdot,
    F(qdot) = fd * qdot + fs * sign(qdot)

M is MuJoCo's joint-space inertia (``mj_fullM``, armature included), N is
``qfrc_bias`` (Coriolis/centrifugal, and gravity G(q) for arms where gravity acts), and
fd, fs are ``dof_damping`` and ``dof_frictionloss``. With an exact model the closed loop
is qdd = qdd_ref + Kp e + Kd edot, joint by joint, in continuous time (MuJoCo's Euler
integrates the joint damping implicitly, so one physics step differs from explicit Euler
of that law by h D / M of the velocity update; see M-020).

:func:`computed_torque` and :func:`friction_torque` are pure; :class:`PDLayer` evaluates
them on a live ``MjData`` and holds the reference between updates of the layer above.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError


class PDMode(StrEnum):
    """When the PD torque is computed.

    ``physics``: at every physics step (default). ``zoh``: once per reference update
    (every Ts) and held constant in between, one reading of the paper's "same sampling
    time"; with Kp = diag(450, 60), Kd = diag(10, 0.7) and Ts = 0.05 s that loop is
    unstable: its discrete eigenvalues lie outside the unit circle (see M-039 and
    ``src/refgov/governor/README.md``).
    """

    PHYSICS = "physics"
    ZOH = "zoh"


@dataclass(frozen=True)
class PDGains:
    """Diagonal PD gains: ``kp`` in 1/s^2, ``kd`` in 1/s (they multiply M)."""

    kp: np.ndarray
    kd: np.ndarray

    def __post_init__(self) -> None:
        kp = np.asarray(self.kp, dtype=float)
        kd = np.asarray(self.kd, dtype=float)
        if kp.ndim != 1 or kp.shape != kd.shape:
            raise ConfigError(
                f"PD gains kp={kp.tolist()} kd={kd.tolist()}: expected two vectors of one length"
            )
        if not (np.all(np.isfinite(kp)) and np.all(kp > 0)):
            raise ConfigError(f"kp={kp.tolist()}: expected positive finite gains")
        if not (np.all(np.isfinite(kd)) and np.all(kd >= 0)):
            raise ConfigError(f"kd={kd.tolist()}: expected non-negative finite gains")
        object.__setattr__(self, "kp", kp.copy())
        object.__setattr__(self, "kd", kd.copy())

    @classmethod
    def paper(cls) -> PDGains:
        """The paper's Kp = diag(450, 60), Kd = diag(10, 0.7) (Sec. 5.1)."""
        return cls(kp=np.array([450.0, 60.0]), kd=np.array([10.0, 0.7]))


COULOMB_DEADBAND_RAD_S = 0.01
"""|qdot| below which the PD's Coulomb compensation fs sign(qdot) is off, rad/s.

The paper writes sign(qdot). On MuJoCo's soft ``frictionloss`` a compensation that is
on at any velocity keeps pushing a resting joint in the direction of its last tiny
motion, so the arm creeps, past a joint limit that the governor holds (see M-026). A
velocity deadband, as any real drive has, removes the creep. 0 restores the paper's law
exactly (``RunConfig(extra={"coulomb_deadband_rad_s": 0})``).
"""


def coulomb_sign(qd: np.ndarray, deadband: float = 0.0) -> np.ndarray:
    """sign(qdot), zero inside |qdot| <= deadband."""
    s = np.sign(qd)
    if deadband > 0.0:
        s[np.abs(qd) <= deadband] = 0.0
    return s


def friction_torque(
    qd: np.ndarray, viscous: np.ndarray, coulomb: np.ndarray, deadband: float = 0.0
) -> np.ndarray:
    """F(qdot) = fd * qdot + fs * sign(qdot), N m (paper eq. 8); see :func:`coulomb_sign`."""
    return viscous * qd + coulomb * coulomb_sign(qd, deadband)


def computed_torque(
    mass: np.ndarray,
    bias: np.ndarray,
    friction: np.ndarray,
    e: np.ndarray,
    edot: np.ndarray,
    qdd_ref: np.ndarray,
    gains: PDGains,
) -> np.ndarray:
    """tau = M (qdd_ref + Kp e + Kd edot) + N + F, N m (paper eq. 11)."""
    return mass @ (qdd_ref + gains.kp * e + gains.kd * edot) + bias + friction


@dataclass
class PDLayer:
    """The PD law bound to an arm, holding its reference between updates.

    The reference (``q_ref`` rad, ``qd_ref`` rad/s, ``qdd_ref`` rad/s^2) is set by the
    layer above (a reference trajectory or the governor) every Ts and held until the next
    update. :meth:`torque` evaluates the law on an ``MjData`` whose position and velocity
    stages are computed (as they are inside MuJoCo's control callback).
    """

    arm: Arm
    gains: PDGains
    mode: PDMode = PDMode.PHYSICS
    coulomb_deadband: float = COULOMB_DEADBAND_RAD_S
    q_ref: np.ndarray = field(init=False)
    qd_ref: np.ndarray = field(init=False)
    qdd_ref: np.ndarray = field(init=False)
    last_torque: np.ndarray = field(init=False)
    _mass: np.ndarray = field(init=False, repr=False)
    _hold_due: bool = field(init=False, repr=False)
    _contiguous: bool = field(init=False, repr=False)
    _c0: np.ndarray = field(init=False, repr=False)
    _fd: np.ndarray = field(init=False, repr=False)
    _fs: np.ndarray = field(init=False, repr=False)
    _friction_consts: list[tuple[float, float]] = field(init=False, repr=False)
    _pd_consts: list[tuple[float, float, float]] = field(init=False, repr=False)
    _vec: np.ndarray = field(init=False, repr=False)
    _views: tuple[Any, ...] | None = field(init=False, default=None, repr=False)
    _res: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.arm.n
        if self.gains.kp.size != n:
            raise ConfigError(
                f"PD gains have {self.gains.kp.size} entries but the arm has {n} joints "
                f"{list(self.arm.joint_names)}"
            )
        self.mode = PDMode(self.mode)
        self.q_ref = np.zeros(n)
        self.qd_ref = np.zeros(n)
        self.qdd_ref = np.zeros(n)
        self.last_torque = np.zeros(n)
        self._mass = np.zeros((self.arm.model.nv, self.arm.model.nv))
        self._hold_due = True
        self._c0 = np.zeros(n)
        # F(qdot) constants of the controller's model (the arm's nominal model)
        self._fd = self.arm.viscous_nms.copy()
        self._fs = self.arm.coulomb_nm.copy()
        self._friction_consts = list(zip(self._fd.tolist(), self._fs.tolist(), strict=True))
        self._pd_consts = list(
            zip(self._c0.tolist(), self.gains.kp.tolist(), self.gains.kd.tolist(), strict=True)
        )
        self._vec = np.zeros(self.arm.model.nv)
        self._res = np.zeros(self.arm.model.nv)
        nv = self.arm.model.nv
        self._contiguous = bool(
            np.array_equal(self.arm.dof_ids, np.arange(nv))
            and np.array_equal(self.arm.qpos_ids, np.arange(nv))
        )

    def set_reference(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        """Update the held reference (copies the arrays)."""
        self.q_ref = np.array(q, dtype=float)
        self.qd_ref = np.array(qd, dtype=float)
        self.qdd_ref = np.array(qdd, dtype=float)
        # accel = qdd_ref + Kp (q_ref - q) + Kd (qd_ref - qd) = c0 - Kp q - Kd qd
        self._c0 = self.qdd_ref + self.gains.kp * self.q_ref + self.gains.kd * self.qd_ref
        self._pd_consts = list(
            zip(self._c0.tolist(), self.gains.kp.tolist(), self.gains.kd.tolist(), strict=True)
        )
        self._hold_due = True

    def torque(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """The commanded joint torque at the current state of ``data``, N m, ``(n,)``."""
        if self.mode is PDMode.ZOH and not self._hold_due:
            return self.last_torque
        gains = self.gains
        if self._contiguous:  # the common case: every DoF is an actuated joint, in order
            # Python floats for the element-wise part: a handful of joints costs less
            # this way than a dozen numpy calls (this runs at every physics step).
            views = self._views
            if views is None or views[0] is not data:
                views = self._views = (data, data.qpos, data.qvel, data.qfrc_bias)
            q = views[1].tolist()
            qd = views[2].tolist()
            vec = self._vec
            for i, (c, kp, kd) in enumerate(self._pd_consts):
                vec[i] = c - kp * q[i] - kd * qd[i]
            res = self._res
            mujoco.mj_mulM(model, data, res, vec)  # M(q) accel, without forming M
            bias = views[3].tolist()
            band = self.coulomb_deadband
            out = []
            for i, (fd, fs) in enumerate(self._friction_consts):
                v = qd[i]
                coulomb = (fs if v > 0 else -fs) if abs(v) > band else 0.0
                out.append(float(res[i]) + bias[i] + fd * v + coulomb)
            tau = np.array(out)
        else:
            mujoco.mj_fullM(model, data, self._mass)
            dof = self.arm.dof_ids
            q, qd = data.qpos[self.arm.qpos_ids], data.qvel[dof]
            tau = computed_torque(
                self._mass[np.ix_(dof, dof)],
                data.qfrc_bias[dof],
                friction_torque(qd, self._fd, self._fs, self.coulomb_deadband),
                self.q_ref - q,
                self.qd_ref - qd,
                self.qdd_ref,
                gains,
            )
        self.last_torque = tau
        self._hold_due = False
        return tau
