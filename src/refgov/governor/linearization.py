"""Linearise the closed loop (arm under its PD layer) about the current state.

The governor's prediction model is the arm *with* its PD law folded in (the paper's
point: the integrated governor predicts what the PD will do with the reference it is
given). Over one physics step h, with x = [q; qdot] and the PD reference r held
(qd_ref = qdd_ref = 0), the closed loop is linearised as

    x+  ~=  A_h x + B_h r + c_h
    tau ~=  T_x x + T_r r + t_c           (the PD's commanded torque)

from MuJoCo:

* ``mjd_transitionFD`` gives the open-loop step derivatives A_o = dx+/dx and
  B_o = dx+/dtau on a private scratch model and data (the plant's control callback is a
  no-op for any data but the plant's, so it cannot overwrite the perturbed ctrl);
* the PD law is MuJoCo's inverse dynamics at the PD's acceleration command, so
  ``mjd_inverseFD`` differentiates it: T_x = dtau/dx, T_r = dtau/dr = M(q) Kp;
* folding in: A_h = A_o + B_o T_x, B_h = B_o T_r, c_h = f(x0, r0) - A_h x0 - B_h r0,
  where f is one ``mj_step`` of the scratch model at the linearisation point.

Joint limits. The scratch model has no joint-limit constraint (the governor keeps the arm
inside its range, where that force is zero).

Dry friction. The plant models Coulomb friction as ``frictionloss``, which MuJoCo
implements as a soft constraint that holds the arm at rest (stiction). Differencing it
across qdot = 0 gives a meaningless closed-loop A. The PD law compensates it with
fs sign(qdot), so the prediction model cancels both: the scratch model has
``frictionloss = 0`` and the torque map leaves out fs sign(qdot). The omitted
compensation torque is bounded by fs, which the torque constraint subtracts from the
limits (see :mod:`refgov.governor.constraints`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from refgov.arm import Arm

FD_EPS = 1e-6
"""Finite-difference step for ``mjd_transitionFD`` and the torque Jacobian."""


@dataclass(frozen=True)
class Linearization:
    """A local linear model of the closed loop over one physics step.

    Stored as two affine maps on xa = [x; r; 1] (nx = 2n states [q; qdot], n references):

        x+  = closed @ xa,   closed = [A_h, B_h, c_h], (nx, nx + n + 1);
        tau = torque @ xa,   torque = [T_x, T_r, t_c], (n, nx + n + 1), N m.

    Attributes:
        x0: linearisation state, (nx,).
        r0: linearisation reference, (n,).
        closed, torque: the maps above; the blocks are the properties below.
        inv_mass: (n, n) the open loop's d qdot+ / d tau over h, (M + h D)^-1 with
            MuJoCo's implicit damping: the joint accelerations per N m of torque.
    """

    x0: np.ndarray
    r0: np.ndarray
    closed: np.ndarray
    torque: np.ndarray
    inv_mass: np.ndarray | None = None

    @property
    def A_h(self) -> np.ndarray:  # noqa: N802 - the math names
        """(nx, nx) closed-loop state transition over one physics step."""
        return self.closed[:, : self.x0.size]

    @property
    def B_h(self) -> np.ndarray:  # noqa: N802 - the math names
        """(nx, n) reference-to-state map over one physics step."""
        return self.closed[:, self.x0.size : -1]

    @property
    def c_h(self) -> np.ndarray:
        """(nx,) affine term, so x+ = A_h x + B_h r + c_h holds at (x0, r0)."""
        return self.closed[:, -1]

    @property
    def T_x(self) -> np.ndarray:  # noqa: N802 - the math names
        """(n, nx) torque Jacobian dtau/dx, N m per state unit."""
        return self.torque[:, : self.x0.size]

    @property
    def T_r(self) -> np.ndarray:  # noqa: N802 - the math names
        """(n, n) torque Jacobian dtau/dr, N m/rad."""
        return self.torque[:, self.x0.size : -1]

    @property
    def t_c(self) -> np.ndarray:
        """(n,) affine torque term, so tau = T_x x + T_r r + t_c holds at (x0, r0)."""
        return self.torque[:, -1]


class Linearizer:
    """Owns a scratch copy of the arm (Coulomb friction removed) and linearises on it.

    Args:
        arm: the governor's (nominal) model of the arm.
        kp, kd: the PD gains the governor assumes, (n,) each.
    """

    def __init__(self, arm: Arm, kp: np.ndarray, kd: np.ndarray, plant: Arm | None = None) -> None:
        self.arm = arm
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.model = prediction_model(arm)
        self.data = mujoco.MjData(self.model)
        # the model the closed loop's step runs on: the arm itself, or another plant under
        # this arm's PD law (a vertex of an uncertainty set)
        self._plant_model = self.model if plant is None else prediction_model(plant)
        self._plant_data = self.data if plant is None else mujoco.MjData(self._plant_model)
        nv, nu = self.model.nv, self.model.nu
        self._A = np.zeros((2 * nv + self.model.na, 2 * nv + self.model.na))
        self._B = np.zeros((2 * nv + self.model.na, nu))
        self._mass = np.zeros((nv, nv))
        # DfDq and DfDv stacked, so that the transpose [dID/dq, dID/dqdot] is one view
        self._dfdx = np.zeros((2 * nv, nv))
        self._dfdq = self._dfdx[:nv]
        self._dfdv = self._dfdx[nv:]
        self._dfda = np.zeros((nv, nv))
        n = arm.n
        # Map joint order <-> MuJoCo state order: x = [q (joint order); qdot (joint order)].
        self._xsel = np.concatenate([arm.dof_ids, nv + arm.dof_ids])
        self._n = n
        self._damping = self.model.dof_damping[arm.dof_ids].copy()
        # MjData fields are views: taken once (torques() runs in a loop)
        self._views = (self.data.qpos, self.data.qvel, self.data.qacc, self.data.qfrc_inverse)
        # fast path: joints, dofs and motors in MuJoCo's order, no activations, unit gear
        # (ctrl is the torque), so whole arrays are read and written without index maps
        self._contiguous = bool(
            np.array_equal(arm.dof_ids, np.arange(nv))
            and np.array_equal(arm.qpos_ids, np.arange(nv))
            and np.array_equal(arm.actuator_ids, np.arange(nu))
            and self.model.na == 0
            and bool(np.all(arm.gear == 1.0))
        )

    def _set_state(self, x: np.ndarray) -> None:
        n = self._n
        self.data.qpos[self.arm.qpos_ids] = x[:n]
        self.data.qvel[self.arm.dof_ids] = x[n:]

    def _mass_bias(self) -> tuple[np.ndarray, np.ndarray]:
        """M(q) and qfrc_bias of the scratch data (position/velocity stages computed)."""
        mujoco.mj_fullM(self.model, self.data, self._mass)
        if self._contiguous:
            return self._mass, self.data.qfrc_bias
        dof = self.arm.dof_ids
        return self._mass[np.ix_(dof, dof)], self.data.qfrc_bias[dof]

    def torque(self, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The PD torque without its Coulomb term at state x and held reference r, N m."""
        n = self._n
        self._set_state(x)
        mujoco.mj_fwdPosition(self.model, self.data)
        mujoco.mj_fwdVelocity(self.model, self.data)
        mass, bias = self._mass_bias()
        q, qd = x[:n], x[n:]
        return mass @ (self.kp * (r - q) - self.kd * qd) + bias + self._damping * qd

    def torques(self, X: np.ndarray, R: np.ndarray) -> np.ndarray:
        """The nonlinear PD torque (Coulomb term aside) at many states, N m, (P, n).

        ``X`` (P, nx) states [q; qdot], ``R`` (P, n) held references. Each row is MuJoCo's
        inverse dynamics at the PD's acceleration command v = Kp (r - q) - Kd qdot (one
        ``mj_inverse`` per row): the exact torque that the PD layer would command there.
        """
        n = self._n
        X = np.asarray(X, dtype=float)
        accel = self.kp * (R - X[:, :n]) - self.kd * X[:, n:]
        out = np.empty((X.shape[0], n))
        model, data = self.model, self.data
        inverse = mujoco.mj_inverse
        if self._contiguous:
            qpos, qvel, qacc, force = self._views
            for p, (x, a) in enumerate(zip(X, accel, strict=True)):
                qpos[:] = x[:n]
                qvel[:] = x[n:]
                qacc[:] = a
                inverse(model, data)
                out[p] = force
            return out
        dof = self.arm.dof_ids
        for p, (x, a) in enumerate(zip(X, accel, strict=True)):
            self._set_state(x)
            data.qacc[dof] = a
            inverse(model, data)
            out[p] = data.qfrc_inverse[dof]
        return out

    def torque_map(self, x0: np.ndarray, r0: np.ndarray) -> np.ndarray:
        """The affine PD torque map [T_x, T_r, t_c] at (x0, r0), (n, nx + n + 1).

        The torque half of :meth:`linearize` (``mj_inverse`` and ``mjd_inverseFD`` only):
        tau ~= T_x x + T_r r + t_c near x0, exact at x0 and exactly affine in r there.
        """
        return self.torque_map_at(np.concatenate((x0, r0)).astype(float))

    def _torque_map(self, xr0: np.ndarray) -> np.ndarray:
        """[T_x, T_r, tau0] at xr0 = [x0; r0] (the affine term still tau0, not t_c), and
        the scratch data left at the linearisation point with ctrl = tau0."""
        n = self._n
        nx = 2 * n
        q, qd, r = xr0[:n], xr0[n:nx], xr0[nx:]
        model, data = self.model, self.data
        accel = self.kp * (r - q) - self.kd * qd
        if self._contiguous:
            data.qpos[:] = q
            data.qvel[:] = qd
            data.qacc[:] = accel
        else:
            self._set_state(xr0[:nx])
            data.qacc[self.arm.dof_ids] = accel
        mujoco.mj_inverse(model, data)
        # torque = [T_x, T_r, t_c]: tau0 first (mjd_inverseFD overwrites qfrc_inverse)
        torque = np.empty((n, nx + n + 1))
        if self._contiguous:
            torque[:, -1] = data.qfrc_inverse
            data.ctrl[:] = data.qfrc_inverse  # unit gear: ctrl is the torque
        else:
            arm = self.arm
            torque[:, -1] = data.qfrc_inverse[arm.dof_ids]
            data.ctrl[arm.actuator_ids] = torque[:, -1] / arm.gear
        mujoco.mjd_inverseFD(
            model, data, FD_EPS, False, self._dfdq, self._dfdv, self._dfda, None, None, None, None
        )
        # T_x = [dID/dq - M Kp, dID/dqdot - M Kd], T_r = M Kp
        if self._contiguous:
            mass = self._dfda.T
            torque[:, :nx] = self._dfdx.T
        else:
            dof = self.arm.dof_ids
            mass = self._dfda.T[np.ix_(dof, dof)]
            torque[:, :n] = self._dfdq.T[np.ix_(dof, dof)]
            torque[:, n:nx] = self._dfdv.T[np.ix_(dof, dof)]
        np.multiply(mass, self.kp, out=torque[:, nx:-1])
        torque[:, :n] -= torque[:, nx:-1]
        torque[:, n:nx] -= mass * self.kd
        return torque

    def torque_map_at(self, xr0: np.ndarray) -> np.ndarray:
        """:meth:`torque_map` of a stacked [x0; r0] (t_c as the affine term)."""
        torque = self._torque_map(xr0)
        torque[:, -1] -= np.dot(torque[:, :-1], xr0)
        return torque

    def linearize(self, x0: np.ndarray, r0: np.ndarray) -> Linearization:
        """Linearise the closed loop at state ``x0`` = [q; qdot] with reference ``r0``.

        The PD torque (Coulomb term aside) is MuJoCo's inverse dynamics evaluated at the
        PD's acceleration command v = Kp (r - q) - Kd qdot:
        tau(x, r) = ID(q, qdot, v). So ``mjd_inverseFD`` gives its Jacobians in one call:
        T_q = dID/dq - M Kp, T_qdot = dID/dqdot - M Kd, T_r = M Kp. ``mjd_transitionFD``
        at tau(x0, r0) gives the open-loop A_o, B_o, folded in as documented above.
        """
        n = self._n
        nx = 2 * n
        xr0 = np.concatenate((x0, r0)).astype(float, copy=False)  # a fresh array
        torque = self._torque_map(xr0)  # leaves data at the point with ctrl = tau0
        model, data = self._plant_model, self._plant_data
        if data is not self.data:  # another plant: the same state and PD torque on it
            arm = self.arm
            data.qpos[arm.qpos_ids] = xr0[:n]
            data.qvel[arm.dof_ids] = xr0[n:nx]
            data.ctrl[arm.actuator_ids] = torque[:, -1] / arm.gear
        data.time = 0.0
        mujoco.mjd_transitionFD(model, data, FD_EPS, False, self._A, self._B, None, None)
        if self._contiguous:
            A_o, B_o = self._A, self._B
        else:
            arm = self.arm
            A_o = self._A[np.ix_(self._xsel, self._xsel)]
            B_o = self._B[np.ix_(self._xsel, arm.actuator_ids)] / arm.gear[None, :]
        mujoco.mj_step(model, data)
        # closed = [A_o + B_o T_x, B_o T_r, f0 - A_h x0 - B_h r0], f0 the stepped state
        closed = np.empty((nx, nx + n + 1))
        closed[:, :-1] = np.dot(B_o, torque[:, :-1])
        closed[:, :nx] += A_o
        if self._contiguous:
            closed[:n, -1] = data.qpos
            closed[n:, -1] = data.qvel
        else:
            closed[:n, -1] = data.qpos[self.arm.qpos_ids]
            closed[n:, -1] = data.qvel[self.arm.dof_ids]
        closed[:, -1] -= np.dot(closed[:, :-1], xr0)
        torque[:, -1] -= np.dot(torque[:, :-1], xr0)
        inv_mass = B_o[n:nx] / model.opt.timestep  # a copy (B_o may be a reused buffer)
        return Linearization(
            x0=xr0[:nx], r0=xr0[nx:], closed=closed, torque=torque, inv_mass=inv_mass
        )


