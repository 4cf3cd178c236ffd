"""The sample simulator's friction bounds (refgov.governor.simulate): they cover, with
their safety factor, how far the model's one unmodelled force (MuJoCo's frictionloss fs
plus the PD's compensation fs, at most 2 fs per joint) moves the arm and its PD torque
over one sample."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from helpers.paper import KD, KP, SAMPLE_S
from refgov.governor.linearization import Linearizer
from refgov.governor.simulate import SAFETY, friction_bounds


@pytest.mark.parametrize("q", [(0.0, 0.0), (0.9, -2.5), (-0.3, 2.8)])
def test_friction_bounds_cover_the_drift_of_2_fs_with_their_safety_factor(arm, q):
    """Open loop on the frictionless model from rest, gravity held: a constant 2 fs per
    joint (every sign pattern) moves the angles, the velocities and so the PD torque
    M (Kp dq + Kd dqd) over one sample; the bounds are SAFETY times that worst drift (to
    10 %: M(q) changes within the sample)."""
    linearizer = Linearizer(arm, KP, KD)
    model, data = linearizer.model, linearizer.data
    n = arm.n
    x = np.concatenate((np.asarray(q), np.zeros(n)))
    lin = linearizer.linearize(x, x[:n])
    mass = lin.T_r / KP[None, :]
    dq_bound, dtau_bound = friction_bounds(mass, lin.inv_mass, KP, KD, arm.coulomb_nm, SAMPLE_S)
    steps = round(SAMPLE_S / model.opt.timestep)

    def rollout(force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mujoco.mj_resetData(model, data)
        data.qpos[arm.qpos_ids] = x[:n]
        mujoco.mj_forward(model, data)
        hold = data.qfrc_bias[arm.dof_ids].copy()  # gravity at the start, held
        for _ in range(steps):
            data.ctrl[arm.actuator_ids] = (hold + force) / arm.gear
            mujoco.mj_step(model, data)
        return data.qpos[arm.qpos_ids].copy(), data.qvel[arm.dof_ids].copy()

    q0, qd0 = rollout(np.zeros(n))
    drift_q = np.zeros(n)
    drift_tau = np.zeros(n)
    for signs in itertools.product((-1.0, 1.0), repeat=n):
        q1, qd1 = rollout(2.0 * arm.coulomb_nm * np.asarray(signs))
        dq, dqd = q1 - q0, qd1 - qd0
        drift_q = np.maximum(drift_q, np.abs(dq))
        drift_tau = np.maximum(drift_tau, np.abs(mass @ (KP * dq + KD * dqd)))
    assert np.all(dq_bound >= 0.9 * SAFETY * drift_q), (dq_bound, drift_q)
    assert np.all(dtau_bound >= 0.9 * SAFETY * drift_tau), (dtau_bound, drift_tau)
    # and not far more (the bound decides when a sample is simulated)
    assert np.all(dq_bound <= 1.5 * SAFETY * drift_q), (dq_bound, drift_q)
