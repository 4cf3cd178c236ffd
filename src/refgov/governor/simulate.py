"""The closed loop simulated exactly (the arm's own model under the PD law):
:class:`SampleSimulator`, and the friction bounds that say when the governor must simulate
rather than trust its model.

The prediction model is the arm without Coulomb friction under the PD law without its
Coulomb term (:mod:`refgov.governor.linearization`). On the plant both are there: MuJoCo's
``frictionloss`` (a soft constraint force of at most fs) and the PD's compensation
fs sign(qdot) (at most fs). Their sum, at most 2 fs per joint, is the model's one
unmodelled force; over one sample T it moves the arm by at most

    dq   <= |M^-1| f T^2 / 2,          dqd <= |M^-1| f T          (f = 2 fs, per joint)

and the PD torque (Coulomb term aside) by at most |M| (Kp dq + Kd dqd), from the open-loop
growth of a bounded force (the PD's feedback only slows it). :func:`friction_bounds`
gives these per joint, times a safety factor. When the predicted sample keeps that far
from every bound, the friction cannot carry it over; otherwise :class:`SampleSimulator`
simulates the sample: the arm's own MuJoCo model (friction, limits and all) under the
PD layer's own law, stepped as the plant steps (``mj_step1``, the law, ``mj_step2``):
the joint angles and torques the plant will see, to the constraint solver's tolerance.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.pd import PDGains, PDLayer, PDMode

SAFETY = 2.0
"""Factor on the open-loop friction bounds (the closed loop and the coupling through
M(q) are bounded, not computed)."""


def friction_bounds(
    mass: np.ndarray,
    inv_mass: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    coulomb_nm: np.ndarray,
    sample_s: float,
    samples: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """(dq (n,) rad, dtau (n,) N m): how far the unmodelled friction can move the joint
    angles and the PD torque (Coulomb term aside) over ``samples`` samples of
    ``sample_s``, times ``SAFETY``.

    ``mass``: M(q); ``inv_mass``: the joint accelerations per N m, (M + h D)^-1 from the
    linearisation (MuJoCo's implicit damping; h D is small against M, see M-020)."""
    accel = np.dot(np.abs(inv_mass), coulomb_nm) * (2.0 * SAFETY)  # worst accel. error
    span = samples * sample_s
    dq = accel * (span**2 / 2.0)
    return dq, np.dot(np.abs(mass), kp * dq + kd * (accel * span))


class SampleSimulator:
    """Simulates samples of the closed loop (arm, or another plant, + PD law) exactly.

    Args:
        arm: the governor's nominal arm (the plant, on the nominal case).
        gains: the PD gains the governor assumes.
        mode: the PD layer's mode.
        coulomb_deadband: the PD layer's Coulomb dead band, rad/s.
        plant: another plant to simulate under the nominal arm's PD law (a vertex of an
            uncertainty set); the PD then computes on ``arm``'s model at the plant's
            state, as the run's PD layer does against a varied plant.
    """

    def __init__(
        self,
        arm: Arm,
        gains: PDGains,
        mode: PDMode,
        coulomb_deadband: float,
        plant: Arm | None = None,
    ) -> None:
        self.arm = arm
        self.model = (plant or arm).new_model()
        self.data = mujoco.MjData(self.model)
        self.pd = PDLayer(arm, gains, mode, coulomb_deadband=coulomb_deadband)
        self._ctrl_model = None if plant is None else arm.new_model()
        self._ctrl_data = None if self._ctrl_model is None else mujoco.MjData(self._ctrl_model)
        self._zero = np.zeros(arm.n)
        self.calls = 0
        m = self.model
        self._direct = bool(
            np.array_equal(arm.qpos_ids, np.arange(m.nq))
            and np.array_equal(arm.dof_ids, np.arange(m.nv))
            and np.array_equal(arm.actuator_ids, np.arange(m.nu))
            and m.nq == m.nv == m.nu == arm.n
            and np.all(arm.gear == 1.0)
        )

    def simulate(
        self, x: np.ndarray, refs: np.ndarray, steps: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """From state ``x`` = [q; qdot], each reference of ``refs`` (S, n) held for
        ``steps`` physics steps in turn: the joint angles and velocities (S steps, n)
        each, and the PD torque without its Coulomb term (S steps, n), at each physics
        step, row j at t = j h (the torque commanded for [t, t + h]); and the state
        [q; qdot] at the end."""
        arm, model, data, pd = self.arm, self.model, self.data, self.pd
        n = arm.n
        refs = np.atleast_2d(refs)
        mujoco.mj_resetData(model, data)
        data.qpos[arm.qpos_ids] = x[:n]
        data.qvel[arm.dof_ids] = x[n:]
        total = steps * refs.shape[0]
        q = np.empty((total, n))
        qd = np.empty((total, n))
        tau = np.empty((total, n))
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        torque: Callable[[mujoco.MjModel, mujoco.MjData], np.ndarray] = pd.torque
        cmodel, cdata = self._ctrl_model, self._ctrl_data
        if cmodel is not None and cdata is not None:  # the PD computes on its own model
            fwd_pos, fwd_vel = mujoco.mj_fwdPosition, mujoco.mj_fwdVelocity

            def on_own_model(model: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
                cdata.qpos[:] = d.qpos
                cdata.qvel[:] = d.qvel
                fwd_pos(cmodel, cdata)
                fwd_vel(cmodel, cdata)
                return pd.torque(cmodel, cdata)

            torque = on_own_model

        if self._direct:  # every DoF an actuated joint in order, unit gear
            qpos, qvel, ctrl = data.qpos, data.qvel, data.ctrl
            for j in range(total):
                if j % steps == 0:
                    pd.set_reference(refs[j // steps], self._zero, self._zero)
                step1(model, data)
                q[j] = qpos
                qd[j] = qvel
                tau[j] = ctrl[:] = torque(model, data)
                step2(model, data)
        else:
            act, gear = arm.actuator_ids, arm.gear
            for j in range(total):
                if j % steps == 0:
                    pd.set_reference(refs[j // steps], self._zero, self._zero)
                step1(model, data)
                q[j] = data.qpos[arm.qpos_ids]
                qd[j] = data.qvel[arm.dof_ids]
                tau[j] = torque(model, data)
                data.ctrl[act] = tau[j] / gear
                step2(model, data)
        # the Coulomb term of the PD law, which the torque rows leave room for
        band = pd.coulomb_deadband
        tau -= arm.coulomb_nm * np.where(np.abs(qd) > band, np.sign(qd), 0.0)
        self.calls += 1
        end = np.concatenate((data.qpos[arm.qpos_ids], data.qvel[arm.dof_ids]))
        return q, qd, tau, end
