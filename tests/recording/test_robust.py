"""The robust governor's part of recording.rrd (refgov.recording.robust): the uncertainty
set's predicted torques of the applied sample next to the nominal model's, its angle
envelope in the prediction plots and the plant estimate; none of it for the nominal
governor. Checked on real runs written by ``save`` (read back with rerun's own reader)
and on synthetic data.

The torque envelope against the torque the PD commands: the governor predicts the PD's
torque without its Coulomb compensation fs sign(qdot) (the torque rows are tightened by
fs instead), so the commanded torque leaves the predicted envelope by up to fs; the
recording widens the envelope by the trace's ``coulomb_nm`` (the arm's Coulomb levels)
and ``noise_torque_nm``."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from helpers.rrd import check_documented_recording, rrd_entities, rrd_scalars
from helpers.synthetic import synthetic_data, with_robust
from refgov.pd import COULOMB_DEADBAND_RAD_S, coulomb_sign
from refgov.recording import GovernorTrace, RecordingError, write_recording
from refgov.recording.blueprint import build_blueprint
from refgov.recording.data import ROBUST_ENVELOPE
from refgov.recording.traces import governor_trace
from refgov.recording.validation import validate
from refgov.rundir import recording_data, save
from refgov.simulation import RunConfig, run

ROBUST = "inertia=0.7:1.3,payload=0:1"
TORQUES = ("torque_lo", "torque_nominal_lo", "torque_nominal_hi", "torque_hi")


def _strips(path: Path, entity: str) -> list[np.ndarray]:
    """The temporal LineStrips2D rows at ``entity``: one (points, 2) array per update
    (its strip, or an empty array for an update without one)."""
    rows: list[np.ndarray] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        for strips in chunk.to_record_batch().column("LineStrips2D:strips").to_pylist():
            assert len(strips) == 1
            rows.append(np.asarray(strips[0], dtype=float).reshape(-1, 2))
    return rows


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The constrained governor with and without an uncertainty set, 0.5 s each."""
    root = tmp_path_factory.mktemp("robust")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        robust = run(RunConfig("governor-constrained", duration_s=0.5, robust=ROBUST))
        nominal = run(RunConfig("governor-constrained", duration_s=0.5))
    return {
        "robust": (robust, save(robust, root / "robust") / "recording.rrd"),
        "nominal": (nominal, save(nominal, root / "nominal") / "recording.rrd"),
    }


@pytest.mark.parametrize("which", ["robust", "nominal"])
def test_only_the_robust_run_records_the_set(runs, which) -> None:
    result, rrd = runs[which]
    summary = result.metrics["governor"]
    joints = list(result.arm.joint_names)
    found = check_documented_recording(
        rrd,
        joints,
        governor=True,
        fallback_kinds=set(summary["fallbacks"]),
        geom_kinds={"capsules", "cylinders"},
        nsl=True,
        robust=which == "robust",
    )
    robust_paths = [p for p in found if p.startswith("/governor/robust") or "/set_" in p]
    if which == "nominal":
        assert summary["robust"] is None
        assert robust_paths == []
        return
    assert len(robust_paths) == 3 + 6 * len(joints)
    for path in robust_paths:  # one row per update (none of this run's lacks a prediction)
        assert found[path]["temporal"] == summary["steps"], path


def test_set_torques_bracket_the_nominal(runs) -> None:
    """lowest of the set <= the nominal's lowest <= its highest <= highest of the set,
    for every predicted sample of the trace and for the recorded applied sample (which
    the recording widens by the PD's Coulomb level fs, left out of the prediction)."""
    result, rrd = runs["robust"]
    trace = governor_trace(result.supervisor)
    robust = trace.robust
    assert robust is not None
    chain = [
        robust.torque_lo_nm,
        robust.torque_nominal_lo_nm,
        robust.torque_nominal_hi_nm,
        robust.torque_hi_nm,
    ]
    finite = np.all([np.isfinite(a) for a in chain], axis=0)
    assert finite.any()
    for lower, upper in itertools.pairwise(chain):
        assert np.all(lower[finite] <= upper[finite])
    assert np.all(robust.q_lo_rad[finite] <= robust.q_hi_rad[finite])
    strictly_wider = False
    for j, name in enumerate(result.arm.joint_names):
        series = [rrd_scalars(rrd, f"/governor/robust/{name}/{leaf}") for leaf in TORQUES]
        for times, _ in series:
            np.testing.assert_allclose(times, trace.t_s, rtol=0, atol=1e-9)
        values = np.asarray([v for _, v in series])  # (4, K) in TORQUES order
        assert np.all(np.diff(values, axis=0) >= 0.0), name
        fs = result.arm.coulomb_nm[j]
        for recorded, array, sign in zip(values, chain, (-1, -1, 1, 1), strict=True):
            np.testing.assert_array_equal(recorded, array[:, 0, j] + sign * fs)
        strictly_wider |= bool(np.any(values[0] < values[1]) or np.any(values[3] > values[2]))
    assert strictly_wider, "the set's vertices never widened the nominal's torques"


