"""The sweep's journal (cut tails, each case once) and its Parquet table (columns, types)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import polars as pl
import pytest

from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run
from refgov.sweep.case import ZERO_FILL_KEY, metric_columns, run_case
from refgov.sweep.journal import Journal
from refgov.sweep.results import read_results, write_results


def _row(case: int, **extra) -> dict:
    return {"case": case, "seed": 10 + case, "status": "ok", "error": None, **extra}


def test_journal_keeps_each_case_once_and_cuts_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    journal = Journal.open(path, 5)
    assert [journal.append(_row(i, x=i)) for i in (3, 1, 3)] == [True, True, False]
    journal.close()
    whole = path.read_bytes()
    # a process killed in the middle of a line leaves a torn tail
    path.write_bytes(whole + json.dumps(_row(4, x=4)).encode()[:17])
    journal = Journal.open(path, 5)
    assert journal.count == 2 and journal.done(1) and journal.done(3) and not journal.done(4)
    assert path.read_bytes() == whole  # the torn line is gone
    assert journal.append(_row(4, x=4)) and journal.append(_row(0, x=0))
    journal.close()
    rows = list(Journal.open(path, 5).rows())
    assert [r["case"] for r in rows] == [0, 1, 3, 4]  # case order, not finishing order
    assert [r["x"] for r in rows] == [0, 1, 3, 4]


def test_journal_refuses_a_damaged_line_followed_by_whole_ones(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    lines = [json.dumps(_row(i)) for i in range(3)]
    lines[1] = lines[1][:10]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match="line 2 is damaged"):
        Journal.open(path, 3)


def test_table_types_zero_fill_and_both_readers(tmp_path: Path) -> None:
    rows = [
        _row(2, payload_kg=1, q=[0.1, None], fallbacks=1, fallbacks_soft=1),
        {"case": 0, "seed": 10, "status": "error", "error": "ConfigError: bad", "payload_kg": -1},
        _row(1, payload_kg=0.5, q=[1, 2], fallbacks=0),
        _row(3, payload_kg=0.0, q=[0.0, 0.0]),  # a PD-only case: no governor columns
    ]
    rows[0][ZERO_FILL_KEY] = {"fallbacks": ["soft"]}
    rows[2][ZERO_FILL_KEY] = {"fallbacks": []}
    path = tmp_path / "results.parquet"
    assert (
        write_results(lambda: iter(sorted(rows, key=lambda r: r["case"])), path, ["payload_kg"])
        == 4
    )
    table = read_results(path)
    assert table.schema.names == [
        "case", "seed", "status", "error", "payload_kg", "q", "fallbacks", "fallbacks_soft",
    ]  # fmt: skip
    df = pd.read_parquet(path)
    assert df["case"].tolist() == [0, 1, 2, 3]
    assert df["payload_kg"].dtype == "float64"
    assert df["payload_kg"].tolist() == [-1.0, 0.5, 1.0, 0.0]
    assert df["error"].tolist()[0] == "ConfigError: bad"
    # a governor that never fell back to the soft QP counts 0; no governor: null
    assert table.column("fallbacks_soft").to_pylist() == [None, 0, 1, None]
    polars = pl.read_parquet(path)
    assert polars["q"].to_list() == [None, [1.0, 2.0], [0.1, None], [0.0, 0.0]]
    assert polars.schema["q"] == pl.List(pl.Float64)


def test_governor_entry_flattens_to_timings_and_counters() -> None:
    result = run(RunConfig("governor-constrained", duration_s=0.5, target_rad=(1.0, 2.5)))
    m = result.metrics
    g = m["governor"]
    cols = metric_columns(m)
    for stat in ("median", "p99", "max"):
        assert cols[f"step_ms_{stat}"] == g["step_ms"][stat]
        assert cols[f"solve_ms_{stat}"] == g["solve_ms"][stat]
    for counter in ("steps", "qp_failures", "closed_form_steps", "solver_steps"):
        assert cols[counter] == g[counter]
    assert cols["fallbacks"] == sum(g["fallbacks"].values())
    assert cols["joint_violation_rad"] == m["joint_violation_rad"]
    assert "governor" not in cols and "events" not in cols
    assert "solver" not in cols  # a string of the governor: the varied field keeps the name
    pd_cols = metric_columns(run(RunConfig("pd-saturated", duration_s=0.2)).metrics)
    assert ZERO_FILL_KEY not in pd_cols and "step_ms_p99" not in pd_cols


def test_a_case_that_raises_is_an_error_row() -> None:
    task = {
        "case": 4,
        "seed": 9,
        "config": {"scenario": "pd-saturated", "payload_kg": -0.3, "seed": 9},
        "varied": ("payload_kg",),
    }
    row = run_case(task)["row"]
    assert row["status"] == "error" and row["payload_kg"] == -0.3
    assert row["error"].startswith("ConfigError: payload_kg=-0.3")
    task["config"] = {"scenario": "pd-saturated", "target_rad": (1.0, 1.0, 1.0), "seed": 9}
    task["varied"] = ("target_rad",)
    row = run_case(task)["row"]  # fails inside run(): wrong joint count
    assert row["status"] == "error" and "3 angles" in row["error"]
