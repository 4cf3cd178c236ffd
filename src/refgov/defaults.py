"""An arm's defaults: the settings a run takes when the user gives none.

A :class:`refgov.config.RunConfig` field left at ``None`` (``target_rad``,
``initial_rad``, ``kp``, ``kd``, ``psi``, ``lam``) means "the arm's default", resolved by
:func:`resolve` against the compiled arm, in this order:

1. the value given (one number is used for every joint);
2. the model's own ``<custom><numeric name="refgov_kp" data="..."/></custom>`` (likewise
   ``refgov_kd``, ``refgov_psi``, ``refgov_lam``, ``refgov_target``, ``refgov_initial``:
   one value for all joints or one per joint); the paper's arm carries the paper's values
   this way;
3. the generic rule:

   * initial pose: the keyframe named by ``keyframe``; else the model's keyframe
     ``"home"`` (MuJoCo Menagerie's convention); else ``qpos0``;
   * target: each joint :data:`DEFAULT_MOVE_RAD` up from the initial pose, or down where
     that would pass its upper limit (less the governor's 1 mrad margin), clipped to the
     range;
   * PD gains from a bandwidth: the PD is computed-torque, so with an exact model each
     joint's error obeys e'' + Kd e' + Kp e = 0 whatever the arm. Kp = wn^2 and
     Kd = 2 zeta wn, with wn = :data:`DEFAULT_BANDWIDTH_RAD_S` and zeta =
     :data:`DEFAULT_DAMPING_RATIO` (critically damped), give every joint of any arm the
     same closed loop: Kp = 100 1/s^2, Kd = 20 1/s;
   * governor weights psi = :data:`DEFAULT_PSI`, lambda = :data:`DEFAULT_LAM` per joint.

The default model's defaults are the paper's (:data:`PAPER_DEFAULTS`); a ``RunConfig`` on
it has them filled in at construction, so ``RunConfig().kp == (450.0, 60.0)``.
"""

from __future__ import annotations

from dataclasses import Field, replace
from typing import Any, ClassVar, Protocol, TypeVar

import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError, ModelError
from refgov.speed_limits import velocity_limits


class Resolvable(Protocol):
    """What :func:`resolve` reads of a run's configuration (a frozen RunConfig dataclass:
    read-only fields)."""

    __dataclass_fields__: ClassVar[dict[str, Field[Any]]]

    @property
    def initial_rad(self) -> tuple[float, ...] | None: ...
    @property
    def target_rad(self) -> tuple[float, ...] | None: ...
    @property
    def kp(self) -> tuple[float, ...] | None: ...
    @property
    def kd(self) -> tuple[float, ...] | None: ...
    @property
    def psi(self) -> tuple[float, ...] | None: ...
    @property
    def lam(self) -> tuple[float, ...] | None: ...
    @property
    def keyframe(self) -> str | None: ...


C = TypeVar("C", bound=Resolvable)

PAPER_TARGET_RAD = (1.0, 1.0)
PAPER_INITIAL_RAD = (0.0, 0.0)
PAPER_DEFAULTS: dict[str, tuple[float, ...]] = {
    "target_rad": PAPER_TARGET_RAD,
    "initial_rad": PAPER_INITIAL_RAD,
    "kp": (450.0, 60.0),
    "kd": (10.0, 0.7),
    "psi": (18.0, 3.0),
    "lam": (0.003, 0.01),
}
"""The paper's case (Sec. 5): step to [1, 1] rad from rest at 0, Kp = diag(450, 60),
Kd = diag(10, 0.7), psi = diag(18, 3), lambda = diag(0.003, 0.01). The paper's arm
(``models/two_link_arm.xml``) carries the same values as custom numerics."""

VECTOR_FIELDS = ("target_rad", "initial_rad", "kp", "kd", "psi", "lam")
"""The RunConfig fields whose ``None`` means "the arm's default"."""

NUMERIC = {
    "target_rad": "refgov_target",
    "initial_rad": "refgov_initial",
    "kp": "refgov_kp",
    "kd": "refgov_kd",
    "psi": "refgov_psi",
    "lam": "refgov_lam",
}
"""The model's custom numeric that carries each field's default."""

DEFAULT_BANDWIDTH_RAD_S = 10.0
"""wn of the generic PD gains (Kp = wn^2), rad/s."""

DEFAULT_DAMPING_RATIO = 1.0
"""zeta of the generic PD gains (Kd = 2 zeta wn): critically damped."""

DEFAULT_PSI = 10.0
"""Generic tracking weight per joint and sample, 1/rad^2."""

DEFAULT_LAM = 1.0
"""Generic increment weight per joint and move, 1/rad^2. The paper's psi/lambda ratio
(lambda = 0.01 here) overshoots more on the shipped 6- and 7-DOF arms and can pass a
torque limit; lambda = 1 keeps them inside at a slightly later settling (see M-080)."""

DEFAULT_MOVE_RAD = 0.5
"""Generic default move of every joint from the initial pose, rad."""

