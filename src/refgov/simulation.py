"""Run a scenario end to end: the Python API that ``refgov run`` is a thin layer over.

>>> from refgov.simulation import RunConfig, run
>>> result = run(RunConfig("pd-unconstrained", duration_s=1.0))
>>> result.metrics["peak_commanded_torque_nm"]   # doctest: +SKIP

Timing: the physics step h comes from the model (1 ms for the paper's arm). The layer
above the PD (the desired trajectory, or the governor) updates the PD's reference every
``sample_time_s`` = Ts (0.05 s) and the PD holds it in between. Row k of every array is
the state at t_k = k h, the torque commanded for the step [t_k, t_k + h] and the
reference held during it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from refgov.arm import DEFAULT_MODEL, Arm, load_arm, varied_arm
from refgov.defaults import (
    PAPER_DEFAULTS,
    PAPER_INITIAL_RAD,
    PAPER_TARGET_RAD,
    VECTOR_FIELDS,
    resolve,
)
from refgov.errors import ConfigError
from refgov.metrics import compute_metrics
from refgov.pd import COULOMB_DEADBAND_RAD_S, PDGains, PDLayer, PDMode
from refgov.plant import Plant, control_callback
from refgov.reference import Quintic, Reference, Step
from refgov.scenarios import Scenario, get_scenario
from refgov.validation import check_integrator, check_start

__all__ = ["PAPER_INITIAL_RAD", "PAPER_TARGET_RAD", "RunConfig", "RunResult", "run", "validate"]


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a run. Same config, same result.

    ``None`` in ``target_rad``, ``initial_rad``, ``kp``, ``kd``, ``psi`` or ``lam`` means
    the arm's default (:mod:`refgov.defaults`), resolved when the run meets its arm; on the
    default model (the paper's arm) they are the paper's values, filled in at once. One
    gain or weight is used for every joint. :attr:`RunResult.config` is resolved.

    Attributes:
        scenario: a name from :data:`refgov.scenarios.SCENARIOS`.
        target_rad: goal joint angles q_d (paper: [1, 1]).
        initial_rad: rest position at t = 0 (paper: [0, 0]).
        duration_s: simulated time.
        model: MJCF file (path, or name under ``models/``).
        keyframe: take the initial pose from this keyframe of the model.
        reference: ``"step"`` (paper eq. 10) or ``"quintic"`` (Corke's jtraj).
        quintic_time_s: duration of the quintic, when ``reference == "quintic"``.
        sample_time_s: Ts, the period of the layer above the PD.
        pd_mode: ``"physics"`` (PD at every physics step) or ``"zoh"`` (torque held over Ts).
        kp, kd: PD gains (paper: diag(450, 60), diag(10, 0.7)).
        solver: qpsolvers backend of the governor.
        horizon: Np, governor prediction horizon in samples.
        control_horizon: Nu, number of free reference increments.
        psi, lam: governor weights on tracking error and on increments (per sample).
        max_increment_rad: bound on each reference increment |delta r|, rad per sample;
            None picks the scenario's default (:func:`refgov.governor.increment_bound`).
        plant_inertia_scale: the plant's link masses/inertias (and armature) times this
            factor, against the nominal model that the PD layer and the governor use.
        payload_kg: a point mass at the tool tip of the plant only.
        noise_q_rad, noise_qd_rad_s: standard deviations of Gaussian noise on the state
            that the layer above the PD measures (the PD reads its own encoders).
        seed: seed of the measurement noise.
        prediction: the governor's prediction: ``"nsl"`` (MPC-NSL: nonlinear free
            response, moves linearised along it, the applied sample verified; default)
            or ``"point"`` (one linearisation at the current state for the whole horizon).
        deadline_ms: the governor's real-time budget per step, ms; None (default) for
            none. A step that would exceed it applies its best fallback and is counted.
        robust: the uncertainty set the governor keeps its limits for: an
            :class:`refgov.governor.uncertainty.UncertaintySet`, its ``--robust`` text
            (``"inertia=0.7:1.3,payload=0:1,noise_q=5e-4"``) or a dict of its fields; None
            (default): the nominal governor.
        extra: advanced settings (e.g. ``disturbance_gain`` of the governor).
    """

    scenario: str = "pd-unconstrained"
    target_rad: tuple[float, ...] | None = None
    initial_rad: tuple[float, ...] | None = None
    duration_s: float = 5.0
    model: str = DEFAULT_MODEL
    reference: str = "step"
    quintic_time_s: float = 2.0
    sample_time_s: float = 0.05
    pd_mode: str = "physics"
    kp: tuple[float, ...] | None = None
    kd: tuple[float, ...] | None = None
    solver: str = "clarabel"
    horizon: int = 60
    control_horizon: int = 4
    psi: tuple[float, ...] | None = None
    lam: tuple[float, ...] | None = None
    max_increment_rad: float | None = None
    plant_inertia_scale: float = 1.0
    payload_kg: float = 0.0
    noise_q_rad: float = 0.0
    noise_qd_rad_s: float = 0.0
    seed: int = 0
    prediction: str = "nsl"
    deadline_ms: float | None = None
    robust: Any = None
    extra: dict[str, Any] = field(default_factory=dict)
    keyframe: str | None = None

    def __post_init__(self) -> None:
        get_scenario(self.scenario)
        if self.keyframe is not None and not (isinstance(self.keyframe, str) and self.keyframe):
            raise ConfigError(f"keyframe {self.keyframe!r}: expected a keyframe name")
        paper = self.model == DEFAULT_MODEL
        for name in VECTOR_FIELDS:
            value = getattr(self, name)
            if value is None:
                if not paper or (name == "initial_rad" and self.keyframe is not None):
                    continue  # the arm's default, resolved against the arm
                value = PAPER_DEFAULTS[name]
            try:
                arr = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(f"{name}={value!r}: expected a sequence of numbers") from None
            if not arr or not all(np.isfinite(arr)):
                raise ConfigError(f"{name}={value!r}: expected finite numbers")
            object.__setattr__(self, name, arr)
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration {self.duration_s!r}: expected a positive time in s")
        if not (np.isfinite(self.sample_time_s) and self.sample_time_s > 0):
            raise ConfigError(f"sample time {self.sample_time_s!r}: expected a positive time in s")
        if self.reference not in ("step", "quintic"):
            raise ConfigError(f"reference {self.reference!r}: expected 'step' or 'quintic'")
        if self.pd_mode not in {m.value for m in PDMode}:
            raise ConfigError(f"pd_mode {self.pd_mode!r}: expected 'physics' or 'zoh'")
        if not (np.isfinite(self.quintic_time_s) and self.quintic_time_s > 0):
            raise ConfigError(
                f"quintic time {self.quintic_time_s!r}: expected a positive time in s"
            )
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ConfigError(f"horizon {self.horizon!r}: expected a positive integer")
        if (
            int(self.control_horizon) != self.control_horizon
            or not 1 <= self.control_horizon <= self.horizon
        ):
            raise ConfigError(
                f"control horizon {self.control_horizon!r}: "
                f"expected an integer in [1, {self.horizon}]"
            )
        for name in ("noise_q_rad", "noise_qd_rad_s", "payload_kg"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}={value!r}: expected a non-negative number")
        if not (np.isfinite(self.plant_inertia_scale) and self.plant_inertia_scale > 0):
            raise ConfigError(
                f"plant_inertia_scale={self.plant_inertia_scale!r}: expected a positive factor"
            )
        if (
            isinstance(self.seed, bool)
            or not isinstance(self.seed, int | np.integer)
            or self.seed < 0
        ):
            raise ConfigError(f"seed={self.seed!r}: expected a non-negative integer")
        from refgov.governor.uncertainty import UncertaintySet

        object.__setattr__(self, "robust", UncertaintySet.coerce(self.robust))
        if self.prediction not in ("nsl", "point"):
            raise ConfigError(f"prediction {self.prediction!r}: expected 'nsl' or 'point'")
        if self.deadline_ms is not None and not (
            np.isfinite(self.deadline_ms) and self.deadline_ms > 0
        ):
            raise ConfigError(f"deadline {self.deadline_ms!r} ms: expected a positive time in ms")
        if self.max_increment_rad is not None and not (
            np.isfinite(self.max_increment_rad) and self.max_increment_rad > 0
        ):
            raise ConfigError(
                f"max increment {self.max_increment_rad!r}: expected a positive angle in rad"
            )

    @property
    def scenario_spec(self) -> Scenario:
        return get_scenario(self.scenario)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (written as ``config.json``)."""
        d = asdict(self)
        d["robust"] = None if self.robust is None else self.robust.to_dict()
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


class Supervisor(Protocol):
    """The layer above the PD: called every Ts with the measured state."""

    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the PD reference (q_ref rad, qd_ref rad/s, qdd_ref rad/s^2)."""
        ...

    def summary(self) -> dict[str, Any] | None:
        """The ``governor`` entry of ``metrics.json`` (None for no governor)."""
        ...