def prediction_model(arm: Arm) -> mujoco.MjModel:
    """A private copy of ``arm``'s model as the prediction needs it: no dry friction, no
    actuator limits, no joint-limit constraint, and the constraint stages off when nothing
    is left for them.

    No joint-limit constraint: the governor's rows keep the arm inside its range, where
    MuJoCo's limit force is zero. On an arm resting on a limit that force is active, and
    its stiffness, far above the PD's, overflows the 3000-step prediction (see M-022).
    """
    model = arm.new_model()
    model.dof_frictionloss[:] = 0.0
    model.actuator_ctrllimited[:] = 0  # the prediction model never saturates
    model.actuator_forcelimited[:] = 0
    model.jnt_limited[:] = 0
    _skip_empty_constraint_stages(model)
    return model


def _skip_empty_constraint_stages(model: mujoco.MjModel) -> None:
    """Switch off the collision and constraint stages when the scratch model has nothing
    for them: no geom that can collide, no equality, no limited joint, no friction loss.

    Exact (the stages would produce no constraint), and it saves time in the four MuJoCo
    calls of every linearisation (see M-023).
    """
    nothing = (
        not np.any(model.geom_contype | model.geom_conaffinity)
        and model.neq == 0
        and not np.any(model.jnt_limited)
        and not np.any(model.dof_frictionloss)
        and not np.any(model.tendon_limited)
    )
    if nothing:
        flags = mujoco.mjtDisableBit
        model.opt.disableflags |= int(flags.mjDSBL_CONTACT | flags.mjDSBL_CONSTRAINT)
