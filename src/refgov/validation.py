"""Checks of a run's settings against its arm that are not about counts or defaults:
where the arm starts (inside its enforced ranges, clear of contact), and whether the
governor can linearise the model's integrator."""

from __future__ import annotations

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.collision import CollisionPairs
from refgov.errors import ConfigError

START_TOLERANCE_RAD = 1e-6
"""A start this close to a joint limit counts as on it (allowed); beyond is refused."""

GOVERNOR_INTEGRATORS = ("Euler", "implicit", "implicitfast")
"""Integrators whose step MuJoCo 4.0.1 differentiates: ``mjd_transitionFD`` and
``mjd_inverseFD`` raise "RK4 integrator is not supported" (see M-099), and the
governor's prediction model linearises with both."""


def check_start(arm: Arm, initial: tuple[float, ...]) -> None:
    """Refuse a start beyond a joint limit that MuJoCo enforces (on it, within
    :data:`START_TOLERANCE_RAD`, is allowed).

    A limit that is declared but not enforced (``limited="false"`` with a ``range``, as on
    the paper's arm) is measured, not a hard stop: a start beyond it is a valid case, and
    the governor brings the arm back inside (tested).

    Raises:
        ConfigError: naming the joint, its angle and its range.
    """
    rows = zip(
        arm.joint_names, initial, arm.joint_limits_rad, arm.joint_limits_enforced, strict=True
    )
    for name, q, (lo, hi), enforced in rows:
        if enforced and (q < lo - START_TOLERANCE_RAD or q > hi + START_TOLERANCE_RAD):
            raise ConfigError(
                f"initial {name} = {q:.6g} rad is beyond its range [{lo:.6g}, {hi:.6g}] rad "
                "(a limit MuJoCo enforces): expected a start inside the range (e.g. a keyframe)"
            )


def check_integrator(arm: Arm) -> None:
    """Refuse a governor run on a model whose integrator MuJoCo cannot differentiate.

    Raises:
        ConfigError: naming the integrator and the supported ones.
    """
    name = mujoco.mjtIntegrator(int(arm.model.opt.integrator)).name.removeprefix("mjINT_")
    if name not in ("EULER", "IMPLICIT", "IMPLICITFAST"):
        raise ConfigError(
            f"integrator {name} of {arm.path.name}: the governor linearises with "
            "mjd_transitionFD/mjd_inverseFD, which support only "
            f"{', '.join(GOVERNOR_INTEGRATORS)} (PD-only scenarios run with any integrator)"
        )


def check_clear_start(pairs: CollisionPairs, initial: np.ndarray) -> None:
    """Refuse a start whose geoms touch (a pair the arm can bring into contact at a
    distance <= 0): the constrained governor keeps the pairs apart, and no plan can undo
    a contact it starts in. A start closer than the minimum distance but clear is
    allowed (the governor lets no pair come closer).

    Raises:
        ConfigError: naming the pair and its distance.
    """
    if not len(pairs) or not np.all(np.isfinite(initial)):
        return
    distances = pairs.distances(initial)
    p = int(np.argmin(distances))
    if distances[p] <= 0.0:
        raise ConfigError(
            f"the start puts {pairs.pair_names(p)} in contact (distance {distances[p]:.3g} m): "
            "expected a start clear of contact (or --no-collision-constraints)"
        )