@dataclass
class TrajectorySupervisor:
    """No governor: the PD is handed the desired trajectory itself, sampled every Ts."""

    reference: Reference

    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.reference.sample(t_s)

    def summary(self) -> dict[str, Any] | None:
        return None


@dataclass
class RunResult:
    """A finished run: per-physics-step arrays (SI units), metrics and provenance.

    Arrays (row k at t_k = k h): ``t`` (T,), and (T, n): ``q``, ``qd``, ``q_ref``,
    ``tau_cmd`` (PD output), ``tau_applied`` (after saturation), ``target`` (q_d(t)).
    """

    config: RunConfig
    arm: Arm
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_ref: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    target: np.ndarray
    metrics: dict[str, Any]
    supervisor: Any = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The ``trajectory.npz`` contract."""
        return {
            "t": self.t,
            "q": self.q,
            "qd": self.qd,
            "q_ref": self.q_ref,
            "tau_cmd": self.tau_cmd,
            "tau_applied": self.tau_applied,
            "target": self.target,
        }


def _reference(config: RunConfig, n: int) -> Reference:
    goal = np.asarray(config.target_rad)
    initial = np.asarray(config.initial_rad)
    for name, vec in (("target", goal), ("initial", initial)):
        if vec.size != n:
            raise ConfigError(
                f"{name} {vec.tolist()} has {vec.size} angles: expected {n} (one per joint)"
            )
    if config.reference == "quintic":
        return Quintic(initial, goal, config.quintic_time_s)
    return Step(initial, goal)


def build_supervisor(config: RunConfig, arm: Arm, reference: Reference) -> Supervisor:
    """The layer above the PD for this scenario."""
    spec = config.scenario_spec
    if spec.governor is None:
        return TrajectorySupervisor(reference)
    if spec.governor == "erg":
        from refgov.baselines import erg

        return erg(config, arm, reference)
    from refgov.governor import build_governor

    return build_governor(config, arm, reference)


def validate(config: RunConfig, arm: Arm) -> tuple[Reference, int, int]:
    """Check ``config`` against ``arm``; returns (reference, substeps per Ts, steps).

    The arm's defaults are resolved first (:func:`refgov.defaults.resolve`).

    Raises:
        ConfigError: a vector has the wrong joint count, the keyframe is unknown, the
            start is beyond an enforced joint limit, Ts is not a whole number of physics
            steps, the run is shorter than two steps, or the governor's settings do not
            fit the arm (including an integrator it cannot linearise; the ERG's settings).
    """
    config = resolve(config, arm)
    reference = _reference(config, arm.n)
    check_start(arm, config.initial_rad or ())
    h = arm.timestep_s
    substeps = config.sample_time_s / h
    if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
        raise ConfigError(
            f"sample time {config.sample_time_s} s is not a whole number of physics steps of {h} s"
        )
    steps = round(config.duration_s / h)
    if steps < 2:
        raise ConfigError(f"duration {config.duration_s} s: expected at least two physics steps")
    if config.scenario_spec.governor == "erg":
        from refgov.baselines.explicit_governor import check_config

        check_config(config)
    elif config.scenario_spec.governor is not None:
        from refgov.governor.solver import check_solver

        check_solver(config.solver)
        check_integrator(arm)
    return reference, round(substeps), steps


SupervisorFactory = Callable[[RunConfig, Arm, Reference], Supervisor]


def run(
    config: RunConfig,
    arm: Arm | None = None,
    *,
    supervisor: SupervisorFactory | None = None,
    label: str | None = None,
) -> RunResult:
    """Simulate ``config`` and return the arrays and metrics (writes no file).

    Args:
        config: the settings (the arm's defaults are resolved first; the result carries
            the resolved config).
        arm: the nominal arm (compiled from ``config.model`` when None). The PD layer and
            the governor use it; the plant is the same arm unless ``config`` varies it.
        supervisor: build a different layer above the PD (e.g. a baseline governor)
            instead of the scenario's own; it is called as ``factory(config, arm, ref)``.
        label: the method's name in ``metrics.json`` (``method``); default the scenario.
    """
    arm = arm if arm is not None else load_arm(config.model)
    n = arm.n
    config = resolve(config, arm)
    reference, n_sub, steps = validate(config, arm)
    spec = config.scenario_spec
    h = arm.timestep_s
    varied = config.plant_inertia_scale != 1.0 or config.payload_kg > 0
    plant_arm = (
        varied_arm(arm, inertia_scale=config.plant_inertia_scale, payload_kg=config.payload_kg)
        if varied
        else arm
    )
    rng = np.random.default_rng(config.seed)
    noisy = config.noise_q_rad > 0 or config.noise_qd_rad_s > 0

    plant = Plant(
        plant_arm,
        saturate=spec.saturate,
        initial_rad=np.asarray(config.initial_rad),
        controller_arm=arm if varied else None,
    )
    pd = PDLayer(
        arm,
        PDGains(np.array(config.kp), np.array(config.kd)),
        PDMode(config.pd_mode),
        coulomb_deadband=float(config.extra.get("coulomb_deadband_rad_s", COULOMB_DEADBAND_RAD_S)),
    )
    layer = (
        supervisor(config, arm, reference)
        if supervisor is not None
        else build_supervisor(config, arm, reference)
    )

    t = np.arange(steps) * h
    q = np.empty((steps, n))
    qd = np.empty((steps, n))
    q_ref = np.empty((steps, n))
    tau_cmd = np.empty((steps, n))
    tau_applied = np.empty((steps, n))
    data = plant.data
    diverged_at: int | None = None
    qpos_ids, dof_ids = arm.qpos_ids, arm.dof_ids
    act_ids, gear = arm.actuator_ids, arm.gear

    wall0 = time.perf_counter()
    model = plant.model
    # the usual layout (every DoF an actuated joint, in order) needs no index arrays
    contiguous = bool(
        np.array_equal(qpos_ids, np.arange(n))
        and np.array_equal(dof_ids, np.arange(n))
        and np.array_equal(act_ids, np.arange(n))
        and model.nq == model.nv == model.nu == n
    )
    # MjData fields are live views: take them once (the rows below copy their values)
    qpos_v, qvel_v, force_v = data.qpos, data.qvel, data.actuator_force
    with control_callback(plant.pd_callback(pd)):
        for k in range(steps):
            tk = k * h
            if contiguous:
                q[k] = qpos_v
                qd[k] = qvel_v
            else:
                q[k] = data.qpos[qpos_ids]
                qd[k] = data.qvel[dof_ids]
            if k % n_sub == 0:
                qm, qdm = q[k].copy(), qd[k].copy()
                if noisy:
                    qm += rng.normal(0.0, config.noise_q_rad, n)
                    qdm += rng.normal(0.0, config.noise_qd_rad_s, n)
                pd.set_reference(*layer.update(tk, qm, qdm))
                q_ref[k : k + n_sub] = pd.q_ref  # held until the next update
            plant.step()
            tau_cmd[k] = pd.last_torque
            tau_applied[k] = force_v if contiguous else force_v[act_ids]
            if data.time < tk:
                # MuJoCo resets a diverged simulation (bad qacc/ctrl): time goes back to 0.
                diverged_at = k
                break
    wall = time.perf_counter() - wall0
    tau_applied *= gear
    if diverged_at is not None:
        steps = diverged_at + 1
        t, q, qd, q_ref = t[:steps], q[:steps], qd[:steps], q_ref[:steps]
        tau_cmd, tau_applied = tau_cmd[:steps], tau_applied[:steps]
    target = np.array(reference.positions(t))  # own the data (Step returns a view)

    metrics = compute_metrics(
        scenario=config.scenario,
        t=t,
        q=q,
        tau_cmd=tau_cmd,
        tau_applied=tau_applied,
        target=target,
        initial=np.asarray(config.initial_rad),
        goal=np.asarray(config.target_rad),
        joint_limits=arm.joint_limits_rad,
        torque_limits=arm.torque_limits_nm,
        duration_s=config.duration_s,
        wall_s=wall,
        governor=layer.summary(),
    )
    metrics["method"] = label if label is not None else config.scenario
    metrics["diverged"] = diverged_at is not None
    metrics["diverged_at_s"] = None if diverged_at is None else float(t[-1])
    return RunResult(
        config=config,
        arm=arm,
        t=t,
        q=q,
        qd=qd,
        q_ref=q_ref,
        tau_cmd=tau_cmd,
        tau_applied=tau_applied,
        target=target,
        metrics=metrics,
        supervisor=layer,
    )