def test_angle_envelope_strips_are_the_sets_bounds(runs) -> None:
    """Each update's set_lo / set_hi strip holds each predicted sample's bound as a step
    (two points at y = -q) over the sample; the lower bound is drawn below the upper."""
    result, rrd = runs["robust"]
    robust = governor_trace(result.supervisor).robust
    n_pred = result.supervisor.settings.horizon
    for j, name in enumerate(result.arm.joint_names):
        lo = _strips(rrd, f"/governor/prediction/{name}/set_lo")
        hi = _strips(rrd, f"/governor/prediction/{name}/set_hi")
        assert len(lo) == len(hi) == robust.q_lo_rad.shape[0]
        for k, (strip_lo, strip_hi) in enumerate(zip(lo, hi, strict=True)):
            assert strip_lo.shape == strip_hi.shape == (2 * n_pred, 2)
            np.testing.assert_allclose(strip_lo[:, 1], -np.repeat(robust.q_lo_rad[k, :, j], 2))
            np.testing.assert_allclose(strip_hi[:, 1], -np.repeat(robust.q_hi_rad[k, :, j], 2))
            np.testing.assert_array_equal(strip_lo[:, 0], strip_hi[:, 0])
            assert np.all(np.diff(strip_lo[:, 0]) >= 0.0)  # left to right over the horizon
            assert np.all(strip_lo[:, 1] >= strip_hi[:, 1])  # y-down: lower q drawn lower


def test_recorded_estimate_is_the_runs(runs) -> None:
    result, rrd = runs["robust"]
    summary = result.metrics["governor"]["robust"]
    _, inertia = rrd_scalars(rrd, "/governor/robust/inertia_estimate")
    _, payload = rrd_scalars(rrd, "/governor/robust/payload_estimate_kg")
    _, members = rrd_scalars(rrd, "/governor/robust/members")
    assert inertia[0] == pytest.approx(1.0) and payload[0] == pytest.approx(0.0)  # nominal first
    assert all(0.7 - 1e-9 <= x <= 1.3 + 1e-9 for x in inertia)
    assert all(-1e-9 <= x <= 1.0 + 1e-9 for x in payload)
    # the last update's estimate is the one the run reports
    assert inertia[-1] == pytest.approx(summary["estimate"]["inertia"], abs=1e-12)
    assert payload[-1] == pytest.approx(summary["estimate"]["payload_kg"], abs=1e-12)
    assert members[0] == len(summary["vertices"]) == 4
    assert all(m == round(m) and 0 <= m <= 4 for m in members)


def test_updates_without_a_prediction_are_left_out(tmp_path: Path) -> None:
    """NaN marks an update (or a sample) without a prediction: its scalars are not sent
    and its samples are skipped in the strips."""
    data, robust = with_robust()
    gov = data.governor
    assert isinstance(gov, GovernorTrace)
    k, n_pred, _ = robust.q_lo_rad.shape
    envelope = {name: getattr(robust, name).copy() for name in ROBUST_ENVELOPE}
    for array in envelope.values():
        array[3] = np.nan  # no prediction at update 3
        array[5, 2:] = np.nan  # update 5 predicted its first two samples only
    data = dataclasses.replace(
        data, governor=dataclasses.replace(gov, robust=dataclasses.replace(robust, **envelope))
    )
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    check_documented_recording(
        out,
        ["shoulder", "elbow"],
        governor=True,
        fallback_kinds=set(gov.fallback_kind),
        robust=True,
    )
    times, _ = rrd_scalars(out, "/governor/robust/shoulder/torque_hi")
    np.testing.assert_allclose(times, np.delete(gov.t_s, 3), rtol=0, atol=1e-9)
    assert len(rrd_scalars(out, "/governor/robust/members")[0]) == k  # finite throughout
    strips = _strips(out, "/governor/prediction/elbow/set_lo")
    assert [len(s) for s in strips] == [
        0 if i == 3 else 4 if i == 5 else 2 * n_pred for i in range(k)
    ]
    assert rrd_entities(out)["/governor/robust/inertia_estimate"]["temporal"] == k


