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
from refgov.collision import CollisionPairs
from refgov.governor.budget import Work
from refgov.governor.terminal import TerminalSet
from refgov.pd import PDGains, PDLayer, PDMode

__all__ = [
    "JOINT_MARGIN_RAD",
    "MATCH_TOL",
    "TORQUE_MARGIN_FRACTION",
    "VELOCITY_MARGIN_FRACTION",
    "Certificate",
    "Certification",
    "Certifier",
]

JOINT_MARGIN_RAD = 1e-5
"""A certified plan keeps every joint this far inside its limit at every physics step."""

TORQUE_MARGIN_FRACTION = 1e-5
"""A certified plan keeps this fraction of every torque limit free at every physics step."""

VELOCITY_MARGIN_FRACTION = 1e-5
"""A certified plan keeps this fraction of every joint speed limit free at every step."""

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
        velocity_limit: (n,) the joint speed limits, rad/s (inf: none); None: none.
        collision: the geom pairs that must stay ``min_distance_m`` apart; None: none.
        min_distance_m: the minimum distance between them, m.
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
    velocity_limit: np.ndarray | None = None
    collision: CollisionPairs | None = None
    min_distance_m: float = 0.0

    def __post_init__(self) -> None:
        arm = self.arm
        self._pd = PDLayer(arm, self.gains, self.mode, coulomb_deadband=self.coulomb_deadband)
        nominal = self._watched(arm.new_model())
        self._plants = [_Plant(nominal, mujoco.MjData(nominal))]
        for plant in self.plants:
            model, ctrl = self._watched(plant.new_model()), arm.new_model()
            self._plants.append(_Plant(model, mujoco.MjData(model), ctrl, mujoco.MjData(ctrl)))
        self._qd_max = (
            None
            if self.velocity_limit is None
            else np.asarray(self.velocity_limit, dtype=float) * (1.0 - VELOCITY_MARGIN_FRACTION)
        )
        pairs = [] if self.collision is None else self.collision.pairs.tolist()
        self._pairs = {(int(a), int(b)): k for k, (a, b) in enumerate(pairs)}
        ngeom = arm.model.ngeom
        self._pair_of = np.full((ngeom, ngeom), -1, dtype=int)  # (g1 < g2) -> pair
        for (a, b), k in self._pairs.items():
            self._pair_of[a, b] = k
        self._floor = np.full(len(pairs), self.min_distance_m)  # this certification's
        self._floor_max = self.min_distance_m
        self._first = False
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
    def extra_limits(self) -> bool:
        """Whether it checks joint speeds or distances between geoms too."""
        return self._qd_max is not None or bool(self._pairs)

    def _watched(self, model: mujoco.MjModel) -> mujoco.MjModel:
        """``model`` with every pair closer than the minimum distance in its contacts
        (module docstring); ``model`` itself without collision checking."""
        if self.collision is None or not len(self.collision):
            return model
        d = self.min_distance_m
        model.geom_gap[:] += d
        model.pair_gap[:] += d
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
        return model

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
        self._floor[:] = self.min_distance_m  # lowered below for pairs that start closer
        self._floor_max = self.min_distance_m
        self._first = True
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
                q, qd, tau, coulomb, x_end, near = self._sample(plant, ref)
                simulated += m
                states[p, i + 1] = x_end
                if not braking:
                    outputs[p].append(np.concatenate((q, tau - coulomb), axis=1))
                broken = self._broken(q, tau, qd, near) if failure is None else ""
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
            x = self._sample(plant, refs[min(i, len(refs) - 1)])[4]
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

    def _broken(self, q: np.ndarray, tau: np.ndarray, qd: np.ndarray, near: str = "") -> str:
        """'' when every physics step keeps its limits, else which one broke (``near``:
        the sample's closest pair under the minimum distance, from :meth:`_sample`)."""
        over_q = np.maximum(q - self._q_hi, self._q_lo - q)
        over_tau = np.abs(tau) - self._tau
        if np.any(over_q > 0.0):
            j = int(np.argmax(over_q.max(axis=0)))
            return f"{self.arm.joint_names[j]} {float(over_q[:, j].max()):.3g} rad past its limit"
        if np.any(over_tau > 0.0):
            j = int(np.argmax(over_tau.max(axis=0)))
            return f"{self.arm.joint_names[j]} torque {float(over_tau[:, j].max()):.3g} N m over"
        if self._qd_max is not None:
            over_qd = np.abs(qd) - self._qd_max
            if np.any(over_qd > 0.0):
                j = int(np.argmax(over_qd.max(axis=0)))
                return (
                    f"{self.arm.joint_names[j]} {float(over_qd[:, j].max()):.3g} rad/s over its "
                    "speed limit"
                )
        return near

    def _near(self, data: mujoco.MjData) -> tuple[float, int]:
        """(the largest shortfall under its floor, its pair) over the contacts of the
        last collision detection: a checked pair closer than its floor, or in an acting
        contact; (0, -1) when none. At a certification's first physics step a pair
        already closer than the minimum distance gets its distance there as its floor."""
        contact = data.contact
        dist = contact.dist
        if not self._first and dist.min() >= self._floor_max and contact.exclude.all():
            return 0.0, -1  # every contact in the gap and beyond every floor: none short
        g1, g2 = contact.geom1, contact.geom2
        pair = self._pair_of[np.minimum(g1, g2), np.maximum(g1, g2)]
        watched = pair >= 0
        if not watched.any():
            return 0.0, -1
        pair, dist = pair[watched], dist[watched]
        if self._first:  # pairs that start closer may not get closer
            np.minimum.at(self._floor, pair, dist)
            self._floor_max = float(self._floor.max())
        short = self._floor[pair] - dist
        acting = contact.exclude[watched] == 0  # the geoms touch
        short = np.where(acting, np.maximum(short, 1e-12), short)
        k = int(np.argmax(short))
        return (float(short[k]), int(pair[k])) if short[k] > 0.0 else (0.0, -1)

    def _sample(
        self, plant: _Plant, ref: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, str]:
        """One sample holding ``ref``: the joint angles and speeds (m, n), the commanded
        torques (m, n) and their Coulomb term (m, n) at each physics step, the end
        state, and '' or the closest pair under the minimum distance."""
        arm, pd = self.arm, self._pd
        n, m = arm.n, self.substeps
        model, data = plant.model, plant.data
        cmodel, cdata = plant.ctrl_model, plant.ctrl_data
        pd.set_reference(ref, self._zero, self._zero)
        q = np.empty((m, n))
        qd = np.empty((m, n))
        tau = np.empty((m, n))
        step1, step2, torque = mujoco.mj_step1, mujoco.mj_step2, pd.torque
        watch = bool(self._pairs)  # the distances: MuJoCo's contacts within the gap
        worst, which = 0.0, -1
        if cmodel is None and self._direct and not watch:  # every DoF an actuated joint, unit gear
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
                if watch and data.ncon:
                    short, pair = self._near(data)
                    if short > worst:
                        worst, which = short, pair
                self._first = False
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
        near = ""
        if which >= 0 and self.collision is not None:
            near = (
                f"{self.collision.pair_names(which)} {worst:.3g} m closer than "
                f"{self.min_distance_m:g} m"
            )
        return q, qd, tau, coulomb, end, near


def _stack(outputs: list[list[np.ndarray]], m: int, n: int) -> tuple[np.ndarray, ...]:
    """Per plant, (m, 2n, S) of its samples' (m, 2n) outputs."""
    return tuple(
        np.stack(samples, axis=2) if samples else np.zeros((m, 2 * n, 0)) for samples in outputs
    )
