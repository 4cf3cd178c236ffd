"""The ``refgov`` command line: in-process through ``refgov.cli.main`` and once as the
installed console script."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import mujoco
import numpy as np
import pytest

from helpers.cli import call
from helpers.paper import Q_LIMITS_DEG, TAU_MAX_NM, TIMESTEP_S
from refgov.cli import main
from refgov.display import number

SCENARIO_NAMES = [
    "pd-unconstrained",
    "pd-saturated",
    "governor-unconstrained",
    "governor-constrained",
    "erg",
]
METRICS_KEYS = {
    "scenario",
    "target_rad",
    "initial_rad",
    "duration_s",
    "peak_commanded_torque_nm",
    "peak_applied_torque_nm",
    "torque_limit_nm",
    "torque_violation_nm",
    "q_min_rad",
    "q_max_rad",
    "joint_limits_rad",
    "joint_violation_rad",
    "overshoot_deg",
    "settling_time_s",
    "final_error_rad",
    "iae_rad_s",
    "wall_s",
    "governor",
    "admissible_target_rad",
    "final_admissible_error_rad",
    "settling_target_rad",
    "settling_band_rad",
    "settled_at_s",
    "final_settling_error_rad",
    "limits_exceeded",
}
ARRAY_KEYS = {"t", "q", "qd", "q_ref", "tau_cmd", "tau_applied", "target"}


def console_script() -> Path:
    path = Path(sys.executable).parent / "refgov"
    assert path.is_file(), f"console script not installed at {path}"
    return path


# ------------------------------------------------------------------- scenarios


def test_scenarios_lists_the_scenario_names(capsys):
    code, out, err = call(["scenarios"], capsys)
    assert code == 0
    assert out.splitlines() == SCENARIO_NAMES
    assert out.endswith("\n")
    assert err == ""


def test_console_script_scenarios(tmp_path):
    proc = subprocess.run(
        [str(console_script()), "scenarios"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == SCENARIO_NAMES
    assert proc.stderr == ""


def test_console_script_bad_input_exits_2(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(console_script()), "run", "no-such-scenario", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1
    assert "no-such-scenario" in proc.stderr
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------- bad input

BAD_INPUTS = {
    "unknown-scenario": (["run", "pd-nope"], "pd-nope"),
    "target-1,x": (["run", "pd-saturated", "--target", "1,x"], "1,x"),
    "target-abc": (["run", "pd-saturated", "--target", "abc"], "abc"),
    "target-empty": (["run", "pd-saturated", "--target="], "--target"),
    "target-inf": (["run", "pd-saturated", "--target", "1,inf"], "1,inf"),
    "target-3-joints": (["run", "pd-saturated", "--target", "1,2,3"], "3"),
    "initial-3-joints": (["run", "pd-saturated", "--initial", "0,0,0"], "initial"),
    "duration-0": (["run", "pd-saturated", "--duration", "0"], "--duration"),
    "duration-neg": (["run", "pd-saturated", "--duration", "-1"], "-1"),
    "duration-neg-eq": (["run", "pd-saturated", "--duration=-1"], "-1"),
    "duration-nan": (["run", "pd-saturated", "--duration", "nan"], "nan"),
    "duration-text": (["run", "pd-saturated", "--duration", "five"], "five"),
    "duration-one-step": (["run", "pd-saturated", "--duration", "0.001"], "0.001"),
    "bad-reference": (["run", "pd-saturated", "--reference", "ramp"], "ramp"),
    "missing-model": (["run", "pd-saturated", "--model", "no_such_model.xml"], "no_such_model"),
    "no-command": ([], ""),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS), ids=list(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line_and_no_directory(case, tmp_path, capsys):
    argv, shown = BAD_INPUTS[case]
    if argv:
        argv = [*argv, "--out", tmp_path / "run"]
    code, out, err = call(argv, capsys)
    assert code == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("refgov: error: ")
    assert shown in lines[0]
    # nothing written, not even a hidden staging directory
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "below", [None, "sub"], ids=["out-is-a-file", "out-under-a-file-is-unwritable"]
)
def test_out_on_a_regular_file(tmp_path, capsys, below):
    afile = tmp_path / "afile"
    afile.write_text("keep me\n")
    target = afile if below is None else afile / below
    code, out, err = call(["run", "pd-saturated", "--duration", "0.1", "--out", target], capsys)
    assert code == 2
    assert out == ""
    assert len(err.splitlines()) == 1
    assert str(target) in err
    assert [p.name for p in tmp_path.iterdir()] == ["afile"]
    assert afile.read_text() == "keep me\n"


def test_bad_input_with_nested_out_leaves_no_directory(tmp_path, capsys):
    nested = tmp_path / "new_parent" / "run"
    code, _, err = call(["run", "pd-saturated", "--target", "1,2,3", "--out", nested], capsys)
    assert code == 2
    assert len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


# -------------------------------------------------------------------- good run


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """``refgov run pd-saturated --duration 0.5 --out DIR --no-recording``."""
    parent = tmp_path_factory.mktemp("good")
    out = parent / "run"
    code = main(["run", "pd-saturated", "--duration", "0.5", "--out", str(out), "--no-recording"])
    assert code == 0
    assert mujoco.get_mjcb_control() is None
    metrics = json.loads((out / "metrics.json").read_text())
    config = json.loads((out / "config.json").read_text())
    with np.load(out / "trajectory.npz") as npz:
        arrays = {key: npz[key] for key in npz.files}
    return parent, out, metrics, config, arrays


def test_good_run_files(good_run):
    parent, out, _, _, arrays = good_run
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json",
        "metrics.json",
        "trajectory.npz",
    ]
    assert not (out / "recording.rrd").exists()
    # the staging directory was renamed into place: nothing else beside the run
    assert [p.name for p in parent.iterdir()] == ["run"]
    assert set(arrays) == ARRAY_KEYS


def test_good_run_trajectory(good_run):
    *_, arrays = good_run
    steps = round(0.5 / TIMESTEP_S)
    assert arrays["t"].shape == (steps,)
    for key in ARRAY_KEYS - {"t"}:
        assert arrays[key].shape == (steps, 2), key
        assert np.all(np.isfinite(arrays[key])), key
    np.testing.assert_allclose(arrays["t"], np.arange(steps) * TIMESTEP_S, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(arrays["target"], np.ones((steps, 2)))
    np.testing.assert_array_equal(arrays["q"][0], [0.0, 0.0])
    np.testing.assert_allclose(
        arrays["tau_applied"],
        np.clip(arrays["tau_cmd"], -TAU_MAX_NM, TAU_MAX_NM),
        rtol=0,
        atol=1e-9,
    )


def test_good_run_metrics_contract(good_run):
    _, _, m, _, _ = good_run
    assert set(m) >= METRICS_KEYS
    assert m["scenario"] == "pd-saturated"
    assert m["target_rad"] == [1.0, 1.0]
    assert m["initial_rad"] == [0.0, 0.0]
    assert m["duration_s"] == 0.5
    assert m["governor"] is None
    assert isinstance(m["wall_s"], float) and m["wall_s"] > 0
    assert m.get("diverged") is False
    assert m["limits_exceeded"] is True  # the paper's step saturates both joints
    for key in METRICS_KEYS - {"scenario", "duration_s", "wall_s", "governor", "limits_exceeded"}:
        assert len(m[key]) == 2, key
    np.testing.assert_allclose(m["torque_limit_nm"], TAU_MAX_NM, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m["joint_limits_rad"], np.deg2rad(Q_LIMITS_DEG), rtol=0, atol=1e-12)


def test_good_run_metrics_agree_with_trajectory(good_run):
    *_, m, _, a = good_run
    q, tau_cmd, tau_applied = a["q"], a["tau_cmd"], a["tau_applied"]
    goal = np.ones(2)
    limits = TAU_MAX_NM
    # JSON round-trips floats exactly: these are equalities
    np.testing.assert_array_equal(m["peak_commanded_torque_nm"], np.abs(tau_cmd).max(axis=0))
    np.testing.assert_array_equal(m["peak_applied_torque_nm"], np.abs(tau_applied).max(axis=0))
    np.testing.assert_allclose(
        m["torque_violation_nm"],
        np.maximum(np.abs(tau_cmd).max(axis=0) - limits, 0.0),
        rtol=0,
        atol=1e-12,
    )
    assert min(m["torque_violation_nm"]) > 0  # the paper's step saturates both joints
    np.testing.assert_allclose(m["peak_applied_torque_nm"], limits, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(m["q_min_rad"], q.min(axis=0))
    np.testing.assert_array_equal(m["q_max_rad"], q.max(axis=0))
    lo, hi = np.deg2rad(Q_LIMITS_DEG).T
    np.testing.assert_allclose(
        m["joint_violation_rad"],
        np.maximum(np.maximum(lo - q.min(axis=0), q.max(axis=0) - hi), 0.0),
        rtol=0,
        atol=1e-12,
    )
    np.testing.assert_allclose(
        m["overshoot_deg"], np.degrees(np.maximum(q.max(axis=0) - goal, 0.0)), rtol=0, atol=1e-9
    )
    np.testing.assert_allclose(m["final_error_rad"], goal - q[-1], rtol=0, atol=0)
    np.testing.assert_allclose(
        m["iae_rad_s"], np.abs(a["target"] - q).sum(axis=0) * TIMESTEP_S, rtol=1e-9, atol=0
    )
    band = 0.02  # 2 % of the unit step
    for j, settled in enumerate(m["settling_time_s"]):
        err = np.abs(q[:, j] - goal[j])
        if settled is None:
            assert err[-1] > band
        else:
            k = round(settled / TIMESTEP_S)
            assert np.all(err[k:] <= band)
            assert k == 0 or err[k - 1] > band


def test_good_run_config(good_run):
    *_, config, _ = good_run
    assert config["scenario"] == "pd-saturated"
    assert config["duration_s"] == 0.5
    assert config["target_rad"] == [1.0, 1.0]
    assert config["joint_names"] == ["shoulder", "elbow"]
    assert config["torque_saturation"] is True
    versions = config["versions"]
    assert versions["refgov"] == version("refgov")
    assert versions["mujoco"] == version("mujoco") == mujoco.__version__
    assert versions["rerun-sdk"] == version("rerun-sdk")


def test_good_run_prints_a_summary(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = call(
        ["run", "pd-unconstrained", "--duration", "1", "--out", out, "--no-recording"], capsys
    )
    assert code == 0
    lines = stdout.splitlines()
    assert lines[0] == f"pd-unconstrained: wrote {out}"
    m = json.loads((out / "metrics.json").read_text())
    # PD alone asks for more than the limits: one warning line says so, with the
    # metrics' figures (exit 0 without --strict)
    torque, joint = m["torque_violation_nm"], m["joint_violation_rad"]
    assert torque[0] > 0 and torque[1] > 0 and joint[0] > 0 and joint[1] == 0
    assert err.splitlines() == [
        "refgov: warning: limits exceeded: torque commanded over its limit: "
        f"shoulder by {number(torque[0])} N m, elbow by {number(torque[1])} N m; "
        f"joint past its range: shoulder by {number(joint[0])} rad "
        f"(see {out / 'metrics.json'})"
    ]
    printed = {}
    for line in lines[1:]:
        label, _, value = line.strip().partition("  ")
        printed[label] = value.strip()

    def vector(key: str) -> list[float | None]:
        items = [v.strip() for v in printed[key].strip("[]").split(",")]
        return [None if v == "never" else float(v) for v in items]

    # each printed figure is its metrics.json value, to the 4 significant digits shown
    for label, key in (
        ("peak commanded torque [N m]", "peak_commanded_torque_nm"),
        ("torque limit [N m]", "torque_limit_nm"),
        ("torque violation [N m]", "torque_violation_nm"),
        ("joint violation [rad]", "joint_violation_rad"),
        ("overshoot [deg]", "overshoot_deg"),
        ("final error [rad]", "final_settling_error_rad"),
    ):
        np.testing.assert_allclose(vector(label), m[key], rtol=5e-4, atol=0, err_msg=label)
    # the paper's step: joint 1 settles (0.78 s), joint 2 does not
    settled = vector("settled at [s]")
    assert settled[1] is None and m["settled_at_s"][1] is None
    assert settled[0] == pytest.approx(m["settled_at_s"][0], rel=5e-4)
    assert "target within limits [rad]" not in printed  # the goal is inside the range
    # no two printed figures coincide, so a line that printed another key's values
    # would fail above
    shown = [tuple(vector(label)) for label in printed]
    assert len(set(shown)) == len(shown) == 7
    assert "DIVERGED" not in stdout


def test_rerun_into_same_out_replaces_it(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "pd-saturated", "--out", out, "--no-recording"]
    assert call([*argv, "--duration", "0.5"], capsys)[0] == 0
    (out / "stale.txt").write_text("from an older run\n")
    assert call([*argv, "--duration", "0.3", "--target", "0.5,-0.5"], capsys)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json",
        "metrics.json",
        "trajectory.npz",
    ]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no .old / .partial left
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["duration_s"] == 0.3
    assert metrics["target_rad"] == [0.5, -0.5]
    with np.load(out / "trajectory.npz") as npz:
        assert npz["q"].shape == (300, 2)
        np.testing.assert_array_equal(npz["target"][-1], [0.5, -0.5])


def test_default_out_is_runs_scenario_under_cwd(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, _ = call(["run", "pd-unconstrained", "--duration", "0.05", "--no-recording"], capsys)
    assert code == 0
    assert (tmp_path / "runs" / "pd-unconstrained" / "metrics.json").is_file()
