"""The MPC-NSL reference governor: linearise -> predict -> build QP -> solve.

See :mod:`refgov.governor.governor` for the algorithm and the README for the math.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from refgov.governor.governor import Governor, GovernorSettings

if TYPE_CHECKING:
    from refgov.arm import Arm
    from refgov.reference import Reference
    from refgov.simulation import RunConfig

__all__ = ["Governor", "GovernorSettings", "build_governor"]


def build_governor(config: RunConfig, arm: Arm, reference: Reference) -> Governor:
    """The governor of ``config``'s scenario, on ``arm`` (the governor's nominal model)."""
    spec = config.scenario_spec
    settings = GovernorSettings(
        sample_time_s=config.sample_time_s,
        horizon=int(config.horizon),
        control_horizon=int(config.control_horizon),
        psi=tuple(config.psi),
        lam=tuple(config.lam),
        max_increment_rad=config.max_increment_rad,
        constrained=spec.governor == "constrained",
        solver=config.solver,
        disturbance_gain=float(config.extra.get("disturbance_gain", 0.0)),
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
