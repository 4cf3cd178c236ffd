"""Run metrics: pure functions of a trajectory. Lists are per joint.

Keys carry their units (see :func:`compute_metrics`). Degrees appear only in
``overshoot_deg``, which mirrors the paper's figures. A joint without limits has
``[null, null]`` in ``joint_limits_rad`` and a ``joint_violation_rad`` of 0.

Two settling measures:

* ``settling_time_s`` and ``final_error_rad`` (the paper's): against the goal itself,
  within 2 % of each joint's step (1 mrad for a zero step). A joint whose goal is beyond
  its limit never settles by this measure.
* ``settled_at_s`` and ``final_settling_error_rad`` (what happened): against the
  *settling target* ``settling_target_rad``, the goal clipped to the joint's range less
  the governor's back-off (``joint_margin_rad``, :data:`refgov.governor.constraints.
  JOINT_MARGIN_RAD`): a joint stopped at its limit has settled there. The band
  ``settling_band_rad`` is 2 % of the joint's move |settling target - start|, at least
  :data:`SETTLING_FLOOR_RAD`; a joint *not asked to move* (its move at most
  :data:`SETTLING_FLOOR_RAD`) has the band 2 % of the motion's largest move, at least
  :data:`SETTLING_FLOOR_RAD`: under Coulomb friction a joint told to stay still is
  pushed a few mrad while the others move, in proportion to their motion.

A limit is *exceeded* (``limits_exceeded``, :func:`exceeded`) when the commanded torque
passes its limit by more than :data:`TORQUE_TOLERANCE_NM` or a joint passes its range by
more than :data:`JOINT_TOLERANCE_RAD` (and, where the keys exist, a speed limit or a
contact: ``velocity_violation_rad_s``, ``contact_steps``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from refgov.display import number

SETTLING_BAND = 0.02
"""Settling band: 2 % of the step size |goal - initial| (per joint)."""

SETTLING_FLOOR_RAD = 1e-3
"""Band used for a joint whose step is zero (goal == initial), rad; the least band of
``settling_band_rad``, and the move up to which a joint counts as not asked to move."""

TORQUE_TOLERANCE_NM = 1e-6
"""Commanded torque this far over its limit counts as exceeding it, N m."""

JOINT_TOLERANCE_RAD = 1e-6
"""A joint this far past its range counts as exceeding it, rad."""

VELOCITY_TOLERANCE_RAD_S = 1e-6
"""A joint this far over a speed limit (``velocity_violation_rad_s``) exceeds it, rad/s."""


def percentiles(values: list[float] | np.ndarray) -> dict[str, float | None]:
    """{median, p99, max} of a sample (e.g. step times in ms); None entries when empty."""
    if len(values) == 0:
        return {"median": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def overshoot_rad(q: np.ndarray, initial: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Largest excursion past the goal in the direction of travel, floored at 0, rad.

    For a joint with no step (goal == initial) it is the largest |q - goal|.
    """
    direction = np.sign(goal - initial)
    past = (q - goal) * direction
    excursion = np.where(direction != 0, past.max(axis=0), np.abs(q - goal).max(axis=0))
    return np.maximum(excursion, 0.0)


def settling_time_s(
    t: np.ndarray, q: np.ndarray, initial: np.ndarray, goal: np.ndarray
) -> list[float | None]:
    """First time after which |q - goal| stays within the 2 % band; None if never.

    A joint settles only if its last sample is inside the band.
    """
    band = np.maximum(SETTLING_BAND * np.abs(goal - initial), SETTLING_FLOOR_RAD)
    out: list[float | None] = []
    for j in range(q.shape[1]):
        outside = np.nonzero(np.abs(q[:, j] - goal[j]) > band[j])[0]
        if outside.size == 0:
            out.append(float(t[0]))
        elif outside[-1] == len(t) - 1:
            out.append(None)
        else:
            out.append(float(t[outside[-1] + 1]))
    return out


def settling_target_rad(goal: np.ndarray, limits: np.ndarray, margin_rad: float) -> np.ndarray:
    """The goal clipped to [lo + margin, hi - margin] on each finite side, rad."""
    lo = np.where(np.isfinite(limits[:, 0]), limits[:, 0] + margin_rad, -np.inf)
    hi = np.where(np.isfinite(limits[:, 1]), limits[:, 1] - margin_rad, np.inf)
    return np.minimum(np.maximum(goal, lo), hi)


