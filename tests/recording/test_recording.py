"""recording.rrd holds what the run-directory contract promises (refgov.recording's
write_recording): every documented entity path (and no other), read back from the file
with rerun's own reader, and limit lines at the arm's limits. Checked on synthetic data
and on real runs written by ``save``; MPC-NSL's entities appear on an NSL run only."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from helpers.paper import SWING
from helpers.rrd import (
    PREDICTION_FRAME,
    check_documented_recording,
    documented_entities,
    rrd_entities,
    rrd_scalars,
    temporal_rows,
)
from helpers.synthetic import JOINT_NAMES, synthetic_data
from refgov.recording import write_recording
from refgov.recording.traces import governor_trace
from refgov.rundir import save
from refgov.simulation import RunConfig, run


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("with_governor", [False, True], ids=["plain", "governor"])
def test_synthetic_recording_holds_the_documented_entities(
    tmp_path: Path, n: int, with_governor: bool
) -> None:
    data = synthetic_data(n, governor=with_governor)
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    kinds = set(data.governor.fallback_kind) if data.governor is not None else set()
    found = check_documented_recording(
        out, JOINT_NAMES[:n], governor=with_governor, fallback_kinds=kinds
    )
    assert found["/scenario"] == {"static": 1, "temporal": 0}
    if with_governor:
        assert kinds == {"soft", "shifted", "hold"}
        assert found["/governor/fallbacks"]["temporal"] == len(data.governor.fallback_kind)


def test_fallback_markers_sit_at_the_fallback_times(tmp_path: Path) -> None:
    data = synthetic_data(2, governor=True)
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    gov = data.governor
    assert gov is not None
    for kind in set(gov.fallback_kind):
        times, levels = rrd_scalars(out, f"/governor/fallback_marker/{kind}")
        expected = [
            t for t, k in zip(gov.fallback_t_s, gov.fallback_kind, strict=True) if k == kind
        ]
        np.testing.assert_allclose(times, expected, rtol=0, atol=1e-9)
        # at the active-constraint count of the latest update
        idx = np.searchsorted(gov.t_s, expected, side="right") - 1
        np.testing.assert_array_equal(levels, gov.active_constraints[idx])


def test_unlimited_sides_drop_only_their_limit_lines(tmp_path: Path) -> None:
    data = dataclasses.replace(
        synthetic_data(2, governor=True),
        torque_limits_nm=np.array([np.inf, 2.0]),
        joint_limits_rad=np.array([[-np.inf, 1.0], [-1.0, 1.0]]),
    )
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    found = {p for p in rrd_entities(out) if not p.startswith(PREDICTION_FRAME)}
    documented = documented_entities(
        ["shoulder", "elbow"], governor=True, fallback_kinds={"soft", "shifted", "hold"}
    )
    unlimited = {"/joints/shoulder/limit_lo", "/torques/shoulder/limit_lo"}
    unlimited.add("/torques/shoulder/limit_hi")
    assert found == documented - unlimited


@pytest.fixture(scope="module")
def written_runs(tmp_path_factory):
    """A governor run that takes fallbacks (it starts outside q1's limit) and a PD run,
    each written by ``save``."""
    root = tmp_path_factory.mktemp("contents")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        gov = run(RunConfig("governor-constrained", initial_rad=(1.2, 0.0), duration_s=1.0))
        pd = run(RunConfig("pd-saturated", duration_s=0.5))
    return {
        "governor": (gov, save(gov, root / "gov") / "recording.rrd"),
        "pd": (pd, save(pd, root / "pd") / "recording.rrd"),
    }


@pytest.mark.parametrize("which", ["governor", "pd"])
def test_run_recording_holds_the_documented_entities(written_runs, which) -> None:
    result, rrd = written_runs[which]
    summary = result.metrics["governor"]
    kinds = set(summary["fallbacks"]) if summary else set()
    if which == "governor":
        assert kinds, "this start outside the joint limits must take fallbacks"
    found = check_documented_recording(
        rrd,
        list(result.arm.joint_names),
        governor=summary is not None,
        fallback_kinds=kinds,
        geom_kinds={"capsules", "cylinders"},  # the paper arm's links and base
        nsl=summary is not None,
    )
    steps = len(result.t)
    for j in result.arm.joint_names:
        assert found[f"/joints/{j}/q"]["temporal"] == steps
        assert found[f"/torques/{j}/applied"]["temporal"] == steps
    if summary is not None:
        for j in result.arm.joint_names:
            assert found[f"/governor/{j}/reference"]["temporal"] == summary["steps"]
        assert found["/governor/fallbacks"]["temporal"] == sum(summary["fallbacks"].values())
        for kind, count in summary["fallbacks"].items():
            assert found[f"/governor/fallback_marker/{kind}"]["temporal"] == count


@pytest.mark.parametrize("which", ["governor", "pd"])
def test_limit_lines_are_the_arms_limits(written_runs, which) -> None:
    result, rrd = written_runs[which]
    arm = result.arm
    span = [float(result.t[0]), float(result.t[-1])]
    for j, name in enumerate(arm.joint_names):
        lo, hi = arm.joint_limits_rad[j]
        tau = arm.torque_limits_nm[j]
        for entity, value in (
            (f"/joints/{name}/limit_lo", lo),
            (f"/joints/{name}/limit_hi", hi),
            (f"/torques/{name}/limit_lo", -tau),
            (f"/torques/{name}/limit_hi", tau),
        ):
            times, values = rrd_scalars(rrd, entity)
            np.testing.assert_allclose(times, span, rtol=0, atol=1e-9, err_msg=entity)
            np.testing.assert_array_equal(values, [value, value], err_msg=entity)


def test_recorded_governor_reference_is_the_one_sent(written_runs) -> None:
    result, rrd = written_runs["governor"]
    n_sub = round(0.05 / result.arm.timestep_s)
    for j, name in enumerate(result.arm.joint_names):
        times, values = rrd_scalars(rrd, f"/governor/{name}/reference")
        np.testing.assert_allclose(times, result.t[::n_sub], rtol=0, atol=1e-9)
        # the PD held each governor reference from its update on
        np.testing.assert_array_equal(values, result.q_ref[::n_sub, j])


def test_recorded_errors_are_target_minus_q(written_runs) -> None:
    result, rrd = written_runs["governor"]
    for j, name in enumerate(result.arm.joint_names):
        times, values = rrd_scalars(rrd, f"/errors/{name}")
        np.testing.assert_allclose(times, result.t, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(values, result.target[:, j] - result.q[:, j])


def test_recorded_fallback_markers_are_the_runs_events(written_runs) -> None:
    result, rrd = written_runs["governor"]
    gov = result.supervisor
    active = dict(zip(gov.t_log, gov.active_log, strict=True))
    events = [(t, kind) for t, kind, _ in gov.events if kind != "qp_failed"]
    assert events
    for kind in {k for _, k in events}:
        times, levels = rrd_scalars(rrd, f"/governor/fallback_marker/{kind}")
        at = [t for t, k in events if k == kind]
        np.testing.assert_allclose(times, at, rtol=0, atol=1e-9)
        # drawn at the active-constraint count of that step's update
        assert levels == [float(active[t]) for t in at]


def test_recorded_nsl_gaps_are_the_free_responses(written_runs) -> None:
    """Per joint and update: governor/nsl/<joint>/point_gap is how far the single point
    was from the nonlinear free torque, .../correction the largest correction the
    prediction carried (each from the governor's own log of that update)."""
    result, rrd = written_runs["governor"]
    gov = result.supervisor
    for j, name in enumerate(result.arm.joint_names):
        for leaf, attr in (("point_gap", "point_gap_nm"), ("correction", "max_correction_nm")):
            times, values = rrd_scalars(rrd, f"/governor/nsl/{name}/{leaf}")
            np.testing.assert_allclose(times, gov.t_log, rtol=0, atol=1e-9)
            expected = [
                0.0 if getattr(i, attr) is None else getattr(i, attr)[j] for i in gov.nsl_log
            ]
            np.testing.assert_array_equal(values, expected, err_msg=leaf)
    gaps = np.array([i.point_gap_nm for i in gov.nsl_log if i.point_gap_nm is not None])
    corrections = np.array([i.max_correction_nm for i in gov.nsl_log if i.point_gap_nm is not None])
    assert not np.array_equal(gaps, corrections)  # the two differ on this run


def test_relinearisation_markers_are_at_the_segment_starts(written_runs) -> None:
    """The trace marks, per update, the predicted samples where a segment starts: at the
    time t + s Ts of each segment's first sample s."""
    result, _ = written_runs["governor"]
    gov = result.supervisor
    trace = governor_trace(gov)
    ts = gov.settings.sample_time_s
    marked = 0
    for k, info in enumerate(gov.nsl_log):
        times = trace.predicted_t_s[k, trace.nsl.relinearized[k]]
        starts = [s for s in info.segment_starts if s > 0]
        np.testing.assert_allclose(times, gov.t_log[k] + ts * np.asarray(starts), atol=1e-9)
        marked += len(starts)
    assert marked > 0


def test_recording_shows_what_mpc_nsl_added(tmp_path, arm):
    from refgov.rundir import save

    result = run(RunConfig("governor-constrained", duration_s=1.0, **SWING), arm)
    out = save(result, tmp_path / "nsl")
    rows = temporal_rows(out / "recording.rrd")
    steps = result.metrics["governor"]["steps"]
    for joint in ("shoulder", "elbow"):
        assert rows[f"/governor/nsl/{joint}/point_gap"] == steps
        assert rows[f"/governor/nsl/{joint}/correction"] == steps
        assert rows[f"/governor/prediction/{joint}/relinearized"] == steps
    assert rows["/governor/nsl/segments"] == rows["/governor/nsl/simulated"] == steps
    trace = governor_trace(result.supervisor)
    # the swing is relinearised along its way, and its near-limit samples simulated
    assert trace.nsl.relinearized.any() and trace.nsl.simulated.any()
    assert trace.nsl.point_gap_nm.max() > 10.0  # what the single point missed, N m
    point = run(RunConfig("governor-constrained", duration_s=1.0, prediction="point", **SWING), arm)
    rows = temporal_rows(save(point, tmp_path / "point") / "recording.rrd")
    assert not any(path.startswith("/governor/nsl") for path in rows)
