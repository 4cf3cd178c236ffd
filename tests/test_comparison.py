"""`refgov compare`: the report is produced, read from the runs' metrics.json, deterministic."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from refgov.comparison import (
    CASES,
    COLUMNS,
    METHODS,
    compare,
    format_value,
    load_metrics,
    write_report,
)
from refgov.rundir import METRICS_FILE

pytestmark = pytest.mark.slow  # every test here runs `compare` (the study) first

NOMINAL = tuple(c for c in CASES if c.nominal)


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The nominal cases (exact governor model) with every method, 3 s runs."""
    out = tmp_path_factory.mktemp("compare")
    compare(out, cases=NOMINAL, methods=METHODS, duration_s=3.0, recording=False)
    return out


def _tables(report: str) -> dict[str, list[list[str]]]:
    """Case name -> table rows (cells) parsed from the markdown report."""
    tables: dict[str, list[list[str]]] = {}
    case = None
    for line in report.splitlines():
        heading = re.match(r"^## (.+)$", line)
        if heading:
            case = heading.group(1)
            continue
        if case and line.startswith("| ") and not line.startswith("| method"):
            tables.setdefault(case, []).append([c.strip() for c in line.strip("|").split("|")])
    return tables


def test_report_and_figures_are_produced(study: Path) -> None:
    report = (study / "report.md").read_text()
    tables = _tables(report)
    assert set(tables) == {c.name for c in NOMINAL}
    for case in NOMINAL:
        ran = [m for m in METHODS if m.runs_on(case)]
        assert [row[0] for row in tables[case.name]] == [m.name for m in ran]
        assert (study / "figures" / f"{case.name}.png").stat().st_size > 10_000
        for method in METHODS:
            path = study / "runs" / case.name / method.name / METRICS_FILE
            assert path.is_file() == method.runs_on(case)


def test_every_table_value_comes_from_metrics_json(study: Path, tmp_path: Path) -> None:
    tables = _tables((study / "report.md").read_text())
    for case in NOMINAL:
        for row in tables[case.name]:
            metrics = load_metrics(study, case.name, row[0])
            assert metrics["method"] == row[0]
            expected = [format_value(metrics[key], fmt) for key, _, fmt in COLUMNS]
            assert row[1 : 1 + len(COLUMNS)] == expected
    # and the report follows the files: change one metrics.json, rebuild, see it move
    path = study / "runs" / "paper" / "scalar" / METRICS_FILE
    original = path.read_text()
    try:
        edited = json.loads(original)
        edited["iae_rad_s"] = [123.456, 654.321]
        path.write_text(json.dumps(edited))
        write_report(study, cases=NOMINAL, methods=METHODS)
        rows = {r[0]: r for r in _tables((study / "report.md").read_text())["paper"]}
        iae_col = 1 + [k for k, _, _ in COLUMNS].index("iae_rad_s")
        assert rows["scalar"][iae_col] == "123.456 / 654.321"
    finally:
        path.write_text(original)
        write_report(study, cases=NOMINAL, methods=METHODS)


def test_integrated_constrained_governor_has_no_violation_in_nominal_cases(study: Path) -> None:
    for case in NOMINAL:
        m = load_metrics(study, case.name, "governor-constrained")
        n = len(m["torque_limit_nm"])
        assert n == {"ur5e": 6, "panda": 7}.get(case.name, 2)
        assert m["torque_violation_nm"] == [0.0] * n, case.name
        assert m["joint_violation_rad"] == [0.0] * n, case.name


def test_erg_keeps_the_limits_on_every_nominal_case(study: Path) -> None:
    for case in NOMINAL:
        m = load_metrics(study, case.name, "erg")
        n = len(m["torque_limit_nm"])
        assert m["governor"]["method"] == "erg"
        assert m["torque_violation_nm"] == [0.0] * n, case.name
        assert m["joint_violation_rad"] == [0.0] * n, case.name


def test_the_comparison_is_not_vacuous(study: Path) -> None:
    """The baselines it is compared with do violate, so zero above is a real result."""
    pd = load_metrics(study, "paper", "pd-saturated")
    conventional = load_metrics(study, "paper", "conventional")
    assert max(pd["torque_violation_nm"]) > 100.0
    assert max(conventional["torque_violation_nm"]) > 1.0


def test_two_compares_give_identical_tables_apart_from_timings(tmp_path: Path) -> None:
    reports = []
    for name in ("a", "b"):
        out = tmp_path / name
        compare(out, cases=CASES[:1], methods=METHODS, duration_s=1.0, recording=False)
        rows = _tables((out / "report.md").read_text())["paper"]
        reports.append([row[:-1] for row in rows])  # last column: governor step time (wall)
    assert reports[0] == reports[1]


def test_elbow_swing_shows_why_the_nonlinear_free_response_matters(study: Path) -> None:
    """The comparison's elbow swing: the single-point linearisation commands more than
    the torque limit (measured 26 N m over on the shoulder), MPC-NSL does not."""
    point = load_metrics(study, "elbow-swing", "governor-point")
    nsl = load_metrics(study, "elbow-swing", "governor-constrained")
    assert point["governor"]["prediction"] == "point"
    assert nsl["governor"]["prediction"] == "nsl"
    assert point["torque_violation_nm"][0] > 10.0
    assert nsl["torque_violation_nm"] == [0.0, 0.0]
    assert nsl["joint_violation_rad"] == [0.0, 0.0]


@pytest.mark.parametrize("case", ["ur5e", "panda"])
def test_shipped_arms_pd_alone_breaks_the_limits_the_governor_keeps(study: Path, case: str) -> None:
    pd = load_metrics(study, case, "pd-saturated")
    gov = load_metrics(study, case, "governor-constrained")
    assert max(pd["torque_violation_nm"]) > 100.0
    assert max(gov["torque_violation_nm"]) == 0.0
    assert max(abs(e) for e in gov["final_admissible_error_rad"]) < 1e-3


MISMATCH = tuple(c for c in CASES if not c.nominal)
GOVERNORS = tuple(m for m in METHODS if m.name in ("governor-constrained", "governor-robust"))


@pytest.fixture(scope="module")
def mismatch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The mismatch cases (the plant is not the governor's model), both governors."""
    out = tmp_path_factory.mktemp("mismatch")
    compare(out, cases=MISMATCH, methods=GOVERNORS, duration_s=4.0, recording=False)
    return out


def test_robust_governor_keeps_the_limits_the_nominal_one_passes(mismatch: Path) -> None:
    """On every mismatch case the plant lies in the robust governor's set: it keeps every
    limit and settles; the nominal governor does pass a limit on some of them, so the
    comparison shows what the set buys."""
    nominal_over = 0.0
    for case in MISMATCH:
        robust = load_metrics(mismatch, case.name, "governor-robust")
        nominal = load_metrics(mismatch, case.name, "governor-constrained")
        assert robust["governor"]["robust"]["set"]["inertia"] == [0.7, 1.3], case.name
        over = zip(robust["torque_violation_nm"], robust["torque_limit_nm"], strict=True)
        assert all(v <= 1e-3 * lim for v, lim in over), case.name
        assert max(robust["joint_violation_rad"]) <= 1e-3, case.name
        assert max(abs(e) for e in robust["final_admissible_error_rad"]) < 0.0175, case.name
        assert nominal["governor"]["robust"] is None
        nominal_over = max(nominal_over, *nominal["torque_violation_nm"])
    assert nominal_over > 1.0
