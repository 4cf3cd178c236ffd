"""The recording of any arm: its geoms in 3D as MuJoCo places them, a layout that scales
to 7 joints, and the legibility fixes (limit colours, torque lines, legends, ticks,
fallback log, labels)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest
import rerun.blueprint as rrb
from hypothesis import given, settings
from hypothesis import strategies as st
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from helpers import run_rerun
from refgov.geometry import geom_frames
from refgov.recording import GovernorTrace, RecordingData, write_recording
from refgov.recording.blueprint import build_blueprint
from refgov.recording.style import nice_ticks
from refgov.recording.validation import validate
from refgov.rundir import recording_data, save
from refgov.simulation import RunConfig, run


def _static(path: Path, entity: str, component: str) -> list:
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith(component):
                    return batch.column(name).to_pylist()[0]
    raise KeyError(f"{entity} {component}")


def _first_temporal(path: Path, entity: str, component: str) -> list:
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith(component):
                    return batch.column(name).to_pylist()[0]
    raise KeyError(f"{entity} {component}")


@pytest.fixture(scope="module")
def panda_run(tmp_path_factory):
    """The constrained governor on the 7-DOF arm, home to its default target, 1 s."""
    result = run(RunConfig("governor-constrained", model="panda", duration_s=1.0))
    out = save(result, tmp_path_factory.mktemp("panda") / "run")
    return result, out / "recording.rrd"


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    result = run(RunConfig("governor-constrained", duration_s=1.0))
    out = save(result, tmp_path_factory.mktemp("paper") / "run")
    return result, out / "recording.rrd"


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
    starts = np.array(_first_temporal(rrd, "/arm/geoms/capsules", "Capsules3D:translations"))
    quats = np.array(_first_temporal(rrd, "/arm/geoms/capsules", "Capsules3D:quaternions"))
    lengths = np.array(_static(rrd, "/arm/geoms/capsules", "Capsules3D:lengths"))
    assert len(capsules) == len(starts) > 5
    for name, start, quat, length in zip(capsules, starts, quats, lengths, strict=True):
        g = model.geom(name).id
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        half = model.geom_size[g, 1]
        ends_mujoco = {tuple(np.round(data.geom_xpos[g] + s * half * axis, 5)) for s in (-1, 1)}
        end = start + Rotation.from_quat(quat).apply([0.0, 0.0, length])  # scalar-last xyzw
        ends_rerun = {tuple(np.round(p, 5)) for p in (start, end)}
        assert ends_rerun == ends_mujoco, name
    centers = np.array(_first_temporal(rrd, "/arm/geoms/cylinders", "Cylinders3D:centers"))
    cylinders = [
        g for g, kind in zip(frames.names, frames.kinds, strict=True) if kind == "cylinder"
    ]
    for name, center in zip(cylinders, centers, strict=True):
        np.testing.assert_allclose(center, data.geom_xpos[model.geom(name).id], atol=1e-6)


def test_coincident_chain_labels_are_merged(paper_run, panda_run):
    """Coincident chain points are one point with one label; a point near the labelled
    one before it keeps its marker but adds its name to that label."""
    _, rrd = paper_run
    assert _static(rrd, "/arm/joints", "Points3D:labels") == ["base · shoulder", "elbow", "tip"]
    _, rrd = panda_run
    labels = _static(rrd, "/arm/joints", "Points3D:labels")
    assert labels == [
        "base",
        "joint1 · joint2",
        "joint3 · joint4",
        "",
        "joint5 · joint6 · joint7",
        "",
        "tip",
    ]


def test_limits_are_two_colours_and_commanded_torque_shows_over_applied(paper_run):
    _, rrd = paper_run
    for base in ("/joints/shoulder", "/torques/shoulder"):
        lo = _static(rrd, f"{base}/limit_lo", "SeriesLines:colors")
        hi = _static(rrd, f"{base}/limit_hi", "SeriesLines:colors")
        assert lo != hi
    width = {
        leaf: _static(rrd, f"/torques/elbow/{leaf}", "SeriesLines:widths")[0]
        for leaf in ("commanded", "applied")
    }
    assert width["applied"] > 2 * width["commanded"]
    applied_rgba = _static(rrd, "/torques/elbow/applied", "SeriesLines:colors")[0]
    assert applied_rgba & 0xFF < 255  # translucent: the commanded line shows through


def test_prediction_tick_labels_are_round_and_left_of_the_axis(paper_run):
    result, rrd = paper_run
    for name in result.arm.joint_names:
        base = f"/governor/prediction/frame/{name}"
        axes = _static(rrd, f"{base}/axes", "LineStrips2D:strips")
        x_axis = axes[0][0][0]  # the left axis (first strip: top-left, bottom-left, right)
        labels = _static(rrd, f"{base}/ticks", "Points2D:labels")
        points = _static(rrd, f"{base}/ticks", "Points2D:positions")
        numeric = [(t, p) for t, p in zip(labels, points, strict=True) if t[0] in "-0123456789"]
        values = [float(t) for t, _ in numeric]
        assert all(round(v, 2) == v for v in values), labels
        angle_labels = [p for _, p in numeric if p[0] < x_axis]
        assert len(angle_labels) >= 2, labels  # angle labels sit left of the axis
        width = axes[0][2][0] - x_axis
        assert all(p[0] <= x_axis - 0.1 * width for p in angle_labels)


def _blueprint_views(node) -> list:
    """Every view of a blueprint, depth first."""
    if isinstance(node, rrb.Blueprint):
        node = node.root_container
    if isinstance(node, rrb.View):
        return [node]
    return [view for child in node.contents for view in _blueprint_views(child)]


def test_seven_joints_get_grids_without_legends_and_key_cells(panda_run):
    """Seven joints: two grids of small plots (angles, torques) whose legends are left
    out, each closed by a key cell of text; seven prediction plots and their key."""
    result, _ = panda_run
    v = validate(recording_data(result))
    views = _blueprint_views(build_blueprint(v))
    series = [view for view in views if isinstance(view, rrb.TimeSeriesView)]
    per_joint = [view for view in series if str(view.origin).startswith(("/joints/", "/torques/"))]
    assert len(per_joint) == 14
    shown = [
        view.properties["PlotLegend"].visible.as_arrow_array().to_pylist()[0] for view in per_joint
    ]
    assert shown == [False] * 14
    keys = sorted(str(view.origin) for view in views if isinstance(view, rrb.TextDocumentView))
    assert keys == ["/keys/angles", "/keys/predictions", "/keys/torques", "/scenario"]
    assert len([view for view in views if isinstance(view, rrb.Spatial2DView)]) == 7


def test_fallback_markers_are_queried_only_when_they_exist(paper_run, tmp_path):
    result, rrd = paper_run
    data = recording_data(result)
    gov = data.governor
    assert gov is not None and gov.fallback_t_s.size == 0
    (summary,) = _first_temporal(rrd, "/governor/fallbacks/summary", "TextLog:text")
    assert summary.startswith("no fallback in this run")

    def queries(d: RecordingData) -> str:
        return " ".join(
            str(view.contents) for view in _blueprint_views(build_blueprint(validate(d)))
        )

    assert "fallback_marker" not in queries(data)
    with_fallback = dataclasses.replace(
        data,
        governor=GovernorTrace(
            **{
                **{f.name: getattr(gov, f.name) for f in dataclasses.fields(gov)},
                "fallback_t_s": np.array([0.3]),
                "fallback_kind": ["soft"],
            }
        ),
    )
    assert "fallback_marker" in queries(with_fallback)
    write_recording(tmp_path / "f.rrd", with_fallback)
    (text,) = _first_temporal(tmp_path / "f.rrd", "/governor/fallbacks/summary", "TextLog:text")
    assert text.startswith("1 fallback in 20 governor updates (soft: 1)")


@given(lo=st.floats(-10.0, 10.0), span=st.floats(1e-3, 20.0), most=st.integers(3, 8))
@settings(max_examples=200, deadline=None)
def test_nice_ticks_are_round_and_inside(lo, span, most):
    hi = lo + span
    ticks = nice_ticks(lo, hi, most)
    assert 1 <= ticks.size <= most
    assert np.all(ticks >= lo - 1e-9 * span) and np.all(ticks <= hi + 1e-9 * span)
    if ticks.size > 1:
        step = ticks[1] - ticks[0]
        mantissa = step / 10.0 ** np.floor(np.log10(step))
        assert min(abs(mantissa - m) for m in (1.0, 2.0, 2.5, 5.0, 10.0)) < 1e-6
        np.testing.assert_allclose(np.diff(ticks), step, rtol=1e-9)
