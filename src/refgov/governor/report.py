"""What a governor run reports: the ``governor`` entry of ``metrics.json`` and the
recording's trace. Pure functions of a finished :class:`~refgov.governor.governor.Governor`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from refgov.metrics import percentiles

if TYPE_CHECKING:
    from refgov.governor.governor import Governor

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


def _nsl_summary(gov: Governor) -> dict[str, Any] | None:
    """What MPC-NSL's free response and verification did over the run."""
    if gov.free_response is None:
        return None
    n = gov.arm.n
    log = gov.nsl_log
    segments = [len(info.segment_starts) for info in log]
    evaluations = [info.evaluations for info in log]

    def joint_max(attr: str) -> list[float]:
        values = [getattr(info, attr) for info in log if getattr(info, attr) is not None]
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
        "verify_correction_nm": percentiles(gov.verify_log),
        "verifications": len(gov.verify_log),
    }


def governor_summary(gov: Governor) -> dict[str, Any]:
    """The ``governor`` entry of ``metrics.json``."""
    counts: dict[str, int] = {}
    for _, kind, _ in gov.events:
        if kind != "qp_failed":
            counts[kind] = counts.get(kind, 0) + 1
    settings = gov.settings
    return {
        "solver": settings.solver,
        "steps": len(gov.t_log),
        "qp_failures": gov.qp_failures,
        "fallbacks": counts,
        "step_ms": percentiles(gov.timings["step_ms"]),
        "linearize_ms": percentiles(gov.timings["linearize_ms"]),
        "build_ms": percentiles(gov.timings["build_ms"]),
        "solve_ms": percentiles(gov.timings["solve_ms"]),
        "constrained": settings.constrained,
        "max_increment_rad": settings.max_increment_rad,
        "increment_bound_active_steps": gov.box_active_steps,
        "increment_bound_applied_steps": gov.box_applied_steps,
        "closed_form_steps": gov.closed_form_steps,
        "refinement_cap_steps": gov.refinement_cap_steps,
        "solve_call_ms": percentiles(gov.solve_calls_ms),
        "solver_steps": len(gov.t_log) - gov.closed_form_steps,
        "refinements": {
            "median": float(np.median(gov.refinements)) if gov.refinements else None,
            "max": int(max(gov.refinements)) if gov.refinements else None,
        },
        "max_active_constraints": int(max(gov.active_log)) if gov.active_log else 0,
        "disturbance_gain": settings.disturbance_gain,
        "linearization_drift_rel": dict(gov.lin_drift),
        "prediction": settings.prediction,
        "deadline_ms": settings.deadline_ms,
        "deadline_steps": gov.deadline_steps,
        "nsl": _nsl_summary(gov),
        "robust": robust_summary(gov),
        "events": [
            {"t_s": float(t), "kind": kind, "detail": detail}
            for t, kind, detail in gov.events[:MAX_EVENTS]
        ],
    }


def robust_summary(gov: Governor) -> dict[str, Any] | None:
    """The ``robust`` entry: the set, its vertices and their simulated samples, and the
    estimate of where in the set the plant is (None for the nominal governor)."""
    robust = gov.settings.robust
    if robust is None:
        return None
    models = [(1.0, 0.0)] + [(v.inertia, v.payload_kg) for v in gov.vertices]
    out: dict[str, Any] = {
        "set": robust.to_dict(),
        "vertices": [
            {"inertia": v.inertia, "payload_kg": v.payload_kg, "simulations": v.simulations}
            for v in gov.vertices
        ],
        "estimate": None,
    }
    if gov.robust_models is not None:
        estimate = gov.robust_models.estimate
        w = estimate.weights
        out["estimate"] = {
            "weights": [float(x) for x in w],
            "inertia": float(sum(wi * m[0] for wi, m in zip(w, models, strict=True))),
            "payload_kg": float(sum(wi * m[1] for wi, m in zip(w, models, strict=True))),
            "fits": estimate.fits,
        }
    return out


def _nsl_trace(gov: Governor) -> Any:
    """MPC-NSL's part of the recording (None with the single-point prediction)."""
    from refgov.recording import NslTrace

    if gov.free_response is None:
        return None
    n, Np, K = gov.arm.n, gov.settings.horizon, len(gov.t_log)
    log = gov.nsl_log[:K]
    zero = np.zeros(n)
    if len(log) < K:  # a step that held on a non-finite prediction has no entry
        return None
    relinearized = np.zeros((K, Np), dtype=bool)
    for k, info in enumerate(log):
        starts = [i for i in info.segment_starts if 0 < i <= Np]
        relinearized[k, np.asarray(starts, dtype=int) - 1] = True
    return NslTrace(
        point_gap_nm=np.asarray(
            [zero if i.point_gap_nm is None else i.point_gap_nm for i in log]
        ).reshape(K, n),
        correction_nm=np.asarray(
            [zero if i.max_correction_nm is None else i.max_correction_nm for i in log]
        ).reshape(K, n),
        relinearized=relinearized,
        simulated=np.asarray(gov.simulated_log[:K], dtype=bool),
    )


def _robust_trace(gov: Governor) -> Any:
    """The robust governor's part of the recording: per update the set's envelope of the
    applied plan and the plant estimate (None for the nominal governor)."""
    from refgov.recording import RobustTrace

    robust = gov.robust_models
    if robust is None:
        return None
    n, Np, K = gov.arm.n, gov.settings.horizon, len(gov.t_log)
    log, weights = robust.robust_log[:K], robust.estimate_log[:K]
    if len(log) < K or len(weights) < K:
        return None
    envelope = [
        np.asarray([entry[i] for entry in log], dtype=float).reshape(K, Np, n) for i in range(6)
    ]
    w = np.asarray(weights, dtype=float).reshape(K, 1 + len(gov.vertices))  # (K, 1 + V)
    inertia = np.asarray([1.0, *(v.inertia for v in gov.vertices)])
    payload_kg = np.asarray([0.0, *(v.payload_kg for v in gov.vertices)])
    return RobustTrace(
        q_lo_rad=envelope[0],
        q_hi_rad=envelope[1],
        torque_lo_nm=envelope[2],
        torque_hi_nm=envelope[3],
        torque_nominal_lo_nm=envelope[4],
        torque_nominal_hi_nm=envelope[5],
        inertia_estimate=w @ inertia,
        payload_estimate_kg=w @ payload_kg,
        members=np.asarray([entry[6] for entry in log], dtype=int).reshape(K),
    )


def governor_trace(gov: Governor) -> Any:
    """The governor's data for the rerun recording."""
    from refgov.recording import GovernorTrace

    n = gov.arm.n
    K = len(gov.t_log)
    t = np.asarray(gov.t_log)
    fallback = [(tt, kind) for tt, kind, _ in gov.events if kind != "qp_failed"]
    return GovernorTrace(
        t_s=t,
        reference_rad=np.asarray(gov.r_log).reshape(K, n),
        predicted_t_s=t[:, None] + gov._horizon_t[None, :],
        predicted_q_rad=np.asarray(gov.pred_log).reshape(K, gov.settings.horizon, n),
        active_constraints=np.asarray(gov.active_log, dtype=int),
        fallback_t_s=np.asarray([tt for tt, _ in fallback], dtype=float),
        fallback_kind=[kind for _, kind in fallback],
        nsl=_nsl_trace(gov),
        robust=_robust_trace(gov),
    )
