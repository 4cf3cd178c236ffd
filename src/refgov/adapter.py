"""Menagerie-style arms, turned into torque-driven arms in memory (``mujoco.MjSpec``).

refgov's PD layer commands joint torque, so every arm joint must be driven by a torque
motor: ``tau = gear * ctrl``, saturated by ``ctrlrange``. Models in the style of MuJoCo
Menagerie drive their joints with ``position`` or ``general`` *servos* instead
(``biastype="affine"``: the actuator is its own PD loop) and state the torque limit as
the actuator's ``forcerange`` or the joint's ``actuatorfrcrange`` (or not at all).
:func:`torque_driven` recompiles such a model from its file with each
joint actuator replaced by a motor:

* a servo (any bias, gain type other than fixed, or activation dynamics) becomes a unit-gain
  motor; its ctrlrange is a position range, not a torque limit, and is not kept;
* a motor-like actuator (fixed gain, no bias, no dynamics) whose limit is stated as
  ``forcerange``, or whose gain is not 1, becomes a unit-gain motor;
* an actuator's own ``damping`` and ``armature`` (MuJoCo 4) move onto its joint, scaled
  by gear^2 (the same passive force and inertia), so that the PD layer, which reads
  ``dof_damping`` and M(q), sees them.

Each converted motor's ctrlrange is the tightest torque limit the original model states
for its joint (:func:`refgov.limits.stated_limit`: forcerange, the joint's
actuatorfrcrange, a motor's ctrlrange), none if it states none; ``forcelimited`` is off.
:func:`refgov.arm.load_arm` then folds every limit into ctrlrange
(:func:`refgov.limits.fold_limits`). Keyframe ``ctrl`` values (a servo's set-points) are
zeroed, as they mean nothing to a motor. Every conversion is
reported as a note (:attr:`refgov.arm.Arm.notes`); the command line prints them.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from refgov.errors import ModelError
from refgov.limits import stated_limit

_FIXED = int(mujoco.mjtGain.mjGAIN_FIXED)
_NO_BIAS = int(mujoco.mjtBias.mjBIAS_NONE)
_NO_DYN = int(mujoco.mjtDyn.mjDYN_NONE)
_JOINT = int(mujoco.mjtTrn.mjTRN_JOINT)


def _name(model: mujoco.MjModel, a: int) -> str:
    return model.actuator(a).name or f"#{a}"


def is_servo(model: mujoco.MjModel, a: int) -> bool:
    """Whether actuator ``a`` is a servo (its force depends on the state or has dynamics)."""
    return not (
        int(model.actuator_gaintype[a]) == _FIXED
        and int(model.actuator_biastype[a]) == _NO_BIAS
        and int(model.actuator_dyntype[a]) == _NO_DYN
    )


def is_torque_motor(model: mujoco.MjModel, a: int) -> bool:
    """Whether actuator ``a`` is what refgov drives: torque = gear * ctrl, limited by
    ctrlrange alone, with no damping, armature or delay of its own."""
    gain = model.actuator_gainprm[a]
    return bool(
        not is_servo(model, a)
        and gain[0] == 1.0
        and not np.any(gain[1:])
        and not model.actuator_forcelimited[a]
        and not np.any(model.actuator_damping[a])
        and not np.any(model.actuator_armature[a])
        and not np.any(model.actuator_dampingpoly[a])
    )


def joint_actuators(model: mujoco.MjModel) -> list[int]:
    """The actuators whose transmission is a joint."""
    return [a for a in range(model.nu) if int(model.actuator_trntype[a]) == _JOINT]


def needs_conversion(model: mujoco.MjModel) -> bool:
    """Whether some joint actuator is not yet a plain torque motor."""
    return any(not is_torque_motor(model, a) for a in joint_actuators(model))


def _check_convertible(model: mujoco.MjModel, a: int) -> None:
    name = _name(model, a)
    if np.any(model.actuator_dampingpoly[a]):
        raise ModelError(
            f"actuator {name!r} has a nonlinear damping polynomial: expected linear damping"
        )
    if model.actuator_delay[a] > 0:
        raise ModelError(
            f"actuator {name!r} has a delay of {float(model.actuator_delay[a])} s: refgov's "
            "PD layer applies its torque without delay"
        )


def torque_driven(path: Path, model: mujoco.MjModel) -> tuple[mujoco.MjModel, list[str]]:
    """Recompile the MJCF at ``path`` (already compiled as ``model``) with every joint
    actuator a torque motor; returns the new model and one note per kind of change.

    Raises:
        ModelError: an asymmetric torque limit, a delayed actuator, or a spec that does
            not compile.
    """
    todo = [a for a in joint_actuators(model) if not is_torque_motor(model, a)]
    if not todo:
        return model, []
    for a in todo:
        _check_convertible(model, a)
    limits = {a: stated_limit(model, a) for a in todo}
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise ModelError(f"model {path} cannot be read as an MjSpec: {exc}") from exc
    servos: list[str] = []
    motors: list[str] = []
    folded: list[str] = []
    for a in todo:
        act = spec.actuators[a]
        gear = float(model.actuator_gear[a, 0])
        name = _name(model, a)
        joint_name = model.joint(int(model.actuator_trnid[a, 0])).name
        damping = float(model.actuator_damping[a])
        armature = float(model.actuator_armature[a])
        if damping or armature:
            joint = spec.joint(joint_name)
            joint.damping[0] += gear * gear * damping
            joint.armature += gear * gear * armature
            folded.append(f"{name} (damping {damping:g}, armature {armature:g})")
        act.damping = np.zeros_like(np.asarray(act.damping))
        act.armature = 0.0
        limit = limits[a]
        label = (
            f"{name} +-{limit.nm:g} N m ({limit.source})"
            if np.isfinite(limit.nm)
            else f"{name} no torque limit"
        )
        (servos if is_servo(model, a) else motors).append(label)
        act.dyntype = mujoco.mjtDyn.mjDYN_NONE
        act.dynprm = np.zeros(len(act.dynprm))
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        gain = np.zeros(len(act.gainprm))
        gain[0] = 1.0
        act.gainprm = gain
        act.biastype = mujoco.mjtBias.mjBIAS_NONE
        act.biasprm = np.zeros(len(act.biasprm))
        act.actearly = False
        act.actdim = -1
        if np.isfinite(limit.nm):
            act.ctrlrange = [-limit.nm / abs(gear), limit.nm / abs(gear)]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        else:
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    dynamics_removed = any(int(model.actuator_dyntype[a]) != _NO_DYN for a in todo)
    for key in spec.keys:
        if len(key.ctrl):
            key.ctrl = np.zeros(len(key.ctrl))
        if dynamics_removed and len(key.act):
            key.act = np.zeros(0)  # the activations went with the servo dynamics
    try:
        converted = spec.compile()
    except Exception as exc:
        raise ModelError(f"model {path} does not compile after conversion: {exc}") from exc
    notes = []
    if servos:
        notes.append(
            "servo actuators replaced by torque motors (the torque limit and the model's "
            "attribute that states it): " + ", ".join(servos)
        )
    if motors:
        notes.append(
            "motor actuators normalised (unit gain, the torque limit as ctrlrange): "
            + ", ".join(motors)
        )
    if folded:
        notes.append(
            "actuator damping/armature moved onto their joints (times gear^2): " + ", ".join(folded)
        )
    return converted, notes
