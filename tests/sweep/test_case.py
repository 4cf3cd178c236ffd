"""Every RunConfig field a spec takes round-trips: drawn in ``[vary]``, its value in the
journal and in ``results.parquet`` rebuilds the case's RunConfig, and the case's
reproduce command writes the case's config.json. The fields are read from
``dataclasses.fields(RunConfig)``: a field added there without a value here fails.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
from pathlib import Path
from typing import Any

import pytest

from helpers.cli import call
from refgov.arm import load_arm
from refgov.defaults import resolve
from refgov.errors import ConfigError, OutputError
from refgov.simulation import RunConfig
from refgov.sweep.case import run_case
from refgov.sweep.journal import Journal
from refgov.sweep.report import case_command
from refgov.sweep.results import read_results, write_results
from refgov.sweep.runner import _start
from refgov.sweep.spec import parse_spec

# a value unlike the default for every field, floats with all their digits
NON_DEFAULT: dict[str, Any] = {
    "scenario": "pd-saturated",
    "target_rad": (0.12345678901234567, -1.0),
    "initial_rad": (0.1, 0.23456789012345678),
    "duration_s": 0.1234,
    "model": "panda.xml",
    "reference": "quintic",
    "quintic_time_s": 0.7654321098765432,
    "sample_time_s": 0.04,
    "pd_mode": "zoh",
    "kp": (400.5, 55.25),
    "kd": (9.5, 0.65),
    "solver": "daqp",
    "horizon": 30,
    "control_horizon": 3,
    "psi": (2.0, 3.5),
    "lam": (0.004, 0.0234),
    "max_increment_rad": 0.43210987654321,
    "plant_inertia_scale": 1.0987654321098765,
    "payload_kg": 0.3210987654321,
    "noise_q_rad": 1.2345678901234e-4,
    "noise_qd_rad_s": 2.345678901234e-3,
    "prediction": "point",
    "deadline_ms": 123.456789,
    "work_budget": 7,
    "torque_limit_nm": (200.5, 30.25),
    "robust": "inertia=0.8123456789012345:1.2,payload=0:0.5",
    "extra": {"disturbance_gain": 0.5},
    "keyframe": "home",
}
ALSO = {"robust": [{"inertia": [0.8123456789012345, 1.2], "noise_q": 5e-4}]}
"""Other forms of a value (an uncertainty set as a table of its fields)."""

BASE = {"scenario": "governor-constrained", "duration_s": 0.1}
OVERRIDES: dict[str, dict[str, Any]] = {
    "model": {"scenario": "pd-saturated", "duration_s": 0.05},
    "keyframe": {"scenario": "pd-saturated", "duration_s": 0.05, "model": "ur5e.xml"},
}
"""A field's own base (another arm: the paper's angles do not fit it)."""

SEEDED = "seed"
"""Derived from the spec's seed (refused in [base] and [vary]; the table's seed column)."""


def toml_value(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(value)


def spec_text(field: str, value: Any) -> str:
    base = {**BASE, **OVERRIDES.get(field, {})}
    base.pop(field, None)
    lines = ['name = "fields"', "cases = 1", "seed = 5", "", "[base]"]
    lines += [f"{k} = {toml_value(v)}" for k, v in base.items()]
    lines += ["", "[vary]", f"{field} = {{ choice = [{toml_value(value)}] }}"]
    return "\n".join(lines) + "\n"


def normal(config: RunConfig) -> dict[str, Any]:
    return json.loads(json.dumps(config.to_dict()))


def fields_and_values() -> list[tuple[str, Any]]:
    out = []
    for f in dataclasses.fields(RunConfig):
        if f.name == SEEDED:
            continue
        out.append((f.name, NON_DEFAULT.get(f.name, dataclasses.MISSING)))
        out += [(f.name, v) for v in ALSO.get(f.name, [])]
    return out


@pytest.mark.parametrize(("field", "value"), fields_and_values())
def test_every_field_round_trips_through_journal_table_and_command(
    field, value, tmp_path: Path, capsys
) -> None:
    assert value is not dataclasses.MISSING, (
        f"RunConfig.{field} has no value in NON_DEFAULT: give it one unlike its default, and "
        "make it round-trip through the sweep's journal, table and reproduce command"
    )
    default = RunConfig.__dataclass_fields__[field]
    assert value != default.default, f"{field}: the value must differ from the default"
    spec = parse_spec(spec_text(field, value))
    case = spec.case(0)
    expected = RunConfig(**case.config)
    assert normal(expected) != normal(RunConfig(**{k: v for k, v in case.config.items()
                                                   if k != field}))  # fmt: skip
    # the worker's row, journaled and tabled as the coordinator does
    task = {"case": 0, "seed": case.seed, "config": case.config, "columns": case.columns}
    row = run_case(task)["row"]
    assert row["status"] == "ok", row["error"]
    journal = Journal.open(tmp_path / "journal.jsonl", 1)
    assert journal.append(row)
    journal.close()
    journal = Journal.open(tmp_path / "journal.jsonl", 1)
    (journaled,) = journal.rows()
    write_results(journal.rows, tmp_path / "results.parquet", spec.varied)
    (tabled,) = read_results(tmp_path / "results.parquet").to_pylist()
    for where, got in (("journal", journaled), ("parquet", tabled)):
        rebuilt = RunConfig(**{**case.config, field: got[field]})
        assert normal(rebuilt) == normal(expected), (where, got[field])
    assert tabled["seed"] == journaled["seed"] == expected.seed == case.seed
    # the reproduce command writes this case's config.json
    command = case_command(spec, 0)
    argv = shlex.split(command)
    if argv[:2] == ["refgov", "run"]:
        code, _, err = call([*argv[1:], "--no-recording"], capsys)
        assert code == 0, err
    else:
        assert argv[:2] == ["python", "-c"], command
        exec(argv[2], {})  # the code the shell hands to python, run here
    written = json.loads(Path("runs/fields-case-0/config.json").read_text())
    resolved = normal(resolve(expected, load_arm(expected.model)))
    noisy = expected.noise_q_rad > 0 or expected.noise_qd_rad_s > 0
    if not noisy:  # the seed seeds the noise only: the command leaves it out
        assert written.pop("seed") == 0 and resolved.pop("seed") == case.seed
    for key, want in resolved.items():
        assert written[key] == want, (key, command)


def test_the_seed_is_the_spec_seed_s_and_refused_as_a_field() -> None:
    for table in ("base", "vary"):
        entry = "seed = 3" if table == "base" else "seed = { choice = [3] }"
        with pytest.raises(ConfigError, match=f"{table}.seed"):
            parse_spec(f'name = "s"\n[{table}]\n{entry}\n')


def wrong_type(field: str) -> Any:
    """A value of a type the field's annotation does not take."""
    from refgov.sweep.checks import field_types, matches

    hint = field_types()[field]
    for candidate in ("1.0", 1.5, ["a", "b"], {"a": 1}, 7, True):
        if not matches(candidate, hint):
            return candidate
    return 1  # an annotation that takes any type: RunConfig judges the value


