"""The layer above the PD: the :class:`Supervisor` protocol, and the factories that map a
:class:`~refgov.config.RunConfig` onto one (the scenario's governor, or the desired
trajectory itself).

A supervisor is called every Ts with the measured state and returns the PD's reference;
:func:`refgov.simulation.run` takes any :data:`SupervisorFactory` as ``supervisor=``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from refgov.arm import Arm, limited_arm, load_arm
from refgov.baselines import erg
from refgov.config import RunConfig, increment_bound, substeps_per_sample
from refgov.defaults import resolve
from refgov.errors import ConfigError
from refgov.governor import Governor, GovernorSettings
from refgov.pd import COULOMB_DEADBAND_RAD_S
from refgov.reference import Quintic, Reference, Step

__all__ = [
    "Supervisor",
    "SupervisorFactory",
    "TrajectorySupervisor",
    "build_governor",
    "build_supervisor",
    "governor_for",
    "governor_settings",
]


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


SupervisorFactory = Callable[[RunConfig, Arm, Reference], Supervisor]
"""Builds a supervisor for a run: ``factory(config, arm, reference)``."""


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


def governor_settings(config: RunConfig) -> GovernorSettings:
    """The :class:`GovernorSettings` of ``config``'s scenario."""
    spec = config.scenario_spec
    return GovernorSettings(
        sample_time_s=config.sample_time_s,
        horizon=int(config.horizon),
        control_horizon=int(config.control_horizon),
        psi=tuple(config.psi or ()),
        lam=tuple(config.lam or ()),
        max_increment_rad=increment_bound(config),
        constrained=spec.governor == "constrained",
        solver=config.solver,
        disturbance_gain=float(config.extra.get("disturbance_gain", 0.0)),
        closed_form=bool(config.extra.get("closed_form", True)),
        prediction=config.prediction,
        deadline_ms=config.deadline_ms,
        work_budget=config.work_budget,
        pd_mode=config.pd_mode,
        coulomb_deadband_rad_s=float(
            config.extra.get("coulomb_deadband_rad_s", COULOMB_DEADBAND_RAD_S)
        ),
        robust=config.uncertainty_set,
        velocity_limit_rad_s=config.velocity_limit_rad_s,
        collisions=config.collision_constraints,
        min_distance_m=config.min_distance_m,
    )


def build_governor(config: RunConfig, arm: Arm, reference: Reference) -> Governor:
    """The governor of ``config``'s scenario, on ``arm`` (the governor's nominal model)."""
    substeps = round(config.sample_time_s / arm.timestep_s)
    return Governor(
        arm=arm,
        reference=reference,
        settings=governor_settings(config),
        kp=np.asarray(config.kp, dtype=float),
        kd=np.asarray(config.kd, dtype=float),
        substeps=substeps,
    )


def governor_for(config: RunConfig, arm: Arm | None = None) -> Governor:
    """The governor of ``config`` for a loop of one's own (a robot, another simulator):
    ``config`` resolved and checked against ``arm`` (compiled from ``config.model`` when
    None) as :func:`refgov.simulation.run` does, the desired trajectory ``config``'s
    (its target from its initial pose). Call ``update(t_s, q, qd)`` every Ts with the
    measured state (``target=`` to change the target) and send the returned reference
    to the PD.

    Raises:
        ConfigError: the scenario has no governor, or ``config`` does not fit the arm.
    """
    if config.scenario_spec.governor not in ("constrained", "unconstrained"):
        raise ConfigError(
            f"scenario {config.scenario!r} has no MPC-NSL governor: expected "
            "'governor-constrained' or 'governor-unconstrained'"
        )
    arm = limited_arm(arm if arm is not None else load_arm(config.model), config.torque_limit_nm)
    config = resolve(config, arm)
    step = Step(np.asarray(config.initial_rad), np.asarray(config.target_rad))
    reference: Reference = step
    if config.reference == "quintic":
        reference = Quintic(step.initial, step.goal, config.quintic_time_s)
    substeps_per_sample(config, arm)
    return build_governor(config, arm, reference)


def build_supervisor(config: RunConfig, arm: Arm, reference: Reference) -> Supervisor:
    """The layer above the PD for this scenario."""
    governor = config.scenario_spec.governor
    if governor is None:
        return TrajectorySupervisor(reference)
    if governor == "erg":
        return erg(config, arm, reference)
    return build_governor(config, arm, reference)