@pytest.mark.parametrize(
    ("field", "bad", "message"),
    [
        (
            "q_lo_rad",
            np.zeros((40, 14, 2)),
            r"governor\.robust\.q_lo_rad has shape \(40, 14, 2\), expected \(K=40, Np=15, n=2\)",
        ),
        (
            "torque_nominal_hi_nm",
            np.zeros((40, 15)),
            r"governor\.robust\.torque_nominal_hi_nm has shape \(40, 15\), "
            r"expected \(K=40, Np=15, n=2\)",
        ),
        (
            "inertia_estimate",
            np.ones(39),
            r"governor\.robust\.inertia_estimate has shape \(39,\), expected \(K=40,\)",
        ),
        (
            "members",
            np.zeros((40, 1)),
            r"governor\.robust\.members has shape \(40, 1\), expected \(K=40,\)",
        ),
        (
            "torque_hi_nm",
            np.full((40, 15, 2), np.inf),
            r"governor\.robust\.torque_hi_nm .*non-finite",
        ),
        (
            "payload_estimate_kg",
            np.full(40, np.nan),
            r"governor\.robust\.payload_estimate_kg .*NaN",
        ),
        ("members", -np.ones(40), r"governor\.robust\.members .*non-negative integers"),
        ("members", np.full(40, 1.5), r"governor\.robust\.members .*non-negative integers"),
    ],
)
def test_validation_names_the_field_and_the_expected_shape(
    tmp_path: Path, field: str, bad: np.ndarray, message: str
) -> None:
    data, _ = with_robust(**{field: bad})
    out = tmp_path / "run.rrd"
    with pytest.raises(RecordingError, match=message):
        write_recording(out, data)
    assert not out.exists()


def test_validation_rejects_another_type(tmp_path: Path) -> None:
    data, _ = with_robust()
    bad = dataclasses.replace(data, governor=dataclasses.replace(data.governor, robust={}))
    with pytest.raises(RecordingError, match=r"governor\.robust must be a RobustTrace or None"):
        write_recording(tmp_path / "run.rrd", bad)


def _view_contents(node) -> list[str]:
    """The contents queries of every view of a blueprint, depth first."""
    if isinstance(node, rrb.Blueprint):
        node = node.root_container
    if isinstance(node, rrb.View):
        return [str(node.contents)]
    return [query for child in node.contents for query in _view_contents(child)]


def test_layout_shows_the_set_beside_the_torque_limits() -> None:
    """Robust: each torque plot adds the joint's set torques (its limit lines are in that
    plot already) and the governor's row an estimate plot; nominal: neither."""
    data, _ = with_robust()
    queries = " ".join(_view_contents(build_blueprint(validate(data))))
    for part in ("shoulder", "elbow"):
        assert f"/governor/robust/{part}/**" in queries
    assert "/governor/robust/inertia_estimate" in queries
    nominal = dataclasses.replace(data, governor=dataclasses.replace(data.governor, robust=None))
    assert "/governor/robust" not in " ".join(_view_contents(build_blueprint(validate(nominal))))


def test_robust_is_a_reserved_joint_name(tmp_path: Path) -> None:
    data = dataclasses.replace(synthetic_data(2, governor=False), joint_names=["robust", "elbow"])
    with pytest.raises(RecordingError, match=r"joint_names\[0\]='robust' is reserved"):
        write_recording(tmp_path / "run.rrd", data)


NEAR_LIMIT = 0.5
"""Physics steps whose commanded torque is at least this share of its limit: there the
applied sample is simulated on the nonlinear closed loop (far from the limits the
linearised prediction is off by up to 0.23 N m, which no row needs)."""


@pytest.fixture(scope="module")
def envelope_runs():
    """The robust governor (no noise) on the nominal plant, a heavy one and one with a
    payload: the paper's step, 1 s each."""
    plants = {"nominal": {}, "heavy": {"plant_inertia_scale": 1.3}, "payload": {"payload_kg": 1.0}}
    return {
        name: run(RunConfig("governor-constrained", duration_s=1.0, robust=ROBUST, **kw))
        for name, kw in plants.items()
    }


