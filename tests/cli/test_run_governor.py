"""``refgov run`` with the governor scenarios, in-process through ``refgov.cli.main``: the
governor's metrics and recording, the solver, the prediction and deadline flags, the
robust governor's set and plant, the fallback warning, and bad input as one line."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

import refgov.supervisors as supervisors_module
from helpers.cli import call
from helpers.governor import governor_with
from helpers.rrd import check_documented_recording, run_rerun
from helpers.runs import UNCERTAINTY_SET
from refgov.cli import main
from refgov.governor.solver import available_solvers
from refgov.uncertainty import UncertaintySet

GOVERNOR_KEYS = {
    "solver",
    "steps",
    "qp_failures",
    "fallbacks",
    "step_ms",
    "linearize_ms",
    "build_ms",
    "solve_ms",
}


TIMING_KEYS = ("step_ms", "linearize_ms", "build_ms", "solve_ms")


@pytest.fixture(scope="module")
def constrained_run(tmp_path_factory):
    """``refgov run governor-constrained --duration 1 --out DIR``, run once."""
    out = tmp_path_factory.mktemp("gov_cli") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(out.parent)
        code = main(["run", "governor-constrained", "--duration", "1", "--out", str(out)])
    assert mujoco.get_mjcb_control() is None
    return code, out


def _check_governor_entry(metrics: dict, solver: str, steps: int) -> None:
    """The ``governor`` entry of a paper-case run's metrics.json, against the run."""
    gov = metrics["governor"]
    assert gov.keys() >= GOVERNOR_KEYS, GOVERNOR_KEYS - gov.keys()
    assert gov["solver"] == solver
    assert gov["steps"] == steps
    assert gov["constrained"] is True
    assert gov["max_increment_rad"] == 1.0  # the constrained default
    assert gov["disturbance_gain"] == 0.0  # v(k) off by default
    # the paper's case never fails a QP and never reaches the refinement cap (README)
    assert gov["qp_failures"] == 0
    assert gov["fallbacks"] == {}
    assert gov["events"] == []
    assert gov["refinement_cap_steps"] == 0
    # the 1 rad increment bound binds in some plans, never on an applied move (README)
    assert gov["increment_bound_active_steps"] > 0
    assert gov["increment_bound_applied_steps"] == 0
    # every step is either a closed-form step or a solver step, and both happen: the
    # transient needs the solver, the rest of the run does not
    assert gov["closed_form_steps"] + gov["solver_steps"] == steps
    assert gov["closed_form_steps"] > 0 and gov["solver_steps"] > 0
    assert gov["solve_ms"]["max"] > 0 and gov["solve_call_ms"]["max"] > 0
    # a step contains its linearisation, build and solve: each statistic of step_ms is
    # at least the same statistic of the others (order statistics of a_i >= b_i)
    for key in TIMING_KEYS:
        stats = gov[key]
        assert set(stats) == {"median", "p99", "max"}, (key, stats)
        assert all(isinstance(v, float) and math.isfinite(v) for v in stats.values())
        assert 0.0 <= stats["median"] <= stats["p99"] <= stats["max"], (key, stats)
        for stat in ("median", "p99", "max"):
            assert gov["step_ms"][stat] >= stats[stat], (key, stat)
    assert gov["linearize_ms"]["median"] > 0
    # the steps run inside the timed loop, in ms: at least half of them take the median
    wall_ms = metrics["wall_s"] * 1e3
    assert gov["step_ms"]["max"] <= wall_ms
    assert 0.5 * steps * gov["step_ms"]["median"] <= wall_ms


def _check_references(out, steps: int) -> None:
    """trajectory.npz: the PD's reference changes only at the governor's updates, every
    Ts, one update per counted step, starting where the arm rests."""
    with np.load(out / "trajectory.npz") as npz:
        q_ref, q = npz["q_ref"], npz["q"]
    n_sub = round(0.05 / 0.001)
    assert len(q_ref) == steps * n_sub
    blocks = q_ref.reshape(steps, n_sub, -1)
    np.testing.assert_array_equal(blocks, np.repeat(blocks[:, :1], n_sub, axis=1))
    assert np.all(np.abs(np.diff(blocks[:, 0], axis=0)).max(axis=1) <= 1.0 + 1e-6)
    # the first move leaves the rest position by at most one increment
    assert np.abs(q_ref[0] - q[0]).max() <= 1.0 + 1e-6


def test_run_writes_governor_metrics(constrained_run):
    code, out = constrained_run
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "governor-constrained"
    _check_governor_entry(metrics, "clarabel", steps=20)  # 1 s / 0.05 s
    _check_references(out, steps=20)
    config = json.loads((out / "config.json").read_text())
    assert config["solver"] == "clarabel"
    # the constraints held on this run as well
    assert metrics["torque_violation_nm"] == [0.0, 0.0]


def test_recording_with_governor_verifies(constrained_run):
    code, out = constrained_run
    assert code == 0
    rrd = out / "recording.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 0
    verify = run_rerun("rrd", "verify", str(rrd))
    assert verify.returncode == 0, verify.stdout + verify.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    found = check_documented_recording(
        rrd,
        ["shoulder", "elbow"],
        governor=True,
        fallback_kinds=set(metrics["governor"]["fallbacks"]),
        geom_kinds={"capsules", "cylinders"},
        nsl=True,
    )
    assert found["/governor/active_constraints"]["temporal"] == metrics["governor"]["steps"]


