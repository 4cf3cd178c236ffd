"""The arm: an MJCF model and the facts refgov reads from it.

The model file is the single source of the physical parameters. This module compiles it
and exposes, looked up by name, what the other layers need: joint names, DoF and
actuator indices, joint limits (``jnt_range``), torque limits (every limit MuJoCo
enforces: the actuator's ``ctrlrange`` and ``forcerange``, the joint's
``actuatorfrcrange``, the tightest folded into the motor's ctrlrange, :mod:`refgov.limits`),
and the viscous/Coulomb friction constants (``dof_damping``, ``dof_frictionloss``).

Nothing here assumes two joints: any MJCF arm whose actuated joints are hinges or slides,
each driven by exactly one joint actuator, can be loaded. Torque ``motor`` actuators are
used as they are; ``position``/``general`` servos are replaced by torque motors in memory
(:mod:`refgov.adapter`), and the change is reported in :attr:`Arm.notes`. A joint without
actuator is simulated as *passive* when its body tree holds no actuated joint and cannot
touch the arm (a target marker, say); one that moves with the arm is refused. A joint
without a range (``limited="false"`` and no ``range``) has the limits -inf, +inf: no
joint rows, no joint violation. A joint whose model states no torque limit has the
limit +inf; a run refuses it unless it gives one (``RunConfig.torque_limit_nm``,
:func:`limited_arm`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np

from refgov.adapter import is_torque_motor, joint_actuators, torque_driven
from refgov.errors import ConfigError, ModelError
from refgov.limits import (
    GIVEN,
    NONE,
    StatedLimit,
    fold_limits,
    given_limits,
    stated_limit,
)

_PACKAGE_MODELS = Path(__file__).resolve().parent / "models"
_REPO_MODELS = Path(__file__).resolve().parents[2] / "models"

DEFAULT_MODEL = "two_link_arm.xml"


def shipped_models() -> list[Path]:
    """The MJCF files that ship with refgov (``models/*.xml``), sorted by name."""
    for folder in (_PACKAGE_MODELS, _REPO_MODELS):
        if folder.is_dir():
            return sorted(folder.glob("*.xml"))
    return []


def model_path(name: str | Path = DEFAULT_MODEL) -> Path:
    """Resolve a model file: an existing path, or a shipped model's file name (the
    ``.xml`` may be left out: ``panda``)."""
    candidate = Path(name)
    if candidate.is_file():
        return candidate.resolve()
    if candidate.parent == Path("."):  # a bare file name: look in the packaged models
        names = [candidate.name] if candidate.suffix else [candidate.name, f"{candidate.name}.xml"]
        for folder in (_PACKAGE_MODELS, _REPO_MODELS):
            for file_name in names:
                path = folder / file_name
                if path.is_file():
                    return path
    raise ModelError(
        f"model {str(name)!r} not found: expected an MJCF file path or a file name in "
        f"{_REPO_MODELS}"
    )


@dataclass(frozen=True)
class Arm:
    """A compiled arm model and its named joints and actuators.

    Attributes:
        path: the MJCF file.
        model: the compiled ``MjModel`` (treat as read-only; the plant copies it).
        joint_names: actuated joints, in model order.
        dof_ids: the DoF index of each joint (into ``qpos``/``qvel`` for hinges/slides).
        qpos_ids: the ``qpos`` address of each joint.
        actuator_ids: the motor driving each joint.
        gear: the motor gear of each joint (torque = gear * ctrl).
        joint_limits_rad: ``(n, 2)`` array of [lo, hi] from ``jnt_range``.
        joint_limits_enforced: whether MuJoCo enforces each limit (``jnt_limited``).
        torque_limits_nm: ``(n,)`` symmetric joint torque limit in force, N m: the motor's
            ``ctrlrange`` times gear, into which every limit the model states was folded
            (+inf where none is stated and none was given).
        viscous_nms: ``(n,)`` viscous friction coefficient fd, N m s (``dof_damping``).
        coulomb_nm: ``(n,)`` Coulomb friction level fs, N m (``dof_frictionloss``).
        timestep_s: the physics step.
        notes: what was changed on loading (servos replaced by motors, passive joints),
            one line each, for the caller to show (the CLI prints them on stderr).
        passive_joint_names: joints without actuator, simulated but not controlled.
        stated_torque_limits: each joint's torque limit as the model file states it (the
            tightest of forcerange, actuatorfrcrange and a motor's ctrlrange), with its
            source; a run may tighten it (:func:`limited_arm`), never loosen it.
        torque_limit_sources: where each joint's ``torque_limits_nm`` comes from: a
            model attribute (``"actuatorfrcrange"``, ``"forcerange"``, ``"ctrlrange"``),
            ``"torque_limit_nm"`` (given by the run) or ``"none"``.

    ``joint_limits_rad`` holds the declared ``range`` of each joint, enforced by MuJoCo or
    not (``joint_limits_enforced``); a joint without a range has -inf, +inf there.
    """

    path: Path
    model: mujoco.MjModel
    joint_names: tuple[str, ...]
    dof_ids: np.ndarray
    qpos_ids: np.ndarray
    actuator_ids: np.ndarray
    gear: np.ndarray
    joint_limits_rad: np.ndarray
    joint_limits_enforced: np.ndarray
    torque_limits_nm: np.ndarray
    viscous_nms: np.ndarray
    coulomb_nm: np.ndarray
    timestep_s: float
    notes: tuple[str, ...] = ()
    passive_joint_names: tuple[str, ...] = ()
    stated_torque_limits: tuple[StatedLimit, ...] = ()
    torque_limit_sources: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def name(self) -> str:
        """The model's name (``<mujoco model=...>``), else the file's stem."""
        return self.model.names[: self.model.names.index(b"\0")].decode() or self.path.stem

    @property
    def has_joint_limits(self) -> np.ndarray:
        """``(n,)`` whether each joint has a declared range (finite limits)."""
        return np.isfinite(self.joint_limits_rad).all(axis=1)

    @property
    def keyframe_names(self) -> tuple[str, ...]:
        """The model's keyframes, in model order."""
        return tuple(self.model.key(k).name for k in range(self.model.nkey))

    def keyframe_q(self, name: str) -> np.ndarray:
        """The joint angles of keyframe ``name``, ``(n,)`` (the arm joints' ``qpos``).

        Raises:
            ConfigError: the model has no keyframe of that name (the message lists them).
        """
        names = self.keyframe_names
        if name not in names:
            have = ", ".join(repr(k) for k in names) if names else "none"
            raise ConfigError(
                f"keyframe {name!r} not in model {self.path.name}: expected one of: {have}"
            )
        return self.model.key(name).qpos[self.qpos_ids].copy()

    def numeric(self, name: str) -> np.ndarray | None:
        """The model's ``<custom><numeric name=...>`` data, or None if absent."""
        for k in range(self.model.nnumeric):
            if self.model.numeric(k).name == name:
                return np.asarray(self.model.numeric(k).data, dtype=float).copy()
        return None

    def text(self, name: str) -> str | None:
        """The model's ``<custom><text name=...>`` data, or None if absent."""
        model = self.model
        for k in range(model.ntext):
            start = int(model.name_textadr[k])
            if model.names[start : model.names.index(b"\0", start)].decode() == name:
                adr, size = int(model.text_adr[k]), int(model.text_size[k])
                return bytes(model.text_data[adr : adr + size]).split(b"\0", 1)[0].decode()
        return None

    def new_model(self) -> mujoco.MjModel:
        """A private copy of the compiled model (safe to modify)."""
        return _copy_model(self.model)

    def chain_points(self, q: np.ndarray) -> np.ndarray:
        """World positions to draw the arm as a line strip, m, shape ``(T, P, 3)``.

        For each row of ``q`` (T, n): the parent of the first joint's body, each joint's
        anchor, then every site of the last body (its tool tip), by forward kinematics
        (``mj_kinematics`` on a scratch ``MjData``; no control callback runs).
        """
        model = self.model
        data = mujoco.MjData(model)
        bodies = [int(model.jnt_bodyid[model.joint(name).id]) for name in self.joint_names]
        joints = [model.joint(name).id for name in self.joint_names]
        sites = [s for s in range(model.nsite) if int(model.site_bodyid[s]) == bodies[-1]]
        q = np.atleast_2d(np.asarray(q, dtype=float))
        out = np.empty((q.shape[0], 1 + len(joints) + len(sites), 3))
        for k, qk in enumerate(q):
            data.qpos[self.qpos_ids] = qk
            mujoco.mj_kinematics(model, data)
            out[k, 0] = data.xpos[int(model.body_parentid[bodies[0]])]
            out[k, 1 : 1 + len(joints)] = data.xanchor[joints]
            out[k, 1 + len(joints) :] = data.site_xpos[sites]
        return out


def varied_arm(arm: Arm, *, inertia_scale: float = 1.0, payload_kg: float = 0.0) -> Arm:
    """A physically different arm: every link's mass and inertia (and joint armature)
    scaled by ``inertia_scale``, and a point mass ``payload_kg`` at the last body's first
    site (the tool tip). Used as the *plant* against a nominal controller/governor model.
    """
    if not (np.isfinite(inertia_scale) and inertia_scale > 0):
        raise ModelError(f"inertia scale {inertia_scale!r}: expected a positive factor")
    if not (np.isfinite(payload_kg) and payload_kg >= 0):
        raise ModelError(f"payload {payload_kg!r} kg: expected a non-negative mass")
    model = arm.new_model()
    moving = [b for b in range(1, model.nbody)]
    model.body_mass[moving] *= inertia_scale
    model.body_inertia[moving] *= inertia_scale
    model.dof_armature[:] *= inertia_scale
    if payload_kg > 0:
        last = int(model.jnt_bodyid[model.joint(arm.joint_names[-1]).id])
        sites = [s for s in range(model.nsite) if int(model.site_bodyid[s]) == last]
        if not sites:
            raise ModelError(f"body {model.body(last).name!r} has no site to carry a payload")
        tip = model.site_pos[sites[0]].copy()
        m0 = float(model.body_mass[last])
        c0 = model.body_ipos[last].copy()
        if not np.allclose(model.body_iquat[last], [1, 0, 0, 0]):
            raise ModelError("payload needs a body inertial frame aligned with the body frame")
        m1 = m0 + payload_kg
        c1 = (m0 * c0 + payload_kg * tip) / m1

        # parallel-axis theorem about the new CoM (diagonal inertia in the body frame)
        def shift(mass: float, d: np.ndarray) -> np.ndarray:
            return mass * (np.dot(d, d) - d * d)

        inertia = model.body_inertia[last] + shift(m0, c0 - c1) + shift(payload_kg, tip - c1)
        model.body_mass[last] = m1
        model.body_ipos[last] = c1
        model.body_inertia[last] = inertia
    return replace(
        arm_from_model(model, arm.path, notes=arm.notes),
        stated_torque_limits=arm.stated_torque_limits,
        torque_limit_sources=arm.torque_limit_sources,
    )


def limited_arm(arm: Arm, torque_limit_nm: tuple[float, ...] | None) -> Arm:
    """``arm`` with the torque limits a run gives (one value, or one per joint, N m), on
    joints whose model states none or a looser one; ``arm`` itself when None.

    The limit is measured against the model's own (:attr:`Arm.stated_torque_limits`),
    so giving the same limits twice gives the same arm.

    Raises:
        ConfigError: the wrong count, or a limit looser than the model's on a joint.
    """
    if torque_limit_nm is None:
        return arm
    stated = arm.stated_torque_limits
    limits = given_limits(
        np.array([s.nm for s in stated]),
        [s.source for s in stated],
        torque_limit_nm,
        arm.joint_names,
    )
    model = arm.new_model()
    fold_limits(model, arm.actuator_ids, limits)
    return replace(
        arm_from_model(model, arm.path, notes=arm.notes),
        stated_torque_limits=stated,
        torque_limit_sources=(GIVEN,) * arm.n,
    )


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    import copy

    return copy.copy(model)


def load_arm(name: str | Path = DEFAULT_MODEL) -> Arm:
    """Compile an MJCF arm and look up its joints and actuators by name.

    ``position``/``general`` servo actuators are replaced by torque motors (see
    :mod:`refgov.adapter`); :attr:`Arm.notes` says what was changed.

    Every torque limit the model states (an actuator's forcerange, a joint's
    actuatorfrcrange, a motor's ctrlrange) is read before the conversion; the tightest is
    folded into the motor's ctrlrange, the only clamp left (:mod:`refgov.limits`). A
    joint whose model states none has the limit +inf (a run then needs
    ``RunConfig.torque_limit_nm``).

    Raises:
        ModelError: the file is missing or does not compile, an actuated joint is not a
            hinge or slide, a joint has more than one actuator, an actuator drives a
            tendon or site, a passive joint moves with the arm, a torque limit is not
            symmetric, or a joint adds gravity compensation to its actuator force.
    """
    path = model_path(name)
    if mujoco.get_mjcb_control() is not None:
        # Measured in mujoco 4.x: compiling while a Python control callback is installed
        # fails inside the engine. Refuse clearly instead.
        raise ModelError(
            f"cannot compile {path}: a MuJoCo control callback is installed; "
            "compile models before installing the PD layer"
        )
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # mujoco raises ValueError with the compiler's message
        raise ModelError(f"model {path} does not compile: {exc}") from exc
    _check_transmissions(model, path)
    _check_actuator_gravcomp(model, path)
    acts = joint_actuators(model)
    stated = {a: stated_limit(model, a) for a in acts}
    converting = {a for a in acts if not is_torque_motor(model, a)}
    model, notes = torque_driven(path, model)
    fold_limits(model, np.array(acts, dtype=int), np.array([stated[a].nm for a in acts]))
    kept = [
        f"{model.actuator(a).name or a} {stated[a].nm:g} N m ({stated[a].source})"
        for a in acts
        if a not in converting and stated[a].source not in ("ctrlrange", NONE)
    ]
    if kept:
        notes.append(
            "torque limit stated outside the motor's ctrlrange, applied as its ctrlrange: "
            + ", ".join(kept)
        )
    arm = arm_from_model(model, path, notes=tuple(notes))
    return replace(
        arm,
        stated_torque_limits=tuple(stated[int(a)] for a in arm.actuator_ids),
        torque_limit_sources=tuple(stated[int(a)].source for a in arm.actuator_ids),
    )


def _check_actuator_gravcomp(model: mujoco.MjModel, path: Path) -> None:
    """A joint with ``actuatorgravcomp`` on an arm with gravity compensation is refused:
    MuJoCo adds that compensation to the actuator force and clamps the sum, so the PD's
    torque would not be the torque applied."""
    if not np.any(model.body_gravcomp):
        return
    for a in joint_actuators(model):
        joint = int(model.actuator_trnid[a, 0])
        if model.jnt_actgravcomp[joint]:
            raise ModelError(
                f"joint {model.joint(joint).name!r} in {path.name} has actuatorgravcomp: "
                "expected actuatorgravcomp='false' (refgov's PD computes gravity itself)"
            )


def _check_transmissions(model: mujoco.MjModel, path: Path | str) -> None:
    """Every actuator drives a joint: a tendon, site or body transmission is refused."""
    for a in range(model.nu):
        trn = int(model.actuator_trntype[a])
        if trn != int(mujoco.mjtTrn.mjTRN_JOINT):
            kind = mujoco.mjtTrn(trn).name.removeprefix("mjTRN_").lower()
            raise ModelError(
                f"actuator {model.actuator(a).name or a!r} in {Path(path).name} drives a {kind}: "
                "expected joint actuators only (one per hinge or slide joint)"
            )


def arm_from_model(
    model: mujoco.MjModel, path: Path | None = None, *, notes: tuple[str, ...] = ()
) -> Arm:
    """Build an :class:`Arm` from an already compiled model (its joint actuators must be
    torque motors already, limited by ctrlrange alone: :func:`load_arm` converts servos
    and folds forcerange and actuatorfrcrange, this does not)."""
    where = path.name if path is not None else "<in-memory>"
    _check_transmissions(model, where)
    hinge_or_slide = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    names: list[str] = []
    dofs: list[int] = []
    qposs: list[int] = []
    acts: list[int] = []
    passive: list[int] = []
    for j in range(model.njnt):
        jname = model.joint(j).name
        drivers = [a for a in range(model.nu) if int(model.actuator_trnid[a, 0]) == j]
        if not drivers:
            passive.append(j)
            continue
        if len(drivers) > 1:
            raise ModelError(
                f"joint {jname!r} is driven by {len(drivers)} actuators: expected exactly one"
            )
        if int(model.jnt_type[j]) not in hinge_or_slide:
            kind = mujoco.mjtJoint(int(model.jnt_type[j])).name.removeprefix("mjJNT_").lower()
            raise ModelError(
                f"actuated joint {jname!r} is a {kind} joint: expected a hinge or slide"
            )
        if not jname:
            raise ModelError(f"joint {j} has no name: refgov looks joints up by name")
        if not is_torque_motor(model, drivers[0]):
            raise ModelError(
                f"actuator {model.actuator(drivers[0]).name!r} is not a torque motor: load the "
                "file with refgov.arm.load_arm, which replaces servos by motors"
            )
        if model.jnt_actfrclimited[j]:
            raise ModelError(
                f"joint {jname!r} has an actuatorfrcrange: load the file with "
                "refgov.arm.load_arm, which folds it into the motor's ctrlrange"
            )
        names.append(jname)
        dofs.append(int(model.jnt_dofadr[j]))
        qposs.append(int(model.jnt_qposadr[j]))
        acts.append(drivers[0])
    if not names:
        unactuated = [model.joint(j).name or f"#{j}" for j in passive]
        raise ModelError(
            f"model {where} has no actuated joints (joints without actuator: {unactuated}): "
            "expected one motor, position or general actuator per hinge or slide joint"
        )
    passive_names = _check_passive(model, passive, acts)
    if passive_names:
        notes = (*notes, f"joints without actuator simulated as passive: {passive_names}")
    act = np.array(acts)
    dof = np.array(dofs)
    gear = model.actuator_gear[act, 0].copy()
    stated = tuple(stated_limit(model, int(a)) for a in act)
    torque_hi = np.array([s.nm for s in stated])
    jnt = np.array([model.joint(name).id for name in names])
    limits = model.jnt_range[jnt].copy()
    enforced = model.jnt_limited[jnt].astype(bool).copy()
    # a joint with no declared range (jnt_range 0 0) and not limited: no limits at all
    unlimited = ~enforced & ~(limits[:, 0] < limits[:, 1])
    limits[unlimited] = [-np.inf, np.inf]
    return Arm(
        path=path if path is not None else Path("<in-memory>"),
        model=model,
        joint_names=tuple(names),
        dof_ids=dof,
        qpos_ids=np.array(qposs),
        actuator_ids=act,
        gear=gear,
        joint_limits_rad=limits,
        joint_limits_enforced=enforced,
        torque_limits_nm=torque_hi.copy(),
        viscous_nms=model.dof_damping[dof].copy(),
        coulomb_nm=model.dof_frictionloss[dof].copy(),
        timestep_s=float(model.opt.timestep),
        notes=notes,
        passive_joint_names=tuple(passive_names),
        stated_torque_limits=stated,
        torque_limit_sources=tuple(s.source for s in stated),
    )


def _check_passive(model: mujoco.MjModel, passive: list[int], acts: list[int]) -> list[str]:
    """Names of the joints without actuator, if they can be simulated as passive: each in a
    body tree with no actuated joint, with no geom that can touch the arm's, and no
    equality or tendon in the model. Else a ModelError naming them."""
    if not passive:
        return []
    names = [model.joint(j).name or f"#{j}" for j in passive]
    root = model.body_rootid
    arm_roots = {int(root[model.jnt_bodyid[int(model.actuator_trnid[a, 0])]]) for a in acts}
    coupled = [
        n for j, n in zip(passive, names, strict=True) if root[model.jnt_bodyid[j]] in arm_roots
    ]
    if coupled:
        raise ModelError(
            f"joints {coupled} have no actuator but move with the arm: expected one actuator "
            "per arm joint (a passive joint is supported only on a body not attached to the arm)"
        )
    if model.neq or model.ntendon:
        raise ModelError(
            f"joints {names} have no actuator, and the model has equality constraints or "
            "tendons that may couple them to the arm: expected one actuator per joint"
        )
    geom_root = root[model.geom_bodyid]
    on_arm = np.isin(geom_root, list(arm_roots))
    passive_roots = {int(root[model.jnt_bodyid[j]]) for j in passive}
    on_passive = np.isin(geom_root, list(passive_roots))
    ct, ca = model.geom_contype, model.geom_conaffinity
    for g in np.nonzero(on_passive)[0]:
        touching = on_arm & (((ct[g] & ca) | (ca[g] & ct)) != 0)
        if touching.any():
            raise ModelError(
                f"joints {names} have no actuator and geom {model.geom(int(g)).name or g!r} "
                "can collide with the arm: expected passive bodies that cannot touch it "
                "(contype/conaffinity 0)"
            )
    if model.npair:
        raise ModelError(
            f"joints {names} have no actuator and the model has explicit contact pairs"
        )
    return names