HOME_KEYFRAME = "home"


def per_joint(name: str, values: tuple[float, ...], arm: Arm) -> tuple[float, ...]:
    """``values`` with one entry per joint: a single gain or weight is used for every joint
    (angles need one value per joint).

    Raises:
        ConfigError: neither one value nor one per joint.
    """
    if len(values) == arm.n:
        return tuple(values)
    if name in ("target_rad", "initial_rad"):
        label = name.removesuffix("_rad")
        raise ConfigError(
            f"{label} {list(values)} has {len(values)} angles: expected {arm.n} (one per joint "
            f"of {list(arm.joint_names)})"
        )
    if len(values) == 1:
        return tuple(values) * arm.n
    raise ConfigError(
        f"{name}={list(values)}: expected {arm.n} values for joints {list(arm.joint_names)} "
        "(or one value for all)"
    )


def numeric_default(arm: Arm, field: str) -> tuple[float, ...] | None:
    """The model's ``refgov_*`` custom numeric of ``field``, per joint; None without one.

    Raises:
        ModelError: the numeric has neither one value nor one per joint, or is not finite.
    """
    data = arm.numeric(NUMERIC[field])
    if data is None:
        return None
    if data.size not in (1, arm.n) or not np.all(np.isfinite(data)):
        raise ModelError(
            f"custom numeric {NUMERIC[field]!r} of {arm.path.name} = {data.tolist()}: expected "
            f"1 or {arm.n} finite values"
        )
    return per_joint(field, tuple(float(v) for v in data), arm)


def initial_pose(arm: Arm, keyframe: str | None = None) -> tuple[float, ...]:
    """The arm's default initial pose (see the module docstring), rad."""
    if keyframe is not None:
        return tuple(float(v) for v in arm.keyframe_q(keyframe))
    given = numeric_default(arm, "initial_rad")
    if given is not None:
        return given
    if HOME_KEYFRAME in arm.keyframe_names:
        return tuple(float(v) for v in arm.keyframe_q(HOME_KEYFRAME))
    return tuple(float(v) for v in arm.model.qpos0[arm.qpos_ids])


def default_move(arm: Arm, initial: np.ndarray) -> tuple[float, ...]:
    """Each joint :data:`DEFAULT_MOVE_RAD` up, or down where up would pass its upper limit
    less 1 mrad, clipped to the joint's range, rad."""
    lo, hi = arm.joint_limits_rad[:, 0], arm.joint_limits_rad[:, 1]
    up = initial + DEFAULT_MOVE_RAD
    target = np.where(up <= hi - 1e-3, up, initial - DEFAULT_MOVE_RAD)
    return tuple(float(v) for v in np.clip(target, lo + 1e-3, hi - 1e-3))


def generic(field: str, arm: Arm) -> tuple[float, ...]:
    """The generic rule's value of a gain or weight field, per joint."""
    wn, zeta = DEFAULT_BANDWIDTH_RAD_S, DEFAULT_DAMPING_RATIO
    value = {
        "kp": wn * wn,
        "kd": 2.0 * zeta * wn,
        "psi": DEFAULT_PSI,
        "lam": DEFAULT_LAM,
    }[field]
    return (value,) * arm.n


def resolve(config: C, arm: Arm) -> C:
    """``config`` (a :class:`refgov.config.RunConfig`) with every "arm's default" (None)
    filled in for ``arm``, and every per-joint vector given one value per joint.
    Resolving twice changes nothing.

    Raises:
        ConfigError: a vector has neither one value nor one per joint, the keyframe is
            unknown, or ``initial_rad`` and ``keyframe`` disagree.
        ModelError: a ``refgov_*`` custom numeric of the model has the wrong size.
    """
    values: dict[str, tuple[float, ...]] = {}
    initial = config.initial_rad
    if initial is None:
        initial = initial_pose(arm, config.keyframe)
    else:
        initial = per_joint("initial_rad", initial, arm)
        if config.keyframe is not None:
            key = arm.keyframe_q(config.keyframe)
            if not np.allclose(initial, key, rtol=0, atol=1e-12):
                raise ConfigError(
                    f"initial_rad={list(initial)} and keyframe {config.keyframe!r} "
                    f"({key.tolist()}) disagree: give one of them"
                )
    values["initial_rad"] = initial
    for name in ("target_rad", "kp", "kd", "psi", "lam"):
        given = getattr(config, name)
        if given is not None:
            values[name] = per_joint(name, given, arm)
            continue
        from_model = numeric_default(arm, name)
        if from_model is not None:
            values[name] = from_model
        elif name == "target_rad":
            values[name] = default_move(arm, np.asarray(initial))
        else:
            values[name] = generic(name, arm)
    if "velocity_limit_rad_s" in config.__dataclass_fields__:  # the run's, else the model's
        speed = velocity_limits(arm, getattr(config, "velocity_limit_rad_s", None))
        return replace(config, **values, velocity_limit_rad_s=speed)
    return replace(config, **values)
