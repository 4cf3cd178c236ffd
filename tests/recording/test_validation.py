"""What a recording may hold (refgov.recording.validation): wrong shapes, non-finite
values, time out of order and a bad governor trace raise a RecordingError naming the
field, and nothing is written."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from helpers.synthetic import STEPS, synthetic_data, synthetic_governor
from refgov.recording import (
    RecordingData,
    RecordingError,
    write_recording,
)


def _bad(field: str, value: object, *, n: int = 2) -> RecordingData:
    return dataclasses.replace(synthetic_data(n, governor=False), **{field: value})


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("q_rad", np.zeros((STEPS, 3)), "q_rad has shape (500, 3), expected (T=500, n=2)"),
        ("q_ref_rad", np.zeros((STEPS - 1, 2)), "q_ref_rad has shape (499, 2)"),
        ("target_rad", np.zeros(STEPS), "target_rad has shape (500,)"),
        ("tau_cmd_nm", np.zeros((2, STEPS)), "tau_cmd_nm has shape (2, 500)"),
        ("tau_applied_nm", np.zeros((STEPS, 1)), "tau_applied_nm"),
        ("joint_limits_rad", np.zeros((2, 3)), "joint_limits_rad has shape (2, 3)"),
        ("torque_limits_nm", np.ones(3), "torque_limits_nm has shape (3,), expected (n=2,)"),
        ("arm_points_m", np.zeros((STEPS, 4, 2)), "arm_points_m has shape (500, 4, 2)"),
        ("arm_points_m", np.zeros((STEPS - 2, 4, 3)), "arm_points_m has shape (498, 4, 3)"),
        ("t_s", np.zeros((STEPS, 1)), "t_s has shape (500, 1)"),
        ("joint_names", ["shoulder"], "q_rad has shape (500, 2), expected (T=500, n=1)"),
        ("joint_names", ["a", "a"], "joint_names must be unique"),
        ("joint_names", ["prediction", "elbow"], "joint_names[0]='prediction' is reserved"),
    ],
)
def test_bad_shapes_raise(tmp_path: Path, field: str, value: object, expected: str) -> None:
    out = tmp_path / "run.rrd"
    with pytest.raises(RecordingError) as info:
        write_recording(out, _bad(field, value))
    assert expected in str(info.value)
    assert isinstance(info.value, ValueError)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_non_finite_and_time_order_raise(tmp_path: Path) -> None:
    q = synthetic_data(2, governor=False).q_rad.copy()
    q[10, 1] = np.nan
    with pytest.raises(RecordingError, match=r"q_rad \(shape \(500, 2\)\) contains NaN"):
        write_recording(tmp_path / "a.rrd", _bad("q_rad", q))
    tau = synthetic_data(2, governor=False).tau_cmd_nm.copy()
    tau[0, 0] = np.inf
    with pytest.raises(RecordingError, match=r"tau_cmd_nm .* non-finite"):
        write_recording(tmp_path / "b.rrd", _bad("tau_cmd_nm", tau))
    t = synthetic_data(2, governor=False).t_s.copy()
    t[100] = -1.0
    with pytest.raises(RecordingError, match=r"t_s .* non-decreasing"):
        write_recording(tmp_path / "c.rrd", _bad("t_s", t))
    with pytest.raises(RecordingError, match=r"must end in '\.rrd'"):
        write_recording(tmp_path / "d.txt", synthetic_data(2, governor=False))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("reference_rad", np.zeros((40, 3)), "governor.reference_rad has shape (40, 3)"),
        ("predicted_t_s", np.zeros((39, 15)), "governor.predicted_t_s has shape (39, 15)"),
        (
            "predicted_q_rad",
            np.zeros((40, 14, 2)),
            "governor.predicted_q_rad has shape (40, 14, 2), expected (K=40, Np=15, n=2)",
        ),
        ("active_constraints", np.zeros((40, 2)), "governor.active_constraints has shape"),
        ("active_constraints", np.full(40, 0.5), "non-negative integers"),
        ("predicted_t_s", np.zeros((40, 0)), "expected (K=40, Np>=1)"),
        ("fallback_kind", ["soft"], "governor.fallback_kind has length 1"),
        ("fallback_t_s", np.zeros((4, 1)), "governor.fallback_t_s has shape (4, 1)"),
    ],
)
def test_bad_governor_raises(tmp_path: Path, field: str, value: object, expected: str) -> None:
    gov = dataclasses.replace(synthetic_governor(2), **{field: value})
    data = dataclasses.replace(synthetic_data(2, governor=False), governor=gov)
    with pytest.raises(RecordingError) as info:
        write_recording(tmp_path / "run.rrd", data)
    assert expected in str(info.value)
    assert list(tmp_path.iterdir()) == []
