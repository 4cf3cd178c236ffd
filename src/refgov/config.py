"""A run's settings: :class:`RunConfig`, its validation, and its resolution against an arm.

This is the configuration layer: it imports the arm and its defaults, never the
simulation or the governor (which both import it). ``refgov.simulation.RunConfig`` is
the same class, re-exported.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from refgov.arm import DEFAULT_MODEL, Arm
from refgov.collision import DEFAULT_MIN_DISTANCE_M
from refgov.defaults import PAPER_DEFAULTS, VECTOR_FIELDS, resolve
from refgov.errors import ConfigError
from refgov.limits import check_given
from refgov.pd import PDMode
from refgov.scenarios import Scenario, get_scenario
from refgov.speed_limits import check_velocity_given
from refgov.uncertainty import UncertaintySet

__all__ = [
    "CONSTRAINED_INCREMENT_RAD",
    "EXTRA_KEYS",
    "PREDICTIONS",
    "UNCONSTRAINED_GUARD_RAD",
    "RunConfig",
    "check_deadline_ms",
    "check_prediction",
    "check_work_budget",
    "increment_bound",
    "resolve",
    "substeps_per_sample",
]

PREDICTIONS = ("nsl", "point")
"""The governor's prediction models. ``"nsl"``: the nonlinear free response, the moves
linearised along it, the applied sample verified (MPC-NSL, the default). ``"point"``: one
linearisation at the current state for the whole horizon (for comparison)."""

EXTRA_KEYS: dict[str, type] = {
    "disturbance_gain": float,
    "closed_form": bool,
    "coulomb_deadband_rad_s": float,
    "peer_implicit_damping": bool,
    "peer_joint_rows": str,
    "peer_max_iter": int,
    "erg_kappa": float,
    "erg_influence_rad": float,
    "erg_smoothing_rad": float,
    "erg_static_margin_rad": float,
}
"""The advanced settings ``RunConfig.extra`` takes, and the type of each:
``disturbance_gain`` (the governor's alpha in v <- v + alpha (x - x_pred), in [0, 1]),
``closed_form`` (skip the solver when the unconstrained minimiser is feasible),
``coulomb_deadband_rad_s`` (the PD's Coulomb dead band, :data:`refgov.pd.COULOMB_DEADBAND_RAD_S`),
the NMPC peers' ``peer_implicit_damping``, ``peer_joint_rows``, ``peer_max_iter``
(:mod:`refgov.peers`), and the explicit reference governor's ``erg_kappa``,
``erg_influence_rad``, ``erg_smoothing_rad``, ``erg_static_margin_rad``
(:mod:`refgov.baselines.explicit_governor`)."""

CONSTRAINED_INCREMENT_RAD = 1.0
"""Default |dr_p| bound of the constrained governor, rad per sample (20 rad/s at the
paper's Ts): a safety rate limit on the reference; on the paper's case the torque rows
bind first."""

UNCONSTRAINED_GUARD_RAD = 2 * np.pi
"""The unconstrained governor's box, rad per sample: a numerical guard that never binds
(qpsolvers sends a QP without any constraint to LSQR, which rejects an ill-conditioned
P). Scenario 3 has no constraints in the QP."""


def check_prediction(value: object) -> None:
    """Raise :class:`ConfigError` unless ``value`` is one of :data:`PREDICTIONS`."""
    if value not in PREDICTIONS:
        expected = " or ".join(repr(p) for p in PREDICTIONS)
        raise ConfigError(f"prediction {value!r}: expected {expected}")


def check_deadline_ms(value: float | None) -> None:
    """Raise :class:`ConfigError` unless ``value`` is None or a positive time in ms."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise ConfigError(f"deadline {value!r} ms: expected a positive time in ms")
    if not (np.isfinite(value) and value > 0):
        raise ConfigError(f"deadline {value!r} ms: expected a positive time in ms")


def check_work_budget(value: object) -> None:
    """Raise :class:`ConfigError` unless ``value`` is None or a whole number of units >= 0."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ConfigError(f"work budget {value!r}: expected a whole number of units >= 0")


def check_extra(extra: object) -> dict[str, Any]:
    """``extra`` as a dict of :data:`EXTRA_KEYS` with values of their types.

    Raises:
        ConfigError: not a dict, an unknown key (naming the known ones), or a value of
            the wrong type.
    """
    if not isinstance(extra, dict):
        raise ConfigError(f"extra={extra!r}: expected a dict of advanced settings")
    out: dict[str, Any] = {}
    for key, value in extra.items():
        kind = EXTRA_KEYS.get(key)
        if kind is None:
            raise ConfigError(f"extra key {key!r}: expected one of {', '.join(sorted(EXTRA_KEYS))}")
        if kind is bool:
            ok = isinstance(value, bool | np.bool_)
        elif kind is int:
            ok = isinstance(value, int | np.integer) and not isinstance(value, bool)
        elif kind is float:
            ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(
                value, bool
            )
            ok = ok and bool(np.isfinite(value))
        else:
            ok = isinstance(value, kind)
        if not ok:
            raise ConfigError(f"extra {key}={value!r}: expected a {kind.__name__}")
        out[key] = kind(value)
    if not 0.0 <= out.get("disturbance_gain", 0.0) <= 1.0:
        raise ConfigError(
            f"extra disturbance_gain={out['disturbance_gain']!r}: expected a number in [0, 1]"
        )
    if out.get("coulomb_deadband_rad_s", 0.0) < 0.0:
        raise ConfigError(
            f"extra coulomb_deadband_rad_s={out['coulomb_deadband_rad_s']!r}: "
            "expected a speed >= 0 in rad/s"
        )
    return out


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
            None picks the scenario's default (:func:`increment_bound`).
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
            none. The planning that does not fit goes on over the next steps, and the
            steps apply the certified plan meanwhile (:mod:`refgov.governor.budget`).
        work_budget: the governor's budget per step in units of work (a QP solve, a
            simulated sample of one plant, a linearisation with its prediction): the
            same code path as ``deadline_ms`` with a deterministic outcome; None for none.
        robust: the uncertainty set the governor keeps its limits for: an
            :class:`refgov.uncertainty.UncertaintySet`, its ``--robust`` text
            (``"inertia=0.7:1.3,payload=0:1,noise_q=5e-4"``) or a dict of its fields; None
            (default): the nominal governor.
        extra: advanced settings, the keys of :data:`EXTRA_KEYS` (e.g.
            ``disturbance_gain`` of the governor); an unknown key is an error.
        torque_limit_nm: joint torque limits, N m (one for all joints or one per joint),
            for a model that states none, or tighter than the model's; never looser
            (refused). None (default): the model's (:mod:`refgov.limits`).
        velocity_limit_rad_s: joint speed limits, rad/s (one for all joints or one per
            joint; inf: none on that joint), kept by the constrained governor at every
            physics step. None (default): the model's custom numeric
            ``refgov_velocity_limit``, else none (:mod:`refgov.speed_limits`).
        min_distance_m: the distance the constrained governor keeps between every geom
            pair the arm can bring into contact (:mod:`refgov.collision`), m.
        collision_constraints: keep that distance (default True, where the model has
            such pairs); False leaves contacts to the plant (they are still measured).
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
    work_budget: int | None = None
    robust: UncertaintySet | str | dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    keyframe: str | None = None
    torque_limit_nm: tuple[float, ...] | None = None
    velocity_limit_rad_s: tuple[float, ...] | None = None
    min_distance_m: float = DEFAULT_MIN_DISTANCE_M
    collision_constraints: bool = True

    def __post_init__(self) -> None:
        get_scenario(self.scenario)
        object.__setattr__(self, "torque_limit_nm", check_given(self.torque_limit_nm))
        object.__setattr__(
            self, "velocity_limit_rad_s", check_velocity_given(self.velocity_limit_rad_s)
        )
        distance = self.min_distance_m
        if isinstance(distance, bool) or not isinstance(distance, int | float | np.floating):
            raise ConfigError(f"min distance {distance!r} m: expected a distance >= 0 in m")
        if not (np.isfinite(distance) and distance >= 0):
            raise ConfigError(f"min distance {distance!r} m: expected a distance >= 0 in m")
        object.__setattr__(self, "min_distance_m", float(distance))
        if not isinstance(self.collision_constraints, bool | np.bool_):
            raise ConfigError(
                f"collision_constraints={self.collision_constraints!r}: expected True or False"
            )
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
        object.__setattr__(self, "robust", UncertaintySet.coerce(self.robust))
        check_prediction(self.prediction)
        check_deadline_ms(self.deadline_ms)
        check_work_budget(self.work_budget)
        if self.max_increment_rad is not None and not (
            np.isfinite(self.max_increment_rad) and self.max_increment_rad > 0
        ):
            raise ConfigError(
                f"max increment {self.max_increment_rad!r}: expected a positive angle in rad"
            )
        object.__setattr__(self, "extra", check_extra(self.extra))

    @property
    def scenario_spec(self) -> Scenario:
        return get_scenario(self.scenario)

    @property
    def uncertainty_set(self) -> UncertaintySet | None:
        """``robust`` as the uncertainty set it is once constructed (``__post_init__``
        reads its text or dict into one), typed as such."""
        robust = self.robust
        return robust if isinstance(robust, UncertaintySet) else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (written as ``config.json``)."""
        d = asdict(self)
        robust = self.uncertainty_set
        d["robust"] = None if robust is None else robust.to_dict()
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def increment_bound(config: RunConfig) -> float:
    """The increment bound in force: the configured one, else the scenario's default."""
    if config.max_increment_rad is not None:
        return float(config.max_increment_rad)
    if config.scenario_spec.governor == "unconstrained":
        return UNCONSTRAINED_GUARD_RAD
    return CONSTRAINED_INCREMENT_RAD


def substeps_per_sample(config: RunConfig, arm: Arm) -> int:
    """Physics steps of ``arm`` per sample Ts of ``config``.

    Raises:
        ConfigError: Ts is not a whole number of the arm's physics steps.
    """
    h = arm.timestep_s
    substeps = config.sample_time_s / h
    if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
        raise ConfigError(
            f"sample time {config.sample_time_s} s is not a whole number of physics steps of {h} s"
        )
    return round(substeps)
