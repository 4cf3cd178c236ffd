"""``refgov run`` with the governor scenarios, in-process through ``refgov.cli.main``."""

from __future__ import annotations

import json
import math

import mujoco
import pytest
from rerun.chunk import RrdReader

from helpers import call, run_rerun
from refgov.cli import main
from refgov.governor.solver import available_solvers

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


def _check_governor_entry(gov: dict, solver: str, steps: int) -> None:
    assert gov.keys() >= GOVERNOR_KEYS, GOVERNOR_KEYS - gov.keys()
    assert gov["solver"] == solver
    assert gov["steps"] == steps
    assert isinstance(gov["qp_failures"], int) and gov["qp_failures"] >= 0
    assert isinstance(gov["fallbacks"], dict)
    assert all(isinstance(v, int) and v > 0 for v in gov["fallbacks"].values())
    counts: dict[str, int] = {}
    for event in gov["events"]:
        if event["kind"] != "qp_failed":
            counts[event["kind"]] = counts.get(event["kind"], 0) + 1
    if len(gov["events"]) < 100:  # the events list is capped at 100
        assert gov["fallbacks"] == counts
    for key in TIMING_KEYS:
        stats = gov[key]
        assert set(stats) == {"median", "p99", "max"}, (key, stats)
        # solve_ms is 0 on steps that need no solver (closed-form minimiser feasible)
        low = 0.0 if key == "solve_ms" else 1e-12
        assert all(isinstance(v, float) and math.isfinite(v) and v >= low for v in stats.values())
        assert stats["median"] <= stats["p99"] <= stats["max"], (key, stats)


def test_run_writes_governor_metrics(constrained_run):
    code, out = constrained_run
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "governor-constrained"
    _check_governor_entry(metrics["governor"], "clarabel", steps=20)  # 1 s / 0.05 s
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
    paths = {chunk.entity_path for chunk in RrdReader(rrd).stream()}
    for path in (
        "/governor/shoulder/reference",
        "/governor/elbow/reference",
        "/governor/prediction/shoulder",
        "/governor/active_constraints",
    ):
        assert path in paths, sorted(p for p in paths if p.startswith("/governor"))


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
    _check_governor_entry(metrics["governor"], "daqp", steps=20)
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
