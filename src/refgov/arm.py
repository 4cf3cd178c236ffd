"""The arm: an MJCF model and the facts refgov reads from it.

The model file is the single source of the physical parameters. This module compiles it
and exposes, looked up by name, what the other layers need: joint names, DoF and
actuator indices, joint limits (``jnt_range``), torque limits (``actuator_ctrlrange``),
and the viscous/Coulomb friction constants (``dof_damping``, ``dof_frictionloss``).

Nothing here assumes two joints: any MJCF arm whose joints are hinges or slides, each
driven by exactly one ``motor`` actuator, can be loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from refgov.errors import ModelError

_PACKAGE_MODELS = Path(__file__).resolve().parent / "models"
_REPO_MODELS = Path(__file__).resolve().parents[2] / "models"

DEFAULT_MODEL = "two_link_arm.xml"


def model_path(name: str | Path = DEFAULT_MODEL) -> Path:
    """Resolve a model file: an existing path, or a file name under ``models/``."""
    candidate = Path(name)
    if candidate.is_file():
        return candidate.resolve()
    if candidate.parent == Path("."):  # a bare file name: look in the packaged models
        for folder in (_PACKAGE_MODELS, _REPO_MODELS):
            path = folder / candidate.name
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
        torque_limits_nm: ``(n,)`` symmetric torque limit from ``actuator_ctrlrange``.
        viscous_nms: ``(n,)`` viscous friction coefficient fd, N m s (``dof_damping``).
        coulomb_nm: ``(n,)`` Coulomb friction level fs, N m (``dof_frictionloss``).
        timestep_s: the physics step.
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

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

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
    return arm_from_model(model, arm.path)


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    import copy

    return copy.copy(model)


def load_arm(name: str | Path = DEFAULT_MODEL) -> Arm:
    """Compile an MJCF arm and look up its joints and actuators by name.

    Raises:
        ModelError: the file is missing or does not compile, a joint is not a hinge or
            slide, a joint has no motor (or more than one), or a torque limit is not
            symmetric.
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
    return arm_from_model(model, path)


def arm_from_model(model: mujoco.MjModel, path: Path | None = None) -> Arm:
    """Build an :class:`Arm` from an already compiled model."""
    hinge_or_slide = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    names: list[str] = []
    dofs: list[int] = []
    qposs: list[int] = []
    acts: list[int] = []
    for j in range(model.njnt):
        jname = model.joint(j).name
        if int(model.jnt_type[j]) not in hinge_or_slide:
            raise ModelError(
                f"joint {jname!r} has type {int(model.jnt_type[j])}: expected a hinge or slide"
            )
        drivers = [
            a
            for a in range(model.nu)
            if int(model.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
            and int(model.actuator_trnid[a, 0]) == j
        ]
        if len(drivers) != 1:
            raise ModelError(
                f"joint {jname!r} is driven by {len(drivers)} actuators: expected exactly one motor"
            )
        if not jname:
            raise ModelError(f"joint {j} has no name: refgov looks joints up by name")
        names.append(jname)
        dofs.append(int(model.jnt_dofadr[j]))
        qposs.append(int(model.jnt_qposadr[j]))
        acts.append(drivers[0])
    if not names:
        raise ModelError("model has no actuated joints")
    if model.nv != len(names):
        raise ModelError(f"model has nv={model.nv} DoFs but {len(names)} actuated joints")
    act = np.array(acts)
    dof = np.array(dofs)
    gear = model.actuator_gear[act, 0].copy()
    ctrlrange = model.actuator_ctrlrange[act].copy()
    torque_lo = ctrlrange[:, 0] * gear
    torque_hi = ctrlrange[:, 1] * gear
    if not np.allclose(-torque_lo, torque_hi):
        raise ModelError(
            f"torque limits {ctrlrange.tolist()} are not symmetric: expected ctrlrange=-L L"
        )
    if np.any(~model.actuator_ctrllimited[act].astype(bool)) or np.any(torque_hi <= 0):
        raise ModelError(
            f"actuators {[model.actuator(a).name for a in acts]} need ctrllimited='true' "
            "and a positive ctrlrange: the torque limits come from the model"
        )
    jnt = np.arange(model.njnt)
    return Arm(
        path=path if path is not None else Path("<in-memory>"),
        model=model,
        joint_names=tuple(names),
        dof_ids=dof,
        qpos_ids=np.array(qposs),
        actuator_ids=act,
        gear=gear,
        joint_limits_rad=model.jnt_range[jnt].copy(),
        joint_limits_enforced=model.jnt_limited[jnt].astype(bool).copy(),
        torque_limits_nm=torque_hi.copy(),
        viscous_nms=model.dof_damping[dof].copy(),
        coulomb_nm=model.dof_frictionloss[dof].copy(),
        timestep_s=float(model.opt.timestep),
    )
