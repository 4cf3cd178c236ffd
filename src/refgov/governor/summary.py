"""What a governor run reports in ``metrics.json`` (its ``governor`` entry): pure functions
of the run's :class:`~refgov.governor.log.GovernorLog`, its settings and the set's models.
The recording's traces are :mod:`refgov.recording.traces`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from refgov.governor.log import GovernorLog
from refgov.governor.robust import RobustModels
from refgov.governor.settings import GovernorSettings
from refgov.metrics import percentiles

__all__ = ["MAX_EVENTS", "governor_summary", "linearization_drift", "robust_summary"]

MAX_EVENTS = 100
"""Events listed in ``metrics.json`` (all are counted)."""


def linearization_drift(log: list[tuple[np.ndarray, np.ndarray]], nx: int) -> dict[str, float]:
    """Largest change of A_h, B_h, T_x, T_r along the run, relative to each matrix's
    largest entry at the first step (0 before the second step).

    ``log``: per step, the linearisation's ``closed`` = [A_h, B_h, c_h] and ``torque`` =
    [T_x, T_r, t_c] maps.
    """
    names = ("A_h", "B_h", "T_x", "T_r")
    if len(log) < 2:
        return dict.fromkeys(names, 0.0)
    closed = np.asarray([c for c, _ in log])
    torque = np.asarray([t for _, t in log])
    flats = np.concatenate(
        [
            closed[:, :, :nx].reshape(len(closed), -1),
            closed[:, :, nx:-1].reshape(len(closed), -1),
            torque[:, :, :nx].reshape(len(torque), -1),
            torque[:, :, nx:-1].reshape(len(torque), -1),
        ],
        axis=1,
    )
    sizes = [closed[0, :, :nx].size, closed[0, :, nx:-1].size]
    sizes += [torque[0, :, :nx].size, torque[0, :, nx:-1].size]
    idx = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    ref = flats[0]
    scale = np.maximum(np.maximum.reduceat(np.abs(ref), idx), 1e-12)
    change = np.maximum.reduceat(np.abs(flats[1:] - ref).max(axis=0), idx)
    return dict(zip(names, (change / scale).tolist(), strict=True))


def _nsl_summary(log: GovernorLog, settings: GovernorSettings, n: int) -> dict[str, Any] | None:
    """What MPC-NSL's free response and verification did over the run."""
    if settings.prediction != "nsl":
        return None
    verify_log = log.verify_log
    nsl_log = log.nsl_log
    segments = [len(info.segment_starts) for info in nsl_log]
    evaluations = [info.evaluations for info in nsl_log]

    def joint_max(attr: str) -> list[float]:
        values = [getattr(info, attr) for info in nsl_log if getattr(info, attr) is not None]
        return np.max(values, axis=0).tolist() if values else [0.0] * n

    return {
        "segments": {
            "median": float(np.median(segments)) if segments else None,
            "max": int(max(segments)) if segments else None,
        },
        "evaluations": {
            "median": float(np.median(evaluations)) if evaluations else None,
            "max": int(max(evaluations)) if evaluations else None,
        },
        "max_correction_nm": joint_max("max_correction_nm"),
        "point_gap_nm": joint_max("point_gap_nm"),
        "verify_correction_nm": percentiles(verify_log),
        "verifications": len(verify_log),
    }


def governor_summary(
    log: GovernorLog, settings: GovernorSettings, robust: RobustModels | None, n: int
) -> dict[str, Any]:
    """The ``governor`` entry of ``metrics.json`` (``n``: the arm's joints)."""
    return {
        "solver": settings.solver,
        "steps": len(log.t_log),
        "qp_failures": log.qp_failures,
        "fallbacks": log.fallback_counts(),
        "step_ms": percentiles(log.timings["step_ms"]),
        "linearize_ms": percentiles(log.timings["linearize_ms"]),
        "build_ms": percentiles(log.timings["build_ms"]),
        "solve_ms": percentiles(log.timings["solve_ms"]),
        "certify_ms": percentiles(log.timings["certify_ms"]),
        "constrained": settings.constrained,
        "max_increment_rad": settings.max_increment_rad,
        "increment_bound_active_steps": log.box_active_steps,
        "increment_bound_applied_steps": log.box_applied_steps,
        "closed_form_steps": log.closed_form_steps,
        "refinement_cap_steps": log.refinement_cap_steps,
        "solve_call_ms": percentiles(log.solve_calls_ms),
        "solver_steps": len(log.t_log) - log.closed_form_steps,
        "refinements": {
            "median": float(np.median(log.refinements)) if log.refinements else None,
            "max": int(max(log.refinements)) if log.refinements else None,
        },
        "max_active_constraints": int(max(log.active_log)) if log.active_log else 0,
        "disturbance_gain": settings.disturbance_gain,
        "linearization_drift_rel": linearization_drift(log.drift_log, 2 * n),
        "prediction": settings.prediction,
        "deadline_ms": settings.deadline_ms,
        "deadline_steps": log.deadline_steps,
        "work_budget": settings.work_budget,
        "deadline_overruns": log.deadline_overruns,
        "overrun_ms": _overruns(log.timings["step_ms"], settings.deadline_ms),
        "held_steps": log.held_steps,
        "late_plans": log.late_jobs,
        "certified_fallback_steps": log.certified_fallback_steps,
        "uncertified_steps": log.uncertified_steps,
        "certification": {
            "certified_steps": log.certified_steps,
            "by_terminal_sets_steps": log.chain_certified_steps,
            "fallback_steps": log.certified_fallback_steps,
            "scaled_steps": log.scaled_steps,
            "uncertified_steps": log.uncertified_steps,
            "physics_steps_simulated": log.certified_physics_steps,
        },
        "nsl": _nsl_summary(log, settings, n),
        "robust": robust_summary(settings, robust),
        "events": [
            {"t_s": float(t), "kind": kind.value, "detail": detail}
            for t, kind, detail in log.events[:MAX_EVENTS]
        ],
    }


def _overruns(step_ms: list[float], deadline_ms: float | None) -> dict[str, float] | None:
    """How far the steps ran past the deadline, ms (p99.9 and max, 0 when within it);
    None without a deadline."""
    if deadline_ms is None or not step_ms:
        return None
    over = np.maximum(np.asarray(step_ms) - deadline_ms, 0.0)
    return {"p99.9": float(np.percentile(over, 99.9)), "max": float(over.max())}


def robust_summary(
    settings: GovernorSettings, robust: RobustModels | None
) -> dict[str, Any] | None:
    """The ``robust`` entry: the set, its vertices and their simulated samples, and the
    estimate of where in the set the plant is (None for the nominal governor)."""
    stated = settings.robust
    if stated is None:
        return None
    vertices = [] if robust is None else robust.vertices
    models = [(1.0, 0.0)] + [(v.inertia, v.payload_kg) for v in vertices]
    out: dict[str, Any] = {
        "set": stated.to_dict(),
        "vertices": [
            {"inertia": v.inertia, "payload_kg": v.payload_kg, "simulations": v.simulations}
            for v in vertices
        ],
        "estimate": None,
    }
    if robust is not None:
        estimate = robust.estimate
        w = estimate.weights
        out["estimate"] = {
            "weights": [float(x) for x in w],
            "inertia": float(sum(wi * m[0] for wi, m in zip(w, models, strict=True))),
            "payload_kg": float(sum(wi * m[1] for wi, m in zip(w, models, strict=True))),
            "fits": estimate.fits,
        }
    return out
