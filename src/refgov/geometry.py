"""Where MuJoCo places an arm's geoms along a run (for the 3D view of the recording).

Pure functions of the compiled model and the joint angles: forward kinematics
(``mj_kinematics``) on a scratch ``MjData``, no control callback involved.

Drawn: every primitive geom (sphere, capsule, ellipsoid, cylinder, box) of a group 0-3
(MuJoCo's visible groups 0-2, and 3, where MuJoCo Menagerie keeps its collision
primitives) that is not fully transparent, on the arm or on the world body. Not drawn,
but counted: meshes, planes, height fields, and the geoms of passive bodies (their
motion is not part of a run's record).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from refgov.arm import Arm

MAX_FRAMES = 1000
"""Most 3D frames per run: a 5 s run at 1 ms is drawn every 5 ms."""

_KINDS = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}


@dataclass(frozen=True)
class GeomFrames:
    """The drawn geoms of an arm at ``F`` frame times (see :mod:`refgov.geometry`)."""

    names: list[str]
    kinds: list[str]
    sizes_m: np.ndarray  # (G, 3), MuJoCo's geom_size (a sphere's radius repeated)
    colors: np.ndarray  # (G, 4) RGBA in [0, 1]
    t_s: np.ndarray  # (F,)
    positions_m: np.ndarray  # (F, G, 3)
    quaternions_xyzw: np.ndarray  # (F, G, 4)
    skipped: int


def drawn_geoms(arm: Arm) -> tuple[list[int], int]:
    """The ids of the geoms drawn, and how many others the model has."""
    model = arm.model
    passive_roots = {
        int(model.body_rootid[model.jnt_bodyid[model.joint(name).id]])
        for name in arm.passive_joint_names
    }
    ids = []
    for g in range(model.ngeom):
        alpha = model.mat_rgba[model.geom_matid[g], 3] if model.geom_matid[g] >= 0 else 1.0
        if (
            int(model.geom_type[g]) in _KINDS
            and 0 <= int(model.geom_group[g]) <= 3
            and model.geom_rgba[g, 3] * alpha > 0
            and int(model.body_rootid[model.geom_bodyid[g]]) not in passive_roots
        ):
            ids.append(g)
    return ids, model.ngeom - len(ids)


def frame_steps(steps: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Indices of the physics steps drawn: evenly strided, the last one included."""
    stride = max(1, -(-steps // max_frames))
    idx = np.arange(0, steps, stride)
    return idx if idx[-1] == steps - 1 else np.append(idx, steps - 1)


def geom_frames(arm: Arm, t: np.ndarray, q: np.ndarray, max_frames: int = MAX_FRAMES) -> GeomFrames:
    """Poses of the drawn geoms at (at most ``max_frames``) steps of a run.

    Args:
        arm: the arm (its nominal model: the plant's geometry is the same).
        t: ``(T,)`` step times, s. q: ``(T, n)`` joint angles, rad.
    """
    model = arm.model
    ids, skipped = drawn_geoms(arm)
    steps = frame_steps(len(t), max_frames)
    data = mujoco.MjData(model)
    pos = np.empty((steps.size, len(ids), 3))
    quat = np.empty((steps.size, len(ids), 4))
    wxyz = np.empty(4)
    for f, k in enumerate(steps):
        data.qpos[arm.qpos_ids] = q[k]
        mujoco.mj_kinematics(model, data)
        pos[f] = data.geom_xpos[ids]
        for i, g in enumerate(ids):
            mujoco.mju_mat2Quat(wxyz, data.geom_xmat[g])
            quat[f, i] = (wxyz[1], wxyz[2], wxyz[3], wxyz[0])
    sizes = model.geom_size[ids].copy()
    colors = model.geom_rgba[ids].copy()
    for i, g in enumerate(ids):
        if int(model.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_SPHERE):
            sizes[i] = sizes[i, 0]
        if model.geom_matid[g] >= 0:
            colors[i] = model.mat_rgba[model.geom_matid[g]]
    return GeomFrames(
        names=[model.geom(g).name for g in ids],
        kinds=[_KINDS[int(model.geom_type[g])] for g in ids],
        sizes_m=sizes,
        colors=np.clip(colors, 0.0, 1.0),
        t_s=np.asarray(t, dtype=float)[steps],
        positions_m=pos,
        quaternions_xyzw=quat,
        skipped=int(skipped),
    )
