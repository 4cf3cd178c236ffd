"""Synthetic recording data: an n-joint run (sines, a saturated torque, a planar chain),
its governor trace and the robust governor's set, for the recording tests that need no
simulation."""

from __future__ import annotations

import dataclasses

import numpy as np

from refgov.recording import GovernorTrace, RecordingData
from refgov.recording.data import RobustTrace

STEPS = 500
"""Physics steps of a synthetic run."""

JOINT_NAMES = ["shoulder", "elbow", "wrist"]
"""The joints of a synthetic arm (its first n)."""


def synthetic_governor(n: int, k: int = 40, n_pred: int = 15) -> GovernorTrace:
    """A governor trace of k updates with n_pred-sample predictions on n joints."""
    t = np.linspace(0.0, 4.9, k)
    pred_t = t[:, None] + np.linspace(0.0, 0.6, n_pred)[None, :]
    freqs = np.arange(1, n + 1, dtype=float)
    return GovernorTrace(
        t_s=t,
        reference_rad=0.8 * np.sin(t[:, None] * freqs),
        predicted_t_s=pred_t,
        predicted_q_rad=0.8 * np.sin(pred_t[:, :, None] * freqs),
        active_constraints=np.arange(k) % 3,
        fallback_t_s=np.array([0.5, 2.0, 3.5, 4.0]),
        fallback_kind=["soft", "shifted", "hold", "soft"],
    )


def synthetic_data(n: int, *, governor: bool, steps: int = STEPS) -> RecordingData:
    """An n-joint run of ``steps`` physics steps (with a governor trace if ``governor``)."""
    t = np.linspace(0.0, 5.0, steps)
    freqs = np.arange(1, n + 1, dtype=float)
    q = 0.8 * np.sin(t[:, None] * freqs)
    tau_cmd = 3.0 * np.cos(t[:, None] * freqs)
    angles = np.cumsum(q, axis=1)
    points = np.zeros((steps, n + 2, 3))
    points[:, 1, 2] = 0.1  # shoulder above the base
    for j in range(n):
        points[:, j + 2, 0] = points[:, j + 1, 0] + 0.5 * np.cos(angles[:, j])
        points[:, j + 2, 2] = points[:, j + 1, 2] + 0.5 * np.sin(angles[:, j])
    return RecordingData(
        scenario=f"synthetic n={n}",
        joint_names=JOINT_NAMES[:n],
        t_s=t,
        q_rad=q,
        q_ref_rad=q + 0.05,
        target_rad=np.full((steps, n), 0.9),
        tau_cmd_nm=tau_cmd,
        tau_applied_nm=np.clip(tau_cmd, -2.0, 2.0),
        joint_limits_rad=np.tile([-1.2, 1.2], (n, 1)),
        torque_limits_nm=np.full(n, 2.0),
        saturated=True,
        arm_points_m=points,
        governor=synthetic_governor(n) if governor else None,
    )


def synthetic_robust(k: int, n_pred: int, n: int) -> RobustTrace:
    """The set's trace for k updates of n_pred samples on n joints."""
    base = np.linspace(-1.0, 1.0, k * n_pred * n).reshape(k, n_pred, n)
    return RobustTrace(
        q_lo_rad=0.5 * base - 0.05,
        q_hi_rad=0.5 * base + 0.05,
        torque_lo_nm=3.0 * base - 2.0,
        torque_hi_nm=3.0 * base + 2.0,
        torque_nominal_lo_nm=3.0 * base - 1.0,
        torque_nominal_hi_nm=3.0 * base + 1.0,
        inertia_estimate=np.linspace(1.0, 1.2, k),
        payload_estimate_kg=np.linspace(0.0, 0.5, k),
        members=np.arange(k) % 5,
    )


def with_robust(n: int = 2, **fields) -> tuple:
    """Synthetic data whose governor trace carries a set (its fields replaced by
    ``fields``); returns (data, the set's trace)."""
    gov = synthetic_governor(n)
    k, n_pred = gov.predicted_t_s.shape
    robust = dataclasses.replace(synthetic_robust(k, n_pred, n), **fields)
    data = dataclasses.replace(
        synthetic_data(n, governor=False), governor=dataclasses.replace(gov, robust=robust)
    )
    return data, robust
