"""Torque limits as MuJoCo applies them, and the limit a run gives on top of them.

MuJoCo bounds the torque a joint actuator applies in three places, each in force only
when its ``*limited`` flag is on:

* ``ctrlrange`` of the actuator: the control is clamped, so a motor's torque is at most
  ``|gear| * gain * ctrlrange`` (a servo's ctrlrange is a position range, not a torque
  limit, and is not read as one);
* ``forcerange`` of the actuator: its force is clamped (``actuator_force``), and the
  joint sees ``|gear|`` times it;
* ``actuatorfrcrange`` of the joint: the total actuator force on the joint
  (``qfrc_actuator``) is clamped, after the two above. ``actuator_force`` does not show
  this clamp: with forcerange 100 and actuatorfrcrange 87, ``actuator_force`` reads 100
  and the joint gets 87.

The tightest applies. refgov reads all three (:func:`stated_limits`), folds the result
into the torque motor's ``ctrlrange`` and switches the other two off
(:func:`fold_limits`), so that the one clamp MuJoCo applies is the limit refgov's
governor and metrics use. ``Arm.torque_limits_nm`` is that limit; the plant reports
``qfrc_actuator`` as the applied torque (what MuJoCo applied to the joint).

A model may state no limit for a joint (MuJoCo Menagerie's iiwa 14 drives position
servos with neither forcerange nor actuatorfrcrange). Such a joint has the limit +inf
until a run gives one (``RunConfig.torque_limit_nm``, ``refgov run --torque-limit``),
which may also tighten a model's limit but never loosen it (:func:`given_limits`); a run
on a joint still without a limit is refused (:func:`require_limits`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from refgov.errors import ConfigError, ModelError

GIVEN = "torque_limit_nm"
"""The source of a limit given by the run (``--torque-limit``)."""

NONE = "none"
"""The source of a joint without a torque limit."""

_FIXED = int(mujoco.mjtGain.mjGAIN_FIXED)
_NO_BIAS = int(mujoco.mjtBias.mjBIAS_NONE)
_NO_DYN = int(mujoco.mjtDyn.mjDYN_NONE)


@dataclass(frozen=True)
class StatedLimit:
    """One joint's torque limit as the model states it.

    Attributes:
        nm: the symmetric limit on the joint torque, N m (+inf when none is stated).
        source: which MuJoCo attribute gives it: ``"actuatorfrcrange"``,
            ``"forcerange"``, ``"ctrlrange"`` or :data:`NONE`.
    """

    nm: float
    source: str


def _motor_like(model: mujoco.MjModel, a: int) -> bool:
    return (
        int(model.actuator_gaintype[a]) == _FIXED
        and int(model.actuator_biastype[a]) == _NO_BIAS
        and int(model.actuator_dyntype[a]) == _NO_DYN
    )


def stated_limit(model: mujoco.MjModel, a: int) -> StatedLimit:
    """The tightest torque limit MuJoCo enforces on the joint actuator ``a`` drives.

    Raises:
        ModelError: a stated range is not symmetric about 0 (or not positive), naming
            the actuator or joint and the range.
    """
    name = model.actuator(a).name or f"#{a}"
    joint = int(model.actuator_trnid[a, 0])
    gear = abs(float(model.actuator_gear[a, 0]))
    ranges: list[tuple[str, str, np.ndarray]] = []
    if model.jnt_actfrclimited[joint]:
        jname = model.joint(joint).name or f"#{joint}"
        ranges.append(("actuatorfrcrange", f"joint {jname!r}", model.jnt_actfrcrange[joint]))
    if model.actuator_forcelimited[a]:
        ranges.append(("forcerange", f"actuator {name!r}", gear * model.actuator_forcerange[a]))
    if model.actuator_ctrllimited[a] and _motor_like(model, a):
        gain = float(model.actuator_gainprm[a, 0])
        torque = np.sort(gear * gain * model.actuator_ctrlrange[a])
        ranges.append(("ctrlrange", f"actuator {name!r}", torque))
    best = StatedLimit(np.inf, NONE)
    for source, owner, (lo, hi) in ranges:
        if not (hi > 0 and np.isclose(-lo, hi, rtol=1e-9, atol=0.0)):
            raise ModelError(
                f"{owner} {source} gives the joint torque range [{lo:g}, {hi:g}] N m: "
                "expected a range symmetric about 0, -L L with L > 0"
            )
        if hi < best.nm:
            best = StatedLimit(float(hi), source)
    return best


def stated_limits(model: mujoco.MjModel, actuators: Sequence[int]) -> list[StatedLimit]:
    """:func:`stated_limit` of each actuator, in the given order."""
    return [stated_limit(model, int(a)) for a in actuators]


def fold_limits(model: mujoco.MjModel, actuators: np.ndarray, limits_nm: np.ndarray) -> None:
    """Make each motor's ``ctrlrange`` the only torque clamp, in place.

    The actuators must be unit-gain torque motors. A finite limit L becomes
    ``ctrlrange = -L/|gear| L/|gear|`` (``ctrllimited`` on); an infinite one switches
    ``ctrllimited`` off. ``forcelimited`` and the joint's ``actuatorfrclimited`` are
    switched off: the limit they stated is in ``limits_nm`` already.
    """
    for a, limit in zip(actuators, limits_nm, strict=True):
        a = int(a)
        gear = abs(float(model.actuator_gear[a, 0]))
        joint = int(model.actuator_trnid[a, 0])
        if np.isfinite(limit):
            model.actuator_ctrlrange[a] = [-limit / gear, limit / gear]
            model.actuator_ctrllimited[a] = 1
        else:
            model.actuator_ctrllimited[a] = 0
        model.actuator_forcelimited[a] = 0
        model.jnt_actfrclimited[joint] = 0


def check_given(values: object) -> tuple[float, ...] | None:
    """A run's torque limit as a tuple of positive finite N m values (None: none given).

    Raises:
        ConfigError: not a sequence of positive finite numbers.
    """
    if values is None:
        return None
    try:
        out = tuple(float(v) for v in values)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ConfigError(
            f"torque_limit_nm={values!r}: expected one limit in N m for all joints or one per joint"
        ) from None
    if not out or not all(np.isfinite(v) and v > 0 for v in out):
        raise ConfigError(f"torque_limit_nm={values!r}: expected positive finite limits in N m")
    return out


def given_limits(
    model_nm: np.ndarray,
    model_sources: Sequence[str],
    given: Sequence[float],
    joint_names: Sequence[str],
) -> np.ndarray:
    """The limits a run uses when it gives ``given`` (one value, or one per joint).

    Raises:
        ConfigError: the wrong count, or a value looser than the model's own limit on
            that joint (naming the joint, the given and the model's value).
    """
    n = len(joint_names)
    values = np.asarray(given, dtype=float)
    if values.size == 1:
        values = np.full(n, float(values[0]))
    if values.shape != (n,):
        raise ConfigError(
            f"--torque-limit {_show(given)}: {values.size} values, expected one limit in N m "
            f"for all joints or {n} (one per joint: {', '.join(joint_names)})"
        )
    for name, value, limit, source in zip(
        joint_names, values, model_nm, model_sources, strict=True
    ):
        if value > limit:
            raise ConfigError(
                f"--torque-limit {value:g} N m on joint {name!r} is looser than the model's "
                f"{limit:g} N m ({source}): expected at most {limit:g} N m"
            )
    return values


def require_limits(joint_names: Sequence[str], limits_nm: np.ndarray, where: str) -> None:
    """Refuse a run on joints without a torque limit.

    Raises:
        ConfigError: naming the joints and how to give them a limit.
    """
    missing = [n for n, v in zip(joint_names, limits_nm, strict=True) if not np.isfinite(v)]
    if missing:
        raise ConfigError(
            f"joints {missing} of {where} have no torque limit (no forcerange, "
            "actuatorfrcrange or motor ctrlrange): expected --torque-limit L in N m "
            "(one value for all joints or one per joint; RunConfig.torque_limit_nm)"
        )


def _show(values: Sequence[float]) -> str:
    return ",".join(f"{float(v):g}" for v in values)
