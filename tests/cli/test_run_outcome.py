"""What ``refgov run`` says happened: clean numbers on stdout, one stderr line for a run
that exceeded a limit, ``--strict`` exiting 1 then, and a target beyond a limit shown as
settled at the limit."""

from __future__ import annotations

import json

import pytest

from helpers.cli import call
from refgov.display import values


def test_run_within_the_limits_is_quiet_and_strict_exits_0(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "governor-constrained", "--duration", "1", "--out", out, "--no-recording"]
    code, stdout, err = call([*argv, "--strict"], capsys)
    assert code == 0 and err == ""
    m = json.loads((out / "metrics.json").read_text())
    assert m["limits_exceeded"] is False
    assert max(m["torque_violation_nm"]) == 0 and max(m["joint_violation_rad"]) == 0
    assert "1.0000000" not in stdout and "None" not in stdout


def test_run_over_a_limit_warns_in_one_line_and_strict_exits_1(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "pd-saturated", "--duration", "0.5", "--out", out, "--no-recording"]
    code, stdout, err = call(argv, capsys)
    assert code == 0
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("refgov: warning: limits exceeded: ")
    assert "torque commanded over its limit: shoulder by " in lines[0]
    assert str(out / "metrics.json") in lines[0]
    assert json.loads((out / "metrics.json").read_text())["limits_exceeded"] is True
    code, stdout_strict, err_strict = call([*argv, "--strict"], capsys)
    assert code == 1
    assert err_strict == err and stdout_strict == stdout  # the same report, and the files
    assert (out / "metrics.json").is_file()


@pytest.mark.parametrize("strict", [False, True])
def test_a_target_beyond_its_limit_is_shown_settled_at_the_limit(tmp_path, capsys, strict):
    out = tmp_path / "run"
    argv = ["run", "governor-constrained", "--target", "1.3,1", "--duration", "2", "--out", out]
    code, stdout, err = call([*argv, "--no-recording", *(["--strict"] if strict else [])], capsys)
    assert code == 0 and err == ""
    m = json.loads((out / "metrics.json").read_text())
    rows = dict(line.strip().split("  ", 1) for line in stdout.splitlines()[1:])
    rows = {label: text.strip() for label, text in rows.items()}
    assert rows["target within limits [rad]"] == values(m["settling_target_rad"])
    assert rows["settled at [s]"] == values(m["settled_at_s"], none="never")
    assert "never" not in rows["settled at [s]"]
    assert rows["final error [rad]"] == values(m["final_settling_error_rad"])
