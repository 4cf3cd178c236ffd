"""The limit checks of a run, and their tolerances: one name per meaning.

The tolerances are not interchangeable: a method that keeps a limit exactly is held to
rounding (``*_ROUNDING_*``); an arm resting on a limit creeps past it by friction
(``FRICTION_CREEP_RAD``); under an uncertainty set the guarantee is looser by design
(``SET_*``).
"""

from __future__ import annotations

import math

import numpy as np

TORQUE_ROUNDING_NM = 1e-6
"""How far the commanded torque may pass a limit the method keeps exactly, N m."""

JOINT_ROUNDING_RAD = 1e-6
"""How far a joint may pass a limit the method keeps exactly, rad."""

FRICTION_CREEP_RAD = 1e-3
"""Documented tolerance on joint-limit violation where an arm rests on a limit, rad.

The governor's prediction model has no Coulomb friction, while the plant models it as
MuJoCo's *soft* ``frictionloss`` constraint: near rest the arm creeps, and the PD's
Coulomb compensation fs sign(qdot) pushes it in the direction of motion. Measured creep
past a limit the governor held exactly: up to 3.5e-4 rad (targets (1.0, 3.1) and
(0.9, -2.96) from (0, -2.5)); with the governor's 1 mrad back-off and its "relaxed"
fallback (first-sample joint rows dropped): up to 2.4e-4 rad on the same cases, 0 on
the others. 1e-3 rad (0.057 deg) bounds that with margin and is far below a real
overshoot (the PD alone passes q1's limit by 0.42 rad)."""

SET_TORQUE_FRACTION = 1e-3
"""How far the commanded torque may pass its limit under an uncertainty set, as a
fraction of the limit (the robust governor's guarantee on every plant of the set)."""

SET_JOINT_RAD = 1e-3
"""How far a joint may pass its limit under an uncertainty set, rad."""

SETTLED_RAD = math.radians(1.0)
"""Settled: within 1 deg of the admissible target at the end of a run, rad."""


def torque_excess_nm(result) -> np.ndarray:
    """Per joint, the peak commanded torque less its limit, N m (negative: within)."""
    return np.abs(result.tau_cmd).max(axis=0) - result.arm.torque_limits_nm


def joint_violation_rad(result) -> np.ndarray:
    """Per joint, how far the run passed its range, rad (0 within; as the metric)."""
    lim = result.arm.joint_limits_rad
    return np.maximum(
        np.maximum(lim[:, 0] - result.q.min(axis=0), result.q.max(axis=0) - lim[:, 1]), 0.0
    )


def assert_limits_hold(result, *, torque_nm, joint_rad) -> None:
    """At every physics step the commanded torque is within its limit plus ``torque_nm``
    (a number or one per joint) and every joint within its range plus ``joint_rad``."""
    over = torque_excess_nm(result)
    assert np.all(over <= torque_nm), f"commanded torque over its limit by {over} N m"
    beyond = joint_violation_rad(result)
    assert np.all(beyond <= joint_rad), f"joints {beyond} rad beyond their limits"


def assert_settled(result, tol_rad: float = SETTLED_RAD) -> None:
    """The run ends within ``tol_rad`` of its admissible target on every joint."""
    error = np.abs(result.metrics["final_admissible_error_rad"])
    assert np.all(error <= tol_rad), f"final error {error} rad from the admissible target"


def assert_nominal_governor_run(result) -> None:
    """The constrained governor's guarantee on its own model: every limit kept to rounding,
    settled within 1 deg of the admissible target, no divergence, no fallback, no step
    at the refinement cap."""
    assert_limits_hold(result, torque_nm=TORQUE_ROUNDING_NM, joint_rad=JOINT_ROUNDING_RAD)
    assert_settled(result)
    m = result.metrics
    assert not m["diverged"]
    assert m["governor"]["refinement_cap_steps"] == 0
    assert m["governor"]["fallbacks"] == {}