def settling_band_rad(initial: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Each joint's settling band, rad: 2 % of its move, or for a joint not asked to move
    (a move of at most :data:`SETTLING_FLOOR_RAD`) 2 % of the largest move; at least
    :data:`SETTLING_FLOOR_RAD`."""
    move = np.abs(target - initial)
    still = move <= SETTLING_FLOOR_RAD
    largest = float(move.max()) if move.size else 0.0
    band = np.where(still, SETTLING_BAND * largest, SETTLING_BAND * move)
    return np.maximum(band, SETTLING_FLOOR_RAD)


def settled_at_s(
    t: np.ndarray, q: np.ndarray, target: np.ndarray, band: np.ndarray
) -> list[float | None]:
    """First time after which |q - target| stays within ``band``; None if the last
    sample is outside."""
    out: list[float | None] = []
    for j in range(q.shape[1]):
        outside = np.nonzero(np.abs(q[:, j] - target[j]) > band[j])[0]
        if outside.size == 0:
            out.append(float(t[0]))
        elif outside[-1] == len(t) - 1:
            out.append(None)
        else:
            out.append(float(t[outside[-1] + 1]))
    return out


def exceeded(metrics: dict[str, Any], joint_names: list[str] | tuple[str, ...]) -> list[str]:
    """What a run exceeded, one phrase per kind (empty: nothing), for the stderr line:
    e.g. ``"torque over its limit: fr3_joint2 by 1.33 N m"``."""

    def over(key: str, tol: float, unit: str) -> str:
        values = metrics.get(key) or []
        hits = [
            f"{name} by {number(value)} {unit}"
            for name, value in zip(joint_names, values, strict=False)
            if value is not None and value > tol
        ]
        return ", ".join(hits)

    out = []
    torque = over("torque_violation_nm", TORQUE_TOLERANCE_NM, "N m")
    if torque:
        out.append(f"torque commanded over its limit: {torque}")
    joint = over("joint_violation_rad", JOINT_TOLERANCE_RAD, "rad")
    if joint:
        out.append(f"joint past its range: {joint}")
    speed = over("velocity_violation_rad_s", VELOCITY_TOLERANCE_RAD_S, "rad/s")
    if speed:
        out.append(f"joint over its speed limit: {speed}")
    contacts = metrics.get("contact_steps")
    if contacts:
        out.append(f"contact in {contacts} physics steps")
    return out


def joint_violation_rad(q: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Maximum exceedance of [lo, hi] over the run, 0 when there is none, rad."""
    below = limits[:, 0] - q.min(axis=0)
    above = q.max(axis=0) - limits[:, 1]
    return np.maximum(np.maximum(below, above), 0.0)


def torque_violation_nm(tau_cmd: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """max over physics steps of |commanded| - limit, floored at 0, N m."""
    return np.maximum(np.abs(tau_cmd).max(axis=0) - limits, 0.0)


def iae_rad_s(t: np.ndarray, q: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Integral of |target - q| dt (rectangle rule on the physics grid), rad s."""
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    return (np.abs(target - q) * dt[:, None]).sum(axis=0)


def limits_json(limits: np.ndarray) -> list[list[float | None]]:
    """``[[lo, hi], ...]`` for JSON: an unlimited side (+-inf) is ``null``."""
    return [[float(v) if np.isfinite(v) else None for v in row] for row in limits]


def compute_metrics(
    *,
    scenario: str,
    t: np.ndarray,
    q: np.ndarray,
    tau_cmd: np.ndarray,
    tau_applied: np.ndarray,
    target: np.ndarray,
    initial: np.ndarray,
    goal: np.ndarray,
    joint_limits: np.ndarray,
    torque_limits: np.ndarray,
    duration_s: float,
    wall_s: float,
    governor: dict[str, Any] | None = None,
    joint_margin_rad: float = 0.0,
) -> dict[str, Any]:
    """The ``metrics.json`` contract (keys carry units; lists are per joint).

    ``joint_margin_rad``: the back-off from each joint limit the governor keeps; the
    settling target is the goal clipped to the range less it.
    """

    def lst(a: np.ndarray) -> list[float]:
        return [float(x) for x in a]

    reach = settling_target_rad(goal, joint_limits, joint_margin_rad)
    band = settling_band_rad(initial, reach)
    out = {
        "scenario": scenario,
        "target_rad": lst(goal),
        "initial_rad": lst(initial),
        "duration_s": float(duration_s),
        "peak_commanded_torque_nm": lst(np.abs(tau_cmd).max(axis=0)),
        "peak_applied_torque_nm": lst(np.abs(tau_applied).max(axis=0)),
        "torque_limit_nm": lst(torque_limits),
        "torque_violation_nm": lst(torque_violation_nm(tau_cmd, torque_limits)),
        "q_min_rad": lst(q.min(axis=0)),
        "q_max_rad": lst(q.max(axis=0)),
        "joint_limits_rad": limits_json(joint_limits),
        "joint_violation_rad": lst(joint_violation_rad(q, joint_limits)),
        "overshoot_deg": lst(np.degrees(overshoot_rad(q, initial, goal))),
        "settling_time_s": settling_time_s(t, q, initial, goal),
        "final_error_rad": lst(goal - q[-1]),
        "admissible_target_rad": lst(np.clip(goal, joint_limits[:, 0], joint_limits[:, 1])),
        "final_admissible_error_rad": lst(
            np.clip(goal, joint_limits[:, 0], joint_limits[:, 1]) - q[-1]
        ),
        "iae_rad_s": lst(iae_rad_s(t, q, target)),
        "wall_s": float(wall_s),
        "governor": governor,
        "settling_target_rad": lst(reach),
        "settling_band_rad": lst(band),
        "settled_at_s": settled_at_s(t, q, reach, band),
        "final_settling_error_rad": lst(reach - q[-1]),
    }
    out["limits_exceeded"] = bool(exceeded(out, [str(j) for j in range(len(goal))]))
    return out
