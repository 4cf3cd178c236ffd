"""The sweep's summary.md: what the governor costs, its QP failures and fallbacks per
case, counts as k of n (an empty bin is not 0 %), the commanded torque, step times
against Ts. Read from a table of known rows (no simulation), each figure checked
against the rows themselves."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from refgov.sweep.report import write_report
from refgov.sweep.results import write_results
from refgov.sweep.spec import parse_spec

SPEC = """
name = "known"
cases = 6
seed = 1

[base]
scenario = "governor-constrained"
duration_s = 1.0

[vary]
payload_kg = { choice = [0.0, 0.5, 1.0] }
"""

# (payload, status, joint violation, torque violation, settling per joint, IAE, final
#  error, swing, qp failures, fallbacks by kind, step median, step max)
ROWS = [
    (0.0, "ok", [0.0, 0.0], [0.0, 0.0], [0.3, 0.4], [0.2, 0.1], [1e-4, -2e-4], [1e-4, 0.0],
     0, {}, 1.0, 20.0),
    (0.0, "ok", [0.002, 0.0], [0.0, 0.0], [0.5, None], [0.6, 0.9], [0.03, 1e-3], [0.05, 0.0],
     1, {"relaxed": 1}, 2.0, 80.0),
    (0.5, "ok", [0.0, 0.0], [0.0, 3.5], [0.2, 0.25], [0.3, 0.35], [2e-3, 1e-3], [0.0, 0.0],
     0, {"soft": 2}, 3.0, 30.0),
    (0.5, "error", None, None, None, None, None, None, None, None, None, None),
    (0.0, "ok", [0.0, 0.0], [0.0, 0.0], [0.1, 0.2], [0.05, 0.07], [-1e-4, 1e-4], [0.0, 0.0],
     1, {}, 1.5, 40.0),  # a QP failure without a fallback: the report counts either
    (0.5, "ok", [0.0, 0.0], [0.0, 0.0], [0.6, 0.7], [0.4, 0.5], [5e-4, 5e-4], [0.0, 0.0],
     0, {}, 2.5, 45.0),
]  # fmt: skip


def _row(i: int, r: tuple) -> dict:
    payload, status, joint, torque, settling, iae, error, swing, qp, kinds, med, top = r
    row = {"case": i, "seed": i, "status": status, "payload_kg": payload}
    row["error"] = None if status == "ok" else "ConfigError: bad"
    if status != "ok":
        return row
    row.update(
        joint_violation_rad=joint, torque_violation_nm=torque, settling_time_s=settling,
        iae_rad_s=iae, final_admissible_error_rad=error, last_second_swing_rad=swing,
        qp_failures=qp, fallbacks=sum(kinds.values()),
        **{f"fallbacks_{k}": v for k, v in kinds.items()},
        refinement_cap_steps=0, deadline_steps=0,
        step_ms_median=med, step_ms_p99=top, step_ms_max=top,
        _zero_fill={"fallbacks": sorted(kinds)},
    )  # fmt: skip
    return row


@pytest.fixture(scope="module")
def summary(tmp_path_factory) -> tuple[str, Path]:
    out = tmp_path_factory.mktemp("report")
    rows = [_row(i, r) for i, r in enumerate(ROWS)]
    spec = parse_spec(SPEC)
    write_results(lambda: iter([dict(r) for r in rows]), out / "results.parquet", spec.varied)
    write_report(out, spec)
    return (out / "summary.md").read_text(), out


def _line(text: str, start: str) -> str:
    (line,) = [x for x in text.splitlines() if x.startswith(start)]
    return line


def test_limits_are_k_of_n_of_the_cases_that_ran_and_name_the_commanded_torque(summary):
    text, _ = summary
    assert "5 ran, 1 failed" in text
    assert _line(text, "| joint limit passed").endswith("| 1 of 5 (20.0 %) |")
    torque = _line(text, "| commanded torque over its limit")
    assert torque.endswith("| 1 of 5 (20.0 %) |")
    assert "the applied torque never passes it" in text
    assert "Worst commanded torque violation: 3.5 N m (case 2)." in text


def test_the_costs_are_the_worst_joint_s_over_the_cases_that_ran(summary):
    text, _ = summary
    ok = [r for r in ROWS if r[1] == "ok"]
    settled = [max(r[4]) for r in ok if None not in r[4]]
    cells = _line(text, "| settling time").split("|")
    assert float(cells[2]) == pytest.approx(np.median(settled), rel=1e-3)
    assert float(cells[4]) == pytest.approx(max(settled), rel=1e-3)
    assert f"settled: {len(settled)} of {len(ok)}" in cells[5]
    iae = _line(text, "| IAE").split("|")
    assert float(iae[2]) == pytest.approx(np.median([max(r[5]) for r in ok]), rel=1e-3)
    error = _line(text, "| abs final error").split("|")
    assert float(error[4]) == pytest.approx(max(max(abs(e) for e in r[6]) for r in ok), rel=1e-3)
    far = sum(max(abs(e) for e in r[6]) > math.radians(1) for r in ok)
    moving = sum(max(r[7]) > math.radians(1) for r in ok)
    assert f"admissible target: {far} of 5" in text and f"last second: {moving} of 5" in text


def test_qp_failures_and_fallbacks_are_counted_per_case_and_the_cases_named(summary):
    text, _ = summary
    assert _line(text, "| `qp_failures`").startswith("| `qp_failures` | 2 of 5 (40.0 %) | 2 |")
    assert _line(text, "| `fallbacks` ").startswith("| `fallbacks` | 2 of 5 (40.0 %) | 3 |")
    assert "| 2 (case 2) |" in _line(text, "| `fallbacks_soft`")
    assert "Cases with a QP failure or a fallback (3; the first 3):" in text
    assert _line(text, "| 4 | 1 | 0 | 0 | 0 |")
    assert _line(text, "| 1 | 1 | 1 (relaxed 1) | 0.002 | 0 |")  # the case past its limit
    assert _line(text, "| 2 | 0 | 2 (soft 2) | 0 | 3.5 |")
    worst = _line(text, "| 1 | 0.002 |")  # the worst cases carry their fallbacks too
    assert worst.split("|")[5].strip() == "1"


def test_an_empty_bin_is_none_of_0_not_0_percent(summary):
    text, out = summary
    part = text.split("### payload_kg")[1].split("##")[0]
    assert _line(part, "| `1.0` |").startswith("| `1.0` | 0 | 0 | none of 0 |")
    zero = _line(part, "| `0.0` |")
    assert zero.startswith("| `0.0` | 3 | 0 | 1 of 3 (33.3 %) |")
    assert "(2 of 3)" in zero  # settled in 2 of its 3 cases
    assert _line(part, "| `0.5` |").startswith("| `0.5` | 3 | 1 | 0 of 2 (0.0 %) |")
    assert (out / "figures" / "payload_kg.png").stat().st_size > 0


def test_step_times_are_set_against_ts_with_the_load_caveat(summary):
    text, out = summary
    over = sum(r[11] > 50.0 for r in ROWS if r[1] == "ok")
    assert "Sample time Ts = 50 ms" in text
    assert f"Cases with a step longer than Ts: {over} of 5." in text
    assert "swing with what else the machine runs" in text
    assert (out / "figures" / "step_times.png").stat().st_size > 0