@pytest.mark.skipif("daqp" not in available_solvers(), reason="daqp not installed")
def test_run_with_daqp_records_it(tmp_path, capsys):
    out = tmp_path / "daqp"
    code, _, err = call(
        [
            "run",
            "governor-constrained",
            "--duration",
            "1",
            "--solver",
            "daqp",
            "--no-recording",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    _check_governor_entry(metrics, "daqp", steps=20)
    _check_references(out, steps=20)
    assert json.loads((out / "config.json").read_text())["solver"] == "daqp"
    assert metrics["torque_violation_nm"] == [0.0, 0.0]


def test_unknown_solver_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "nested" / "never"
    code, stdout, err = call(
        ["run", "governor-constrained", "--duration", "1", "--solver", "nope", "--out", out],
        capsys,
    )
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "nope" in lines[0]
    for name in available_solvers():
        assert name in lines[0]
    assert stdout == ""
    assert not out.exists()
    assert not (tmp_path / "nested").exists()
    assert list(tmp_path.iterdir()) == []


def test_cli_prediction_and_deadline(tmp_path, capsys):
    from helpers.cli import call

    out = tmp_path / "point"
    code, stdout, _ = call(
        [
            "run",
            "governor-constrained",
            "--prediction",
            "point",
            "--target=0.49,3.248",
            "--initial=0.655,-2.601",
            "--duration",
            "1",
            "--deadline-ms",
            "50",
            "--no-recording",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0, stdout
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    config = json.loads((out / "config.json").read_text())
    assert metrics["governor"]["prediction"] == "point" == config["prediction"]
    assert metrics["governor"]["deadline_ms"] == 50.0 == config["deadline_ms"]
    assert metrics["torque_violation_nm"][0] > 10.0  # the swing breaks the point model


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--deadline-ms", "abc"], "refgov: error: --deadline-ms 'abc': expected a number\n"),
        (["--deadline-ms", "0"], "error: deadline 0.0 ms: expected a positive time in ms\n"),
        (["--prediction", "exact"], "invalid choice: 'exact'"),
    ],
)
def test_cli_bad_prediction_settings_exit_2(argv, message, tmp_path, capsys):
    from helpers.cli import call

    out = tmp_path / "bad"
    code, _, err = call(["run", "governor-constrained", *argv, "--out", out], capsys)
    assert code == 2
    assert err.count("\n") == 1 and message in err
    assert not out.exists()


def test_cli_warns_of_fallbacks(tmp_path, capsys, monkeypatch):
    """A run that completes on fallbacks is never silent: one warning line on stderr."""
    from helpers.cli import call
    from refgov.governor.solver import QPResult

    def failing(P, q, G, h, solver):
        return QPResult(False, "forced failure (test)", None, 0.0, solver)

    monkeypatch.setattr(supervisors_module, "build_governor", governor_with(failing))
    out = tmp_path / "held"
    code, _, err = call(
        ["run", "governor-constrained", "--duration", "0.5", "--no-recording", "--out", out],
        capsys,
    )
    assert code == 0
    assert err == (
        f"refgov: warning: governor fallbacks {{'hold': 10}} in 10 steps "
        f"(see {out / 'metrics.json'}, 'events')\n"
    )


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--robust", "inertia=1.3:0.7"], "--robust inertia=1.3:0.7"),
        (["--robust", "payload=-1:1"], "--robust payload=-1:1"),
        (["--robust", "stiffness=2"], "--robust 'stiffness=2'"),
        (["--payload-kg", "-1"], "--payload-kg '-1'"),
        (["--plant-inertia-scale", "0"], "--plant-inertia-scale '0'"),
        (["--noise-q", "nan"], "--noise-q 'nan'"),
        (["--noise-qd", "-0.1"], "--noise-qd '-0.1'"),
        (["--seed", "1.5"], "--seed '1.5'"),
    ],
)
def test_cli_bad_robust_or_plant_input_exits_2_with_one_line(argv, named, tmp_path, capsys):
    code = main(["run", "governor-constrained", "--out", str(tmp_path / "r"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and named in err[0], err
    assert not (tmp_path / "r").exists()


def test_cli_robust_run_writes_the_set_and_the_plant(tmp_path, capsys):
    import json

    out = tmp_path / "r"
    argv = ["run", "governor-constrained", "--duration", "1", "--out", str(out)]
    argv += ["--robust", UNCERTAINTY_SET, "--plant-inertia-scale", "1.3", "--payload-kg", "0.5"]
    argv += ["--noise-q", "5e-4", "--seed", "3", "--no-recording"]
    assert main(argv) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["robust"] == UncertaintySet.parse(UNCERTAINTY_SET).to_dict()
    assert (config["plant_inertia_scale"], config["payload_kg"]) == (1.3, 0.5)
    assert (config["noise_q_rad"], config["seed"]) == (5e-4, 3)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["governor"]["robust"]["set"] == config["robust"]
    assert max(metrics["torque_violation_nm"]) == 0.0