def _envelope_excess(result, lo: np.ndarray, hi: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """(T, n) how far ``tau`` leaves the per-update band [lo, hi] (K, n), at each physics
    step of the update's applied sample (-inf where no update covers a step)."""
    m = result.supervisor.substeps
    out = np.full(tau.shape, -np.inf)
    for k in range(lo.shape[0]):
        idx = np.arange(k * m, min((k + 1) * m, tau.shape[0]))
        out[idx] = np.maximum(tau[idx] - hi[k], lo[k] - tau[idx])
    return out


def test_the_gap_to_the_envelope_is_the_coulomb_term(envelope_runs) -> None:
    """The commanded torque passes the predicted envelope by about fs; less its Coulomb
    term it stays inside wherever it nears its limit."""
    result = envelope_runs["nominal"]
    robust = governor_trace(result.supervisor).robust
    lo, hi = robust.torque_lo_nm[:, 0], robust.torque_hi_nm[:, 0]
    fs = result.arm.coulomb_nm
    near = np.abs(result.tau_cmd) >= NEAR_LIMIT * result.arm.torque_limits_nm
    gap = _envelope_excess(result, lo, hi, result.tau_cmd)
    assert np.all(gap.max(axis=0) >= 0.9 * fs)
    without = result.tau_cmd - fs * coulomb_sign(result.qd, COULOMB_DEADBAND_RAD_S)
    assert near.any(axis=0).all()
    assert np.all(_envelope_excess(result, lo, hi, without)[near] <= 0.0)


@pytest.mark.parametrize("plant", ["nominal", "heavy", "payload"])
def test_the_recorded_band_holds_the_commanded_torque(envelope_runs, plant, tmp_path: Path) -> None:
    """Read back from the file, the set's band (widened by fs) holds the commanded torque
    at every physics step near its limit, on every plant of the set."""
    result = envelope_runs[plant]
    data = recording_data(result)
    np.testing.assert_array_equal(data.governor.robust.coulomb_nm, result.arm.coulomb_nm)
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    near = np.abs(result.tau_cmd) >= NEAR_LIMIT * result.arm.torque_limits_nm
    assert near.any()
    for j, name in enumerate(result.arm.joint_names):
        t_lo, lo = rrd_scalars(out, f"/governor/robust/{name}/torque_lo")
        t_hi, hi = rrd_scalars(out, f"/governor/robust/{name}/torque_hi")
        for times in (t_lo, t_hi):  # one value per update
            np.testing.assert_allclose(times, result.supervisor.t_log, atol=1e-9)
        gap = _envelope_excess(
            result, np.asarray(lo)[:, None], np.asarray(hi)[:, None], result.tau_cmd[:, j : j + 1]
        )
        assert np.all(gap[near[:, j : j + 1]] <= 0.0), name


def test_the_band_is_widened_by_both_and_says_so(tmp_path: Path) -> None:
    """With fs and the noise's effect the recorded band is the predicted one widened by
    their sum, on both sides, and the series' names say which widening is in."""
    from rerun.chunk import RrdReader

    data, robust = with_robust(2)
    k = robust.torque_hi_nm.shape[0]
    coulomb = np.array([1.5, 0.9])
    noise = np.linspace(0.0, 2.0, 2 * k).reshape(k, 2)
    widened = dataclasses.replace(robust, coulomb_nm=coulomb, noise_torque_nm=noise)
    gov = dataclasses.replace(data.governor, robust=widened)
    out = tmp_path / "run.rrd"
    write_recording(out, dataclasses.replace(data, governor=gov))
    for j, name in enumerate(("shoulder", "elbow")):
        for leaf, key, sign in (
            ("torque_hi", "torque_hi_nm", 1.0),
            ("torque_lo", "torque_lo_nm", -1.0),
            ("torque_nominal_hi", "torque_nominal_hi_nm", 1.0),
        ):
            _, values = rrd_scalars(out, f"/governor/robust/{name}/{leaf}")
            expected = getattr(robust, key)[:, 0, j] + sign * (coulomb[j] + noise[:, j])
            np.testing.assert_allclose(values, expected, rtol=0, atol=1e-12)
    names = set()
    for chunk in RrdReader(out).stream():
        if chunk.entity_path.startswith("/governor/robust/shoulder/") and chunk.is_static:
            names.update(chunk.to_record_batch().column("SeriesLines:names").to_pylist()[0])
    assert names == {"set: predicted ± fs ± noise", "nominal: predicted ± fs ± noise"}
