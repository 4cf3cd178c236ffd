"""The plant: a private MuJoCo model/data of the arm, stepped under the PD layer.

MuJoCo's control callback (``mjcb_control``) is process-global. :func:`control_callback`
installs one in a context manager that always restores the previous callback, so that
one run can never leak into the next, or into a test, even when the run raises.

The PD torque is held constant over each physics step. With Euler and the implicit
integrators MuJoCo calls the control callback once per ``mj_step``, at the step's start,
so the PD runs inside it. RK4 calls it at each of its four stages; for an RK4 model the
plant computes the torque itself before each step, at the step's state, and the callback
leaves ``ctrl`` alone (otherwise the torque would change within the step and the recorded
``tau_cmd`` would be the last stage's, not the one applied from t_k).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError
from refgov.pd import PDLayer

ControlFn = Callable[[mujoco.MjModel, mujoco.MjData], None]


@contextmanager
def control_callback(fn: ControlFn | None) -> Iterator[None]:
    """Install ``fn`` as MuJoCo's control callback for the duration of the block.

    The previous callback (usually ``None``) is restored in ``finally``.
    """
    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(fn)
    try:
        yield
    finally:
        mujoco.set_mjcb_control(previous)


class Plant:
    """The simulated arm with or without actuator torque saturation.

    Args:
        arm: the compiled arm; the plant works on a private copy of its model.
        saturate: clamp the commanded torque to the model's limits (paper scenarios 2
            and 4). When false, ``actuator_ctrllimited`` is switched off in the private
            model and any torque is applied (scenarios 1 and 3).
        initial_rad: rest position at t = 0, ``(n,)``.
    """

    def __init__(
        self,
        arm: Arm,
        *,
        saturate: bool,
        initial_rad: np.ndarray,
        controller_arm: Arm | None = None,
    ) -> None:
        self.arm = arm
        self.saturate = bool(saturate)
        self.model = arm.new_model()
        if not self.saturate:
            self.model.actuator_ctrllimited[arm.actuator_ids] = 0
            self.model.actuator_forcelimited[arm.actuator_ids] = 0
            self.model.jnt_actfrclimited[self.model.actuator_trnid[arm.actuator_ids, 0]] = 0
        self.held = int(self.model.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_RK4)
        self._control: ControlFn | None = None
        self.data = mujoco.MjData(self.model)
        # The PD layer's own model of the arm. By default it is the plant itself (exact
        # computed-torque cancellation); a nominal model different from the plant gives
        # the model-mismatch cases.
        self.controller_arm = controller_arm
        self._ctrl_model = controller_arm.new_model() if controller_arm is not None else None
        self._ctrl_data = mujoco.MjData(self._ctrl_model) if self._ctrl_model is not None else None
        q0 = np.asarray(initial_rad, dtype=float)
        if q0.shape != (arm.n,) or not np.all(np.isfinite(q0)):
            raise ConfigError(
                f"initial position {np.asarray(initial_rad).tolist()}: expected {arm.n} finite "
                f"angles (rad) for joints {list(arm.joint_names)}"
            )
        self.data.qpos[arm.qpos_ids] = q0
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def q(self) -> np.ndarray:
        """Joint angles, rad (a copy)."""
        return self.data.qpos[self.arm.qpos_ids].copy()

    def qd(self) -> np.ndarray:
        """Joint velocities, rad/s (a copy)."""
        return self.data.qvel[self.arm.dof_ids].copy()

    def applied_torque(self) -> np.ndarray:
        """Joint torque applied by the motors in the last step, N m (a copy): MuJoCo's
        ``qfrc_actuator``, after every clamp (ctrlrange, forcerange, actuatorfrcrange)."""
        return self.data.qfrc_actuator[self.arm.dof_ids].copy()

    def pd_callback(self, pd: PDLayer) -> ControlFn:
        """A control callback that applies ``pd`` to this plant's data only.

        For any other ``MjData`` (a linearisation scratch, say) it does nothing, so the
        governor's finite differences are never overwritten by the PD law. For an RK4
        model it does nothing at all: :meth:`step` applies the PD before each step.
        """
        if self.held:
            self._control = self._control_fn(pd)

            def held_callback(model: mujoco.MjModel, d: mujoco.MjData) -> None:
                return None

            return held_callback
        return self._control_fn(pd)

    def _control_fn(self, pd: PDLayer) -> ControlFn:
        data = self.data
        act = self.arm.actuator_ids
        gear = self.arm.gear
        cmodel, cdata = self._ctrl_model, self._ctrl_data
        direct = bool(np.array_equal(act, np.arange(self.model.nu)) and np.all(gear == 1.0))
        torque = pd.torque
        if cmodel is None or cdata is None:
            if direct:  # one motor per joint, in order, unit gear: ctrl is the torque

                def direct_callback(model: mujoco.MjModel, d: mujoco.MjData) -> None:
                    if d is data:
                        d.ctrl[:] = torque(model, d)

                return direct_callback

            def callback(model: mujoco.MjModel, d: mujoco.MjData) -> None:
                if d is not data:
                    return
                d.ctrl[act] = torque(model, d) / gear

            return callback

        def nominal_callback(model: mujoco.MjModel, d: mujoco.MjData) -> None:
            if d is not data:
                return
            cdata.qpos[:] = d.qpos
            cdata.qvel[:] = d.qvel
            mujoco.mj_fwdPosition(cmodel, cdata)
            mujoco.mj_fwdVelocity(cmodel, cdata)
            d.ctrl[act] = pd.torque(cmodel, cdata) / gear

        return nominal_callback

    def step(self) -> None:
        """Advance one physics step (the control callback runs inside; for an RK4 model
        the PD torque is computed here first, at the step's state, and held)."""
        if self._control is not None:
            mujoco.mj_fwdPosition(self.model, self.data)
            mujoco.mj_fwdVelocity(self.model, self.data)
            self._control(self.model, self.data)
        mujoco.mj_step(self.model, self.data)
