"""``refgov run erg``: the run directory, its flags (--erg-*, --model, --keyframe, gains),
and bad input as one line on stderr, exit code 2, nothing written."""

from __future__ import annotations

import json

import pytest

from helpers.cli import call
from refgov.baselines.explicit_governor import DEFAULT_KAPPA_PER_S


def test_run_erg_writes_its_run_directory(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = call(["run", "erg", "--duration", "1", "--out", out], capsys)
    assert code == 0, err
    assert stdout.startswith(f"erg: wrote {out}")
    config = json.loads((out / "config.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert config["scenario"] == "erg" and config["governor"] == "erg"
    assert config["torque_saturation"] is True
    gov = metrics["governor"]
    assert gov["method"] == "erg" and gov["steps"] == 20
    assert gov["settings"]["kappa"] == DEFAULT_KAPPA_PER_S
    assert metrics["torque_violation_nm"] == [0.0, 0.0]
    assert (out / "recording.rrd").is_file()


def test_run_erg_says_which_limits_it_ignores(tmp_path, capsys):
    """The ERG has no collision or speed rows: where the run has them, one note says so
    (and none where it has neither)."""
    argv = ["run", "erg", "--duration", "0.1", "--no-recording", "--model", "panda_table"]
    code, _, err = call([*argv, "--velocity-limit", "2", "--out", tmp_path / "a"], capsys)
    assert code == 0, err
    notes = [line for line in err.splitlines() if "the ERG keeps" in line]
    assert len(notes) == 1, err
    assert "geom pairs" in notes[0] and "joint speed limits" in notes[0]
    code, _, err = call(["run", "erg", "--duration", "0.1", "--out", tmp_path / "b"], capsys)
    assert code == 0 and "the ERG keeps" not in err, err


def test_run_erg_takes_its_flags_the_arm_and_the_gains(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "run", "erg", "--model", "ur5e", "--keyframe", "home", "--kp", "150", "--kd", "24",
        "--target", "-1.2,-1.4,1.4,-1.6,-1.5,0.2", "--duration", "0.5", "--no-recording",
        "--erg-kappa", "40", "--erg-influence", "0.08", "--erg-smoothing", "0.01",
        "--erg-static-margin", "0.004", "--out", out,
    ]  # fmt: skip
    code, _, err = call(argv, capsys)
    assert code == 0, err
    config = json.loads((out / "config.json").read_text())
    assert config["kp"] == [150.0] * 6 and config["kd"] == [24.0] * 6
    assert config["keyframe"] == "home"
    assert config["target_rad"] == [-1.2, -1.4, 1.4, -1.6, -1.5, 0.2]
    expected = {
        "kappa": 40.0,
        "influence_rad": 0.08,
        "smoothing_rad": 0.01,
        "static_margin_rad": 0.004,
    }
    assert config["extra"] == {f"erg_{k}": v for k, v in expected.items()}
    settings = json.loads((out / "metrics.json").read_text())["governor"]["settings"]
    assert settings == expected


BAD = {
    "flag-with-another-scenario": (
        ["run", "governor-constrained", "--erg-kappa", "5"],
        ["--erg-kappa", "only with the erg scenario"],
    ),
    "negative-kappa": (["run", "erg", "--erg-kappa", "-2"], ["--erg-kappa", "'-2'", "> 0"]),
    "zero-smoothing": (["run", "erg", "--erg-smoothing", "0"], ["--erg-smoothing", "> 0"]),
    "influence-inside-static-margin": (
        ["run", "erg", "--erg-influence", "0.004"],
        ["--erg-influence", "0.004", "static margin"],
    ),
    "not-a-number": (["run", "erg", "--erg-static-margin", "wide"], ["--erg-static-margin"]),
    "zoh": (["run", "erg", "--pd-mode", "zoh"], ["pd_mode 'zoh'", "physics"]),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_erg_input_exits_2_with_one_line(case, tmp_path, capsys):
    argv, shown = BAD[case]
    code, stdout, err = call([*argv, "--out", tmp_path / "out"], capsys)
    assert code == 2, err
    assert stdout == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("refgov: error: "), err
    for text in shown:
        assert text in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []
