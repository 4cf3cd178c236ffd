"""The joint-space mass matrix as MuJoCo computes it, on scratch data."""

from __future__ import annotations

import mujoco
import numpy as np


def mass_matrix(model: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
    """M(q), (nv, nv), with every qpos of ``model`` set to ``q`` (``mj_fullM``)."""
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    return full


def arm_mass(arm, q: np.ndarray) -> np.ndarray:
    """The arm's block of M(q), (n, n), with its joints at ``q`` (the rest at qpos0)."""
    model = arm.new_model()
    data = mujoco.MjData(model)
    data.qpos[arm.qpos_ids] = q
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    return full[np.ix_(arm.dof_ids, arm.dof_ids)]
