"""The recording's traces of a governor run: built from a finished
:class:`~refgov.governor.governor.Governor` (its log, settings and the set's models).

The recording reads the governor, one way: the governor knows nothing of the recording.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from refgov.governor import Governor
from refgov.recording.data import GovernorTrace, NslTrace, RobustTrace

__all__ = ["governor_trace", "trace_of"]


def trace_of(supervisor: Any) -> GovernorTrace | None:
    """The recording's governor trace of a run's supervisor: the MPC-NSL governor's, or
    None for a supervisor that has none (no governor, a baseline, a peer)."""
    return governor_trace(supervisor) if isinstance(supervisor, Governor) else None


def _nsl_trace(gov: Governor) -> NslTrace | None:
    """MPC-NSL's part of the recording (None with the single-point prediction)."""
    if gov.free_response is None:
        return None
    n, Np, K = gov.arm.n, gov.settings.horizon, len(gov.log.t_log)
    log = gov.log.nsl_log[:K]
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
        simulated=np.asarray(gov.log.simulated_log[:K], dtype=bool),
    )


def _robust_trace(gov: Governor) -> RobustTrace | None:
    """The robust governor's part of the recording: per update the set's envelope of the
    applied plan and the plant estimate (None for the nominal governor)."""
    robust = gov.robust_models
    if robust is None:
        return None
    n, Np, K = gov.arm.n, gov.settings.horizon, len(gov.log.t_log)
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
        # the PD's Coulomb compensation, which the predicted torques leave out
        coulomb_nm=gov.arm.coulomb_nm.copy(),
        noise_torque_nm=np.asarray(gov.log.noise_torque_log, dtype=float).reshape(K, n),
    )


def governor_trace(gov: Governor) -> GovernorTrace:
    """The governor's data for the rerun recording."""
    n = gov.arm.n
    K = len(gov.log.t_log)
    t = np.asarray(gov.log.t_log)
    fallback = [(tt, kind) for tt, kind, _ in gov.log.events if kind != "qp_failed"]
    return GovernorTrace(
        t_s=t,
        reference_rad=np.asarray(gov.log.r_log).reshape(K, n),
        predicted_t_s=t[:, None] + gov.horizon_t[None, :],
        predicted_q_rad=np.asarray(gov.log.pred_log).reshape(K, gov.settings.horizon, n),
        active_constraints=np.asarray(gov.log.active_log, dtype=int),
        active_rows=np.asarray(gov.log.active_rows_log, dtype=int).reshape(K, n, 3, 2),
        fallback_t_s=np.asarray([tt for tt, _ in fallback], dtype=float),
        fallback_kind=[str(kind) for _, kind in fallback],
        nsl=_nsl_trace(gov),
        robust=_robust_trace(gov),
    )
