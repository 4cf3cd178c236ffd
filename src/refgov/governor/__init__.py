"""The MPC-NSL reference governor: linearise -> predict -> build QP -> solve.

See :mod:`refgov.governor.governor` for the algorithm and the README for the math.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from refgov.governor.governor import Governor, GovernorSettings
from refgov.pd import COULOMB_DEADBAND_RAD_S

if TYPE_CHECKING:
    from refgov.arm import Arm
    from refgov.reference import Reference
    from refgov.simulation import RunConfig

__all__ = ["Governor", "GovernorSettings", "build_governor", "increment_bound"]


CONSTRAINED_INCREMENT_RAD = 1.0
"""Default |dr_p| bound of the constrained governor, rad per sample (20 rad/s): a safety
rate limit on the reference. Measured on the paper's case it never binds (the torque rows
do); 0.5 rad bound 3 steps and raised joint 2's IAE from 0.244 to 0.332 rad s."""

UNCONSTRAINED_GUARD_RAD = 2 * np.pi
"""The unconstrained governor's box, rad per sample: a numerical guard that never binds
(qpsolvers sends a QP without any constraint to LSQR, which rejects an ill-conditioned
P). Scenario 3 has no constraints in the QP."""


def increment_bound(config: RunConfig) -> float:
    """The increment bound in force: the configured one, else the scenario's default."""
    if config.max_increment_rad is not None:
        return float(config.max_increment_rad)
    if config.scenario_spec.governor == "unconstrained":
        return UNCONSTRAINED_GUARD_RAD
    return CONSTRAINED_INCREMENT_RAD


def build_governor(config: RunConfig, arm: Arm, reference: Reference) -> Governor:
    """The governor of ``config``'s scenario, on ``arm`` (the governor's nominal model)."""
    spec = config.scenario_spec
    settings = GovernorSettings(
        sample_time_s=config.sample_time_s,
        horizon=int(config.horizon),
        control_horizon=int(config.control_horizon),
        psi=tuple(config.psi),
        lam=tuple(config.lam),
        max_increment_rad=increment_bound(config),
        constrained=spec.governor == "constrained",
        solver=config.solver,
        disturbance_gain=float(config.extra.get("disturbance_gain", 0.0)),
        closed_form=bool(config.extra.get("closed_form", True)),
        prediction=config.prediction,
        deadline_ms=config.deadline_ms,
        pd_mode=config.pd_mode,
        coulomb_deadband_rad_s=float(
            config.extra.get("coulomb_deadband_rad_s", COULOMB_DEADBAND_RAD_S)
        ),
        robust=config.robust,
    )
    substeps = round(config.sample_time_s / arm.timestep_s)
    return Governor(
        arm=arm,
        reference=reference,
        settings=settings,
        kp=np.asarray(config.kp, dtype=float),
        kd=np.asarray(config.kd, dtype=float),
        substeps=substeps,
    )
