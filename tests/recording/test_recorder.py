"""The .rrd writer (refgov.recording.recorder): a recording verifies with rerun's own CLI,
holds what was sent (values, one row per step), leaves rerun's global recording alone,
creates its folder and overwrites, draws the arm's geoms where MuJoCo places them and
merges coincident chain labels; an unwritable destination is an output error."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from helpers.rrd import (
    check_documented_recording,
    first_static,
    first_temporal,
    rrd_scalars,
    run_rerun,
    temporal_rows,
)
from helpers.synthetic import JOINT_NAMES, STEPS, synthetic_data, synthetic_governor
from refgov.errors import OutputError
from refgov.geometry import geom_frames
from refgov.recording import (
    write_recording,
)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("with_governor", [False, True], ids=["plain", "governor"])
def test_write_recording_verifies(tmp_path: Path, n: int, with_governor: bool) -> None:
    data = synthetic_data(n, governor=with_governor)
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

    rows = temporal_rows(out)
    for name in JOINT_NAMES[:n]:
        for leaf in ("q", "reference", "target"):
            assert rows[f"/joints/{name}/{leaf}"] == STEPS
        assert rows[f"/joints/{name}/limit_lo"] == 2
        assert rows[f"/joints/{name}/limit_hi"] == 2
        for leaf in ("commanded", "applied"):
            assert rows[f"/torques/{name}/{leaf}"] == STEPS
        assert rows[f"/torques/{name}/limit_lo"] == 2
        assert rows[f"/errors/{name}"] == STEPS
    assert rows["/arm"] == STEPS
    assert rows["/arm/joints"] == STEPS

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
    write_recording(out, synthetic_data(2, governor=True))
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
    data = synthetic_data(2, governor=False)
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
    write_recording(tmp_path / "run.rrd", synthetic_data(2, governor=True))
    assert rr.get_global_data_recording() is before_global
    assert rr.get_thread_local_data_recording() is before_thread


def test_creates_parent_and_overwrites(tmp_path: Path) -> None:
    out = tmp_path / "nested" / "dir" / "run.rrd"
    write_recording(out, synthetic_data(2, governor=False), recording_id="first")
    assert (RrdReader(out).recordings()[0]).recording_id == "first"
    second = synthetic_data(3, governor=True)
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
        synthetic_data(2, governor=False),
        torque_limits_nm=np.array([np.inf, 2.0]),
        joint_limits_rad=np.array([[-np.inf, 1.0], [-1.0, 1.0]]),
        saturated=False,
    )
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    rows = temporal_rows(out)
    assert "/torques/shoulder/limit_hi" not in rows
    assert "/joints/shoulder/limit_lo" not in rows
    assert rows["/joints/shoulder/limit_hi"] == 2
    assert rows["/torques/elbow/limit_hi"] == 2


def test_empty_governor_events(tmp_path: Path) -> None:
    gov = dataclasses.replace(synthetic_governor(2), fallback_t_s=np.zeros(0), fallback_kind=[])
    out = tmp_path / "run.rrd"
    write_recording(out, dataclasses.replace(synthetic_data(2, governor=False), governor=gov))
    rows = temporal_rows(out)
    assert "/governor/fallbacks" not in rows
    assert rows["/governor/active_constraints"] == gov.t_s.shape[0]


def test_unwritable_destination_raises_output_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(OutputError):
        write_recording(blocker / "run.rrd", synthetic_data(2, governor=False))


def test_seven_joint_recording_verifies_and_has_every_series(panda_run):
    result, rrd = panda_run
    verify = run_rerun("rrd", "verify", str(rrd))
    assert verify.returncode == 0, verify.stdout + verify.stderr
    printed = run_rerun("rrd", "print", str(rrd)).stdout
    for name in result.arm.joint_names:
        for path in (f"/joints/{name}/q", f"/torques/{name}/applied", f"/errors/{name}"):
            assert path in printed
        assert f"/governor/prediction/{name}" in printed
    for path in ("/arm/geoms/capsules", "/arm/geoms/cylinders", "/governor/fallbacks/summary"):
        assert path in printed


def test_geoms_are_where_mujoco_places_them(panda_run):
    """Each recorded capsule (rerun: from its origin along +z) spans the MuJoCo capsule's
    two cap centres, at the first frame; cylinders are centred on MuJoCo's centre."""
    result, rrd = panda_run
    arm = result.arm
    model = arm.model
    data = mujoco.MjData(model)
    data.qpos[arm.qpos_ids] = result.q[0]
    mujoco.mj_kinematics(model, data)
    frames = geom_frames(arm, result.t, result.q)
    capsules = [g for g, kind in zip(frames.names, frames.kinds, strict=True) if kind == "capsule"]
    starts = np.array(first_temporal(rrd, "/arm/geoms/capsules", "Capsules3D:translations"))
    quats = np.array(first_temporal(rrd, "/arm/geoms/capsules", "Capsules3D:quaternions"))
    lengths = np.array(first_static(rrd, "/arm/geoms/capsules", "Capsules3D:lengths"))
    assert len(capsules) == len(starts) > 5
    for name, start, quat, length in zip(capsules, starts, quats, lengths, strict=True):
        g = model.geom(name).id
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        half = model.geom_size[g, 1]
        ends_mujoco = {tuple(np.round(data.geom_xpos[g] + s * half * axis, 5)) for s in (-1, 1)}
        end = start + Rotation.from_quat(quat).apply([0.0, 0.0, length])  # scalar-last xyzw
        ends_rerun = {tuple(np.round(p, 5)) for p in (start, end)}
        assert ends_rerun == ends_mujoco, name
    centers = np.array(first_temporal(rrd, "/arm/geoms/cylinders", "Cylinders3D:centers"))
    cylinders = [
        g for g, kind in zip(frames.names, frames.kinds, strict=True) if kind == "cylinder"
    ]
    for name, center in zip(cylinders, centers, strict=True):
        np.testing.assert_allclose(center, data.geom_xpos[model.geom(name).id], atol=1e-6)


def test_coincident_chain_labels_are_merged(paper_run, panda_run):
    """Coincident chain points are one point with one label; a point near the labelled
    one before it keeps its marker but adds its name to that label."""
    _, rrd = paper_run
    assert first_static(rrd, "/arm/joints", "Points3D:labels") == [
        "base · shoulder",
        "elbow",
        "tip",
    ]
    _, rrd = panda_run
    labels = first_static(rrd, "/arm/joints", "Points3D:labels")
    assert labels == [
        "base",
        "joint1 · joint2",
        "joint3 · joint4",
        "",
        "joint5 · joint6 · joint7",
        "",
        "tip",
    ]