@pytest.mark.parametrize(
    "field", [f.name for f in dataclasses.fields(RunConfig) if f.name != SEEDED]
)
@pytest.mark.parametrize("table", ["base", "vary"])
def test_a_value_of_the_wrong_type_exits_2_naming_the_key(field, table, capsys) -> None:
    value = wrong_type(field)
    entry = toml_value(value) if table == "base" else f"{{ choice = [{toml_value(value)}] }}"
    base = "" if field == "scenario" else 'scenario = "governor-constrained"\n'
    text = f'name = "t"\n[base]\n{base}'
    text += f"{field} = {entry}\n" if table == "base" else f"[vary]\n{field} = {entry}\n"
    Path("s.toml").write_text(text)
    code, _, err = call(["sweep", "s.toml", "--workers", "1"], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("refgov: error: spec "), err
    assert f"{table}.{field} = " in err, err
    assert sorted(p.name for p in Path(".").iterdir()) == ["s.toml"]


def test_duration_as_a_string_names_the_field() -> None:
    for text in ('[base]\nduration_s = "1.0"', '[vary]\nduration_s = { choice = ["1.0"] }'):
        with pytest.raises(ConfigError) as info:
            parse_spec(f'name = "t"\n{text}\n')
        message = str(info.value)
        assert "duration_s = '1.0': expected a number for duration_s" in message, message


def test_a_start_past_a_limit_is_refused_where_mujoco_enforces_it(capsys) -> None:
    """The spec check, ``refgov run`` and refgov.validation.check_start agree: a start
    past a limit MuJoCo enforces (the Panda's) exits 2 with one line; past a limit the
    paper's arm declares but does not enforce, it runs (the governor brings it back)."""
    panda = load_arm("panda.xml")
    hi = float(panda.joint_limits_rad[0, 1])
    assert panda.joint_limits_enforced[0]
    home = [float(v) for v in resolve(RunConfig(model="panda.xml"), panda).initial_rad]
    past = [hi + 0.1, *home[1:]]
    Path("s.toml").write_text(
        'name = "t"\n[base]\nmodel = "panda.xml"\nscenario = "pd-saturated"\n'
        f"[vary]\ninitial_rad = {{ uniform = [{toml_value(home)}, {toml_value(past)}] }}\n"
    )
    code, _, err = call(["sweep", "s.toml", "--workers", "1"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "vary.initial_rad = " in err and "beyond its range" in err, err
    initial = ",".join(repr(v) for v in past)
    code, _, err = call(["run", "pd-saturated", "--model", "panda", "--initial", initial,
                         "--duration", "0.05", "--no-recording"], capsys)  # fmt: skip
    assert code == 2 and err.count("\n") == 1 and "beyond its range" in err, err
    paper = load_arm()
    assert not paper.joint_limits_enforced.any()
    beyond = float(paper.joint_limits_rad[0, 1]) + 0.1
    spec = parse_spec(
        'name = "t"\n[base]\nscenario = "governor-constrained"\nduration_s = 0.1\n'
        f"[vary]\ninitial_rad = {{ choice = [[{beyond!r}, 0.0]] }}\n"
    )
    task = {"case": 0, "seed": 1, "config": spec.case(0).config, "columns": {}}
    assert run_case(task)["row"]["status"] == "ok"
    code, _, err = call(["run", "governor-constrained", "--initial", f"{beyond!r},0",
                         "--duration", "0.1", "--no-recording"], capsys)  # fmt: skip
    assert code == 0, err


ROBUST_AXIS = """
name = "robust-axis"
cases = 2
seed = 4

[base]
scenario = "governor-constrained"
duration_s = 0.1

[vary]
robust = { choice = ["inertia=1:1", "inertia=0.8:1.2,payload=0:1"] }
"""


def test_a_robust_axis_sweeps_and_a_folder_left_unfinished_resumes(capsys) -> None:
    """The issue's spec: a robust axis in [vary]. A folder that a crash left before the
    first case was journaled (state, spec, empty journal) resumes and finishes."""
    Path("r.toml").write_text(ROBUST_AXIS)
    spec = parse_spec(ROBUST_AXIS)
    out = Path("out")
    held = _start(out, spec, "new")  # what the coordinator leaves when it dies here
    Journal.open(out / "journal.jsonl", spec.n_cases).close()
    os.close(held)
    code, stdout, err = call(["sweep", "r.toml", "--out", "out", "--workers", "1"], capsys)
    assert code == 0, err
    assert "2 run now, 0 from the journal" in stdout and "Traceback" not in err
    rows = read_results(out / "results.parquet").to_pylist()
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert [r["robust"] for r in rows] == [spec.case(i).config["robust"] for i in range(2)]
    summary = (out / "summary.md").read_text()
    assert "### robust" in summary and "`inertia=0.8:1.2,payload=0:1`" in summary


def test_a_row_json_cannot_hold_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    journal = Journal.open(tmp_path / "journal.jsonl", 2)
    with pytest.raises(OutputError, match="case 1's row is not JSON"):
        journal.append({"case": 1, "robust": object()})
    journal.close()
    assert (tmp_path / "journal.jsonl").read_bytes() == b""


def test_a_report_that_fails_is_one_line_and_the_same_command_finishes(capsys, monkeypatch) -> None:
    import refgov.sweep.report as report

    Path("r.toml").write_text(ROBUST_AXIS)
    argv = ["sweep", "r.toml", "--out", "out", "--workers", "1"]
    real = report.write_report

    def broken(out, spec):
        raise TypeError("a report bug")

    monkeypatch.setattr(report, "write_report", broken)
    code, _, err = call(argv, capsys)
    assert code == 2 and err.splitlines()[-1].startswith("refgov: error: out/summary.md"), err
    assert "TypeError: a report bug" in err and "Traceback" not in err
    monkeypatch.setattr(report, "write_report", real)
    code, stdout, err = call(argv, capsys)
    assert code == 0 and "0 run now, 2 from the journal" in stdout, err
    assert Path("out/summary.md").is_file()
