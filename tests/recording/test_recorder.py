"""Tests for refgov.recording: the rerun .rrd recorder."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from helpers import check_documented_recording, rrd_scalars, run_rerun
from refgov.errors import OutputError
from refgov.recording import (
    GovernorTrace,
    RecordingData,
    RecordingError,
    write_recording,
)

T = 500
JOINT_NAMES = ["shoulder", "elbow", "wrist"]


def _governor(n: int, k: int = 40, n_pred: int = 15) -> GovernorTrace:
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


def _data(n: int, *, governor: bool, steps: int = T) -> RecordingData:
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
        governor=_governor(n) if governor else None,
    )


def _temporal_rows(path: Path) -> dict[str, int]:
    """Number of temporal (non-static) rows per entity path in the recording store."""
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("with_governor", [False, True], ids=["plain", "governor"])
def test_write_recording_verifies(tmp_path: Path, n: int, with_governor: bool) -> None:
    data = _data(n, governor=with_governor)
    out = tmp_path / "run.rrd"
    write_recording(out, data, recording_id=f"test-{n}-{with_governor}")

    assert out.is_file()
    assert out.stat().st_size > 0
    assert not list(tmp_path.glob(".*partial")), "temporary file left behind"

    verify = run_rerun("rrd", "verify", str(out))
    assert verify.returncode == 0, verify.stdout + verify.stderr

    reader = RrdReader(out)
    (recording,) = reader.recordings()
    assert recording.application_id == "refgov"
    assert recording.recording_id == f"test-{n}-{with_governor}"
    assert len(reader.blueprints()) == 1

    rows = _temporal_rows(out)
    for name in JOINT_NAMES[:n]:
        for leaf in ("q", "reference", "target"):
            assert rows[f"/joints/{name}/{leaf}"] == T
        assert rows[f"/joints/{name}/limit_lo"] == 2
        assert rows[f"/joints/{name}/limit_hi"] == 2
        for leaf in ("commanded", "applied"):
            assert rows[f"/torques/{name}/{leaf}"] == T
        assert rows[f"/torques/{name}/limit_lo"] == 2
        assert rows[f"/errors/{name}"] == T
    assert rows["/arm"] == T
    assert rows["/arm/joints"] == T

    gov_paths = {p for p in rows if p.startswith("/governor")}
    if with_governor:
        k = data.governor.t_s.shape[0] if data.governor is not None else 0
        for name in JOINT_NAMES[:n]:
            assert rows[f"/governor/{name}/reference"] == k
            assert rows[f"/governor/prediction/{name}"] == k
            assert rows[f"/governor/prediction/{name}/actual"] == k
        assert rows["/governor/active_constraints"] == k
        assert rows["/governor/fallbacks"] == 4
        assert rows["/governor/fallback_marker/soft"] == 2
        assert rows["/governor/fallback_marker/hold"] == 1
    else:
        assert gov_paths == set()


def test_rrd_print_mentions_entities(tmp_path: Path) -> None:
    out = tmp_path / "run.rrd"
    write_recording(out, _data(2, governor=True))
    printed = run_rerun("rrd", "print", str(out))
    assert printed.returncode == 0, printed.stderr
    for path in (
        "/joints/shoulder/q",
        "/joints/elbow/limit_hi",
        "/torques/elbow/applied",
        "/errors/shoulder",
        "/arm",
        "/governor/prediction/elbow",
        "/governor/fallbacks",
    ):
        assert path in printed.stdout


def test_values_round_trip(tmp_path: Path) -> None:
    data = _data(2, governor=False)
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    values: list[float] = []
    for chunk in RrdReader(out).stream():
        if chunk.entity_path == "/joints/elbow/q" and not chunk.is_static:
            batch = chunk.to_record_batch()
            (col,) = [c for c in batch.schema.names if c.endswith("Scalars:scalars")]
            values += [row[0] for row in batch.column(col).to_pylist()]
    np.testing.assert_allclose(values, data.q_rad[:, 1])


def test_global_recording_untouched(tmp_path: Path) -> None:
    before_global = rr.get_global_data_recording()
    before_thread = rr.get_thread_local_data_recording()
    write_recording(tmp_path / "run.rrd", _data(2, governor=True))
    assert rr.get_global_data_recording() is before_global
    assert rr.get_thread_local_data_recording() is before_thread


def test_creates_parent_and_overwrites(tmp_path: Path) -> None:
    out = tmp_path / "nested" / "dir" / "run.rrd"
    write_recording(out, _data(2, governor=False), recording_id="first")
    assert (RrdReader(out).recordings()[0]).recording_id == "first"
    second = _data(3, governor=True)
    write_recording(out, second, recording_id="second")
    # the file is the second recording alone: its id, its three joints, its governor
    (recording,) = RrdReader(out).recordings()
    assert recording.recording_id == "second"
    check_documented_recording(
        out, JOINT_NAMES, governor=True, fallback_kinds=set(second.governor.fallback_kind)
    )
    _, values = rrd_scalars(out, "/joints/wrist/q")
    np.testing.assert_array_equal(values, second.q_rad[:, 2])
    assert [p.name for p in out.parent.iterdir()] == ["run.rrd"]  # no temporary left


def test_unlimited_torque_omits_limit_lines(tmp_path: Path) -> None:
    data = dataclasses.replace(
        _data(2, governor=False),
        torque_limits_nm=np.array([np.inf, 2.0]),
        joint_limits_rad=np.array([[-np.inf, 1.0], [-1.0, 1.0]]),
        saturated=False,
    )
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    rows = _temporal_rows(out)
    assert "/torques/shoulder/limit_hi" not in rows
    assert "/joints/shoulder/limit_lo" not in rows
    assert rows["/joints/shoulder/limit_hi"] == 2
    assert rows["/torques/elbow/limit_hi"] == 2


def test_empty_governor_events(tmp_path: Path) -> None:
    gov = dataclasses.replace(_governor(2), fallback_t_s=np.zeros(0), fallback_kind=[])
    out = tmp_path / "run.rrd"
    write_recording(out, dataclasses.replace(_data(2, governor=False), governor=gov))
    rows = _temporal_rows(out)
    assert "/governor/fallbacks" not in rows
    assert rows["/governor/active_constraints"] == gov.t_s.shape[0]


def _bad(field: str, value: object, *, n: int = 2) -> RecordingData:
    return dataclasses.replace(_data(n, governor=False), **{field: value})


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("q_rad", np.zeros((T, 3)), "q_rad has shape (500, 3), expected (T=500, n=2)"),
        ("q_ref_rad", np.zeros((T - 1, 2)), "q_ref_rad has shape (499, 2)"),
        ("target_rad", np.zeros(T), "target_rad has shape (500,)"),
        ("tau_cmd_nm", np.zeros((2, T)), "tau_cmd_nm has shape (2, 500)"),
        ("tau_applied_nm", np.zeros((T, 1)), "tau_applied_nm"),
        ("joint_limits_rad", np.zeros((2, 3)), "joint_limits_rad has shape (2, 3)"),
        ("torque_limits_nm", np.ones(3), "torque_limits_nm has shape (3,), expected (n=2,)"),
        ("arm_points_m", np.zeros((T, 4, 2)), "arm_points_m has shape (500, 4, 2)"),
        ("arm_points_m", np.zeros((T - 2, 4, 3)), "arm_points_m has shape (498, 4, 3)"),
        ("t_s", np.zeros((T, 1)), "t_s has shape (500, 1)"),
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
    q = _data(2, governor=False).q_rad.copy()
    q[10, 1] = np.nan
    with pytest.raises(RecordingError, match=r"q_rad \(shape \(500, 2\)\) contains NaN"):
        write_recording(tmp_path / "a.rrd", _bad("q_rad", q))
    tau = _data(2, governor=False).tau_cmd_nm.copy()
    tau[0, 0] = np.inf
    with pytest.raises(RecordingError, match=r"tau_cmd_nm .* non-finite"):
        write_recording(tmp_path / "b.rrd", _bad("tau_cmd_nm", tau))
    t = _data(2, governor=False).t_s.copy()
    t[100] = -1.0
    with pytest.raises(RecordingError, match=r"t_s .* non-decreasing"):
        write_recording(tmp_path / "c.rrd", _bad("t_s", t))
    with pytest.raises(RecordingError, match=r"must end in '\.rrd'"):
        write_recording(tmp_path / "d.txt", _data(2, governor=False))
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
    gov = dataclasses.replace(_governor(2), **{field: value})
    data = dataclasses.replace(_data(2, governor=False), governor=gov)
    with pytest.raises(RecordingError) as info:
        write_recording(tmp_path / "run.rrd", data)
    assert expected in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_unwritable_destination_raises_output_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(OutputError):
        write_recording(blocker / "run.rrd", _data(2, governor=False))
