"""Run metrics: pure functions of a trajectory. Lists are per joint.

Keys carry their units (see :func:`compute_metrics`). Degrees appear only in
``overshoot_deg``, which mirrors the paper's figures. A joint without limits has
``[null, null]`` in ``joint_limits_rad`` and a ``joint_violation_rad`` of 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

SETTLING_BAND = 0.02
"""Settling band: 2 % of the step size |goal - initial| (per joint)."""

SETTLING_FLOOR_RAD = 1e-3
"""Band used for a joint whose step is zero (goal == initial), rad."""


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
) -> dict[str, Any]:
    """The ``metrics.json`` contract (keys carry units; lists are per joint)."""

    def lst(a: np.ndarray) -> list[float]:
        return [float(x) for x in a]

    return {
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
    }
