"""The robust governor's torque envelope against the torque the PD commands.

The governor predicts the PD's torque without its Coulomb compensation fs sign(qdot)
(the torque rows are tightened by fs instead), so the commanded torque leaves the
predicted envelope by up to fs; the recording widens the envelope by the trace's
``coulomb_nm`` (the arm's Coulomb levels) and ``noise_torque_nm``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from helpers import rrd_scalars
from refgov.pd import COULOMB_DEADBAND_RAD_S, coulomb_sign
from refgov.recording import write_recording
from refgov.recording.traces import governor_trace
from refgov.rundir import recording_data
from refgov.simulation import RunConfig, run
from test_recording_robust import _with_robust

ROBUST = "inertia=0.7:1.3,payload=0:1"
NEAR_LIMIT = 0.5
"""Physics steps whose commanded torque is at least this share of its limit: there the
applied sample is simulated on the nonlinear closed loop (far from the limits the
linearised prediction is off by up to 0.23 N m, which no row needs)."""


@pytest.fixture(scope="module")
def runs():
    """The robust governor (no noise) on the nominal plant, a heavy one and one with a
    payload: the paper's step, 1 s each."""
    plants = {"nominal": {}, "heavy": {"plant_inertia_scale": 1.3}, "payload": {"payload_kg": 1.0}}
    return {
        name: run(RunConfig("governor-constrained", duration_s=1.0, robust=ROBUST, **kw))
        for name, kw in plants.items()
    }


def _excess(result, lo: np.ndarray, hi: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """(T, n) how far ``tau`` leaves the per-update band [lo, hi] (K, n), at each physics
    step of the update's applied sample (-inf where no update covers a step)."""
    m = result.supervisor.substeps
    out = np.full(tau.shape, -np.inf)
    for k in range(lo.shape[0]):
        idx = np.arange(k * m, min((k + 1) * m, tau.shape[0]))
        out[idx] = np.maximum(tau[idx] - hi[k], lo[k] - tau[idx])
    return out


def test_the_gap_to_the_envelope_is_the_coulomb_term(runs) -> None:
    """The commanded torque passes the predicted envelope by about fs; less its Coulomb
    term it stays inside wherever it nears its limit."""
    result = runs["nominal"]
    robust = governor_trace(result.supervisor).robust
    lo, hi = robust.torque_lo_nm[:, 0], robust.torque_hi_nm[:, 0]
    fs = result.arm.coulomb_nm
    near = np.abs(result.tau_cmd) >= NEAR_LIMIT * result.arm.torque_limits_nm
    gap = _excess(result, lo, hi, result.tau_cmd)
    assert np.all(gap.max(axis=0) >= 0.9 * fs)
    without = result.tau_cmd - fs * coulomb_sign(result.qd, COULOMB_DEADBAND_RAD_S)
    assert near.any(axis=0).all()
    assert np.all(_excess(result, lo, hi, without)[near] <= 0.0)


@pytest.mark.parametrize("plant", ["nominal", "heavy", "payload"])
def test_the_recorded_band_holds_the_commanded_torque(runs, plant, tmp_path: Path) -> None:
    """Read back from the file, the set's band (widened by fs) holds the commanded torque
    at every physics step near its limit, on every plant of the set."""
    result = runs[plant]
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
        gap = _excess(
            result, np.asarray(lo)[:, None], np.asarray(hi)[:, None], result.tau_cmd[:, j : j + 1]
        )
        assert np.all(gap[near[:, j : j + 1]] <= 0.0), name


def test_the_band_is_widened_by_both_and_says_so(tmp_path: Path) -> None:
    """With fs and the noise's effect the recorded band is the predicted one widened by
    their sum, on both sides, and the series' names say which widening is in."""
    from rerun.chunk import RrdReader

    data, robust = _with_robust(2)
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
