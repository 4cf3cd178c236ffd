"""A plan checked on the nonlinear closed loop over its whole horizon: :class:`Certifier`
and the :class:`Certificate` it issues.

A plan is a sequence of references, one per sample (the last held for ever). The
certifier simulates it from the measured state on the governor's own model of the arm
(MuJoCo, friction, limits and all) under the PD layer's own law, stepped as the plant
steps (:class:`~refgov.governor.simulate.SampleSimulator`'s stepping: ``mj_step1``, the
law, ``mj_step2``), and checks at every physics step that the commanded torque and the
joint angles keep their limits (less :data:`TORQUE_MARGIN_FRACTION` and
:data:`JOINT_MARGIN_RAD`; a joint that starts past its limit, which no plan can change,
may not go farther out). Once the last reference is held, the simulation ends at the
first sample boundary inside the :class:`~refgov.governor.terminal.TerminalSet` of that
reference: from there holding it keeps every limit for ever. A plan that reaches neither
within the horizon, or breaks a limit, is not certified.

A certificate stays valid one sample on (:meth:`Certificate.shifted`): the plan's next
references, from the simulated state a sample later. It covers the measured state when
that is the simulated one (:meth:`Certificate.covers`: to :data:`MATCH_TOL` plus the
declared measurement noise, inside the envelope of the plants it was simulated on), or,
once in the terminal set, when the measured state is in it.

The simulation is done sample by sample: :meth:`Certifier.certify` is a generator that
announces each sample before simulating it, so that a budgeted governor can spread it
over its steps (:mod:`refgov.governor.budget`).
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.governor.budget import Work
from refgov.governor.terminal import TerminalSet
from refgov.pd import PDGains, PDLayer, PDMode

__all__ = [
    "JOINT_MARGIN_RAD",
    "MATCH_TOL",
    "TORQUE_MARGIN_FRACTION",
    "Certificate",
    "Certification",
    "Certifier",
]

JOINT_MARGIN_RAD = 1e-5
"""A certified plan keeps every joint this far inside its limit at every physics step."""

TORQUE_MARGIN_FRACTION = 1e-5
"""A certified plan keeps this fraction of every torque limit free at every physics step."""

BRAKE_SAMPLES = 20
"""Samples of the braking tail, at most, after the horizon (the plan's own samples)."""

BRAKE_RATE_1_S = 10.0
"""The braking tail's deceleration rate, 1/s, at most: its reference
r = q + ((Kd - rate) / Kp) qd, set from the state at each sample's start, makes the PD's
command Kp (r - q) - Kd qd = -rate qd at that instant."""

BRAKE_TORQUE_SHARE = 0.8
"""The braking rate is lowered until M(q) rate qd, with the bias and friction at that
state, uses at most this share of every torque limit."""

MATCH_TOL = 1e-9
"""A measured state this close (rad, rad/s) to the simulated one is the simulated one:
the plant and the certifier step the same model the same way."""


@dataclass(frozen=True)
class Certificate:
    """A certified plan: its references and the states its simulations pass through.

    Attributes:
        refs: (L, n) the reference of each sample from now, the last held for ever.
        states: (P, S + 1, nx) the simulated state at each sample boundary (from now)
            on each of the P plants, up to the terminal one; None for a plan the
            terminal sets certify without a simulation
            (:meth:`~refgov.governor.terminal.TerminalSet.chain`).
        terminal: the boundary from which the state is in the terminal set (S at issue).
        noise: (nx,) how far the measured state may lie from the simulated one (the
            declared noise's SIGMAS standard deviations).
    """

    refs: np.ndarray
    states: np.ndarray | None
    terminal: int
    noise: np.ndarray

    @property
    def reference(self) -> np.ndarray:
        """The reference of the sample now."""
        return self.refs[0]

    @property
    def final(self) -> np.ndarray:
        """The reference held for ever."""
        return self.refs[-1]

    def shifted(self) -> Certificate:
        """The same plan one sample on."""
        refs = self.refs[1:] if len(self.refs) > 1 else self.refs
        states = self.states
        if states is not None:
            states = states[:, 1:] if states.shape[1] > 1 else states
        return replace(self, refs=refs, states=states, terminal=max(self.terminal - 1, 0))

    def moves(self, r_prev: np.ndarray, count: int) -> np.ndarray:
        """The plan as ``count`` increments from ``r_prev`` (the last ones zero), (count n,)."""
        n = r_prev.size
        refs = np.vstack([self.refs[:count], np.repeat(self.refs[-1:], count, axis=0)])[:count]
        steps = np.diff(np.vstack([r_prev[None, :], refs]), axis=0)
        return steps.reshape(count * n)

    def covers(self, x: np.ndarray, terminal: TerminalSet) -> bool:
        """Whether the certificate holds from the measured state ``x``: the simulated
        state (to the tolerance) while the simulation is ahead, else (or when that fails)
        the terminal sets' chain from ``x``."""
        if self.states is not None and self.terminal > 0:
            now = self.states[:, 0]  # (P, nx)
            tol = MATCH_TOL + self.noise
            if np.all(x >= now.min(axis=0) - tol) and np.all(x <= now.max(axis=0) + tol):
                return True
        return terminal.chain(x, self.refs)


@dataclass(frozen=True)
class Certification:
    """What a certification found.

    Attributes:
        certificate: the certificate, or None when the plan is not certified.
        reason: why not ("" when certified).
        sample: the first sample that broke a limit (None otherwise).
        outputs: per plant (the nominal first, then the members in their order), (m, 2n,
            S) its joint angles and PD torques without their Coulomb term at every
            physics step of the S samples simulated along the plan (its references, then
            its last one held; the braking tail left out): what the prediction's rows
            model, for the governor to correct its models.
        simulated: physics steps simulated.
    """

    certificate: Certificate | None
    reason: str
    sample: int | None
    outputs: tuple[np.ndarray, ...]
    simulated: int


@dataclass(eq=False)
class _Plant:
    """One plant the certifier simulates: its model and data, and the PD's own."""

    model: mujoco.MjModel
    data: mujoco.MjData
    ctrl_model: mujoco.MjModel | None = None
    ctrl_data: mujoco.MjData | None = None


@dataclass(eq=False)
class Certifier:
    """Certifies plans on the nominal model and on other plants (module docstring).

    Attributes:
        arm: the governor's nominal arm.
        gains: the PD gains.
        mode: the PD's mode (the terminal set's argument needs ``physics``).
        coulomb_deadband: the PD's Coulomb dead band, rad/s.
        terminal: the terminal sets of the nominal model.
        substeps: physics steps per sample.
        horizon: most samples simulated.
        plants: other plants to certify on (the uncertainty set's member vertices).
        noise: (nx,) the declared measurement noise's SIGMAS standard deviations.
    """

    arm: Arm
    gains: PDGains
    mode: PDMode
    coulomb_deadband: float
    terminal: TerminalSet
    substeps: int
    horizon: int
    plants: list[Arm] = field(default_factory=list)
    noise: np.ndarray | None = None

    def __post_init__(self) -> None:
        arm = self.arm
        self._pd = PDLayer(arm, self.gains, self.mode, coulomb_deadband=self.coulomb_deadband)
        nominal = arm.new_model()
        self._plants = [_Plant(nominal, mujoco.MjData(nominal))]
        for plant in self.plants:
            model, ctrl = plant.new_model(), arm.new_model()
            self._plants.append(_Plant(model, mujoco.MjData(model), ctrl, mujoco.MjData(ctrl)))
        self._zero = np.zeros(arm.n)
        self._mass = np.zeros((nominal.nv, nominal.nv))
        self._direct = bool(
            np.array_equal(arm.qpos_ids, np.arange(nominal.nq))
            and np.array_equal(arm.dof_ids, np.arange(nominal.nv))
            and np.array_equal(arm.actuator_ids, np.arange(nominal.nu))
            and nominal.nq == nominal.nv == nominal.nu == arm.n
            and np.all(arm.gear == 1.0)
        )
        self._q_hi = arm.joint_limits_rad[:, 1] - JOINT_MARGIN_RAD
        self._q_lo = arm.joint_limits_rad[:, 0] + JOINT_MARGIN_RAD
        self._tau = arm.torque_limits_nm * (1.0 - TORQUE_MARGIN_FRACTION)
        if self.noise is None:
            self.noise = np.zeros(2 * arm.n)

    @property
    def noise_sigmas(self) -> np.ndarray:
        """(nx,) the declared measurement noise the certificates allow for."""
        return self.noise if self.noise is not None else np.zeros(2 * self.arm.n)

    def certify(
        self,
        x0: np.ndarray,
        refs: np.ndarray,
        members: list[int] | None = None,
        collect: int = 0,
    ) -> Generator[Work, None, Certification]:
        """Simulate ``refs`` (L, n) from ``x0``, then the braking tail, on the plants
        ``members`` (0 the nominal, k the k-th of :attr:`plants`; default all), one
        sample at a time (each announced as :class:`~refgov.governor.budget.Work`, one
        unit per plant, before it is simulated); the :class:`Certification` is the
        generator's return value. With ``collect`` > 0, a plan that breaks a limit is
        simulated on along itself (its last reference held) for that many samples past
        the first broken one, within the horizon, so that its outputs cover the samples
        after it too. No references (L = 0):
        the braking tail from the start.

        After the plan's L samples it holds the plan's last reference, as the plan does,
        until every plant's state is in that reference's terminal set; at the horizon
        without, it brakes for :data:`BRAKE_SAMPLES` samples at most: each holds the
        braking reference (:meth:`brake`) of the nominal plant's state at its start,
        until the states are in the terminal set of the braking reference."""
        arm = self.arm
        n, m = arm.n, self.substeps
        refs = np.asarray(refs, dtype=float).reshape(-1, n)
        plants = self._plants if members is None else [self._plants[p] for p in members]
        noise = self.noise_sigmas
        outputs: list[list[np.ndarray]] = [[] for _ in plants]
        simulated = 0
        if len(refs) and len(plants) == 1 and self.terminal.chain(x0, refs):  # no simulation
            return Certification(
                Certificate(refs.copy(), None, 0, noise), "", None, _stack(outputs, m, n), 0
            )
        states = np.empty((len(plants), self.horizon + BRAKE_SAMPLES + 1, 2 * n))
        for p, plant in enumerate(plants):
            self._start(plant, x0)
            states[p, 0] = x0
        # a joint already past its limit (an arm started there) may not go farther out
        lim = self.arm.joint_limits_rad
        with np.errstate(invalid="ignore"):
            self._q_hi = np.fmax(lim[:, 1] - JOINT_MARGIN_RAD, x0[:n])
            self._q_lo = np.fmin(lim[:, 0] + JOINT_MARGIN_RAD, x0[:n])
        used: list[np.ndarray] = []
        braking = not len(refs)  # no plan: brake from the start
        failure: tuple[str, int] | None = None  # the first broken limit, when collecting
        end = self.horizon + BRAKE_SAMPLES
        for i in range(end + 1):
            if failure is not None and i >= min(self.horizon, failure[1] + 1 + collect):
                break
            if i >= len(refs) and failure is None:  # past the plan: hold for ever if safe
                now = states[:, i]
                if used and not braking and all(self.terminal.contains(xp, used[-1]) for xp in now):
                    return self._issue(used, states, i, noise, outputs, simulated)
                braking = braking or i >= self.horizon
                ref = used[-1] if used else x0[:n]
                if braking:
                    ref = self.brake(plants[0], now[0])
                    if all(self.terminal.contains(xp, ref) for xp in now):
                        return self._issue([*used, ref], states, i, noise, outputs, simulated)
            else:
                ref = refs[min(i, len(refs) - 1)]
            if i == end:
                break
            yield Work("sample", len(plants))
            used.append(ref)
            for p, plant in enumerate(plants):
                q, tau, coulomb, x_end = self._sample(plant, ref)
                simulated += m
                states[p, i + 1] = x_end
                if not braking:
                    outputs[p].append(np.concatenate((q, tau - coulomb), axis=1))
                broken = self._broken(q, tau) if failure is None else ""
                if broken and not collect:
                    return Certification(None, broken, i, _stack(outputs, m, n), simulated)
                if broken:
                    failure = (broken, i)
        if failure is not None:
            return Certification(None, failure[0], failure[1], _stack(outputs, m, n), simulated)
        return Certification(
            None,
            f"not in a terminal set after {end} samples",
            None,
            _stack(outputs, m, n),
            simulated,
        )

    def advance(
        self, x0: np.ndarray, refs: np.ndarray, samples: int
    ) -> Generator[Work, None, np.ndarray]:
        """The nominal plant's state ``samples`` samples on from ``x0`` under the plan
        ``refs`` (L, n; the last held), announcing each sample."""
        plant = self._plants[0]
        self._start(plant, x0)
        x = np.asarray(x0, dtype=float)
        for i in range(samples):
            yield Work("sample")
            _, _, _, x = self._sample(plant, refs[min(i, len(refs) - 1)])
        return x

    def _issue(
        self,
        used: list[np.ndarray],
        states: np.ndarray,
        i: int,
        noise: np.ndarray,
        outputs: list[list[np.ndarray]],
        simulated: int,
    ) -> Certification:
        """The certification of a plan whose references ``used`` reach, at boundary
        ``i``, a state from which holding the last keeps every limit."""
        n, m = self.arm.n, self.substeps
        certificate = Certificate(
            refs=np.asarray(used), states=states[:, : i + 1].copy(), terminal=i, noise=noise
        )
        return Certification(certificate, "", None, _stack(outputs, m, n), simulated)

    def brake(self, plant: _Plant, x: np.ndarray) -> np.ndarray:
        """The braking reference at state ``x`` (``plant``'s data, after a sample):
        r = q + ((Kd - rate) / Kp) qd, the rate :data:`BRAKE_RATE_1_S` or lower, so that
        the torque of the deceleration, M(q) rate qd plus the bias and friction, keeps
        :data:`BRAKE_TORQUE_SHARE` of every limit."""
        arm = self.arm
        n = arm.n
        q, qd = x[:n], x[n:]
        model, data = plant.model, plant.data
        if plant.ctrl_model is not None and plant.ctrl_data is not None:
            model, data = plant.ctrl_model, plant.ctrl_data  # the PD's own model
            data.qpos[arm.qpos_ids] = q
            data.qvel[arm.dof_ids] = qd
        mujoco.mj_fwdPosition(model, data)
        mujoco.mj_fwdVelocity(model, data)
        mujoco.mj_fullM(model, data, self._mass)
        dof = arm.dof_ids
        push = np.abs(self._mass[np.ix_(dof, dof)] @ qd)
        room = BRAKE_TORQUE_SHARE * arm.torque_limits_nm - np.abs(data.qfrc_bias[dof])
        room = room - arm.coulomb_nm - np.abs(arm.viscous_nms * qd)
        with np.errstate(divide="ignore", invalid="ignore"):
            rates = np.where(push > 0.0, np.maximum(room, 0.0) / push, np.inf)
        rate = float(np.clip(rates.min(), 0.0, BRAKE_RATE_1_S))
        kp, kd = self.gains.kp, self.gains.kd
        return q + ((kd - rate) / kp) * qd

    def _start(self, plant: _Plant, x0: np.ndarray) -> None:
        arm, n = self.arm, self.arm.n
        mujoco.mj_resetData(plant.model, plant.data)
        plant.data.qpos[arm.qpos_ids] = x0[:n]
        plant.data.qvel[arm.dof_ids] = x0[n:]

    def _broken(self, q: np.ndarray, tau: np.ndarray) -> str:
        """'' when every physics step keeps its limits, else which one broke."""
        over_q = np.maximum(q - self._q_hi, self._q_lo - q)
        over_tau = np.abs(tau) - self._tau
        if np.any(over_q > 0.0):
            j = int(np.argmax(over_q.max(axis=0)))
            return f"{self.arm.joint_names[j]} {float(over_q[:, j].max()):.3g} rad past its limit"
        if np.any(over_tau > 0.0):
            j = int(np.argmax(over_tau.max(axis=0)))
            return f"{self.arm.joint_names[j]} torque {float(over_tau[:, j].max()):.3g} N m over"
        return ""

    def _sample(
        self, plant: _Plant, ref: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One sample holding ``ref``: the joint angles (m, n), the commanded torques
        (m, n) and their Coulomb term (m, n) at each physics step, and the end state."""
        arm, pd = self.arm, self._pd
        n, m = arm.n, self.substeps
        model, data = plant.model, plant.data
        cmodel, cdata = plant.ctrl_model, plant.ctrl_data
        pd.set_reference(ref, self._zero, self._zero)
        q = np.empty((m, n))
        qd = np.empty((m, n))
        tau = np.empty((m, n))
        step1, step2, torque = mujoco.mj_step1, mujoco.mj_step2, pd.torque
        if cmodel is None and self._direct:  # every DoF an actuated joint in order, unit gear
            qpos, qvel, ctrl = data.qpos, data.qvel, data.ctrl
            for j in range(m):
                step1(model, data)
                q[j] = qpos
                qd[j] = qvel
                tau[j] = ctrl[:] = torque(model, data)
                step2(model, data)
        else:
            qpos_ids, dof_ids = arm.qpos_ids, arm.dof_ids
            act, gear = arm.actuator_ids, arm.gear
            for j in range(m):
                step1(model, data)
                q[j] = data.qpos[qpos_ids]
                qd[j] = data.qvel[dof_ids]
                if cmodel is not None and cdata is not None:  # the PD on its own model
                    cdata.qpos[:] = data.qpos
                    cdata.qvel[:] = data.qvel
                    mujoco.mj_fwdPosition(cmodel, cdata)
                    mujoco.mj_fwdVelocity(cmodel, cdata)
                    tau[j] = torque(cmodel, cdata)
                else:
                    tau[j] = torque(model, data)
                data.ctrl[act] = tau[j] / gear
                step2(model, data)
        band = pd.coulomb_deadband
        coulomb = arm.coulomb_nm * np.where(np.abs(qd) > band, np.sign(qd), 0.0)
        end = np.concatenate((data.qpos[arm.qpos_ids], data.qvel[arm.dof_ids]))
        return q, tau, coulomb, end


def _stack(outputs: list[list[np.ndarray]], m: int, n: int) -> tuple[np.ndarray, ...]:
    """Per plant, (m, 2n, S) of its samples' (m, 2n) outputs."""
    return tuple(
        np.stack(samples, axis=2) if samples else np.zeros((m, 2 * n, 0)) for samples in outputs
    )
