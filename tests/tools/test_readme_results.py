"""tools/readme_results.py: the README's results block is the comparison report's, and its
verdicts follow the report's numbers; the README keeps its size and its two commands."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "tools" / "readme_results.py"
SPEC = importlib.util.spec_from_file_location("readme_results", TOOL)
assert SPEC is not None and SPEC.loader is not None
readme_results = importlib.util.module_from_spec(SPEC)
sys.modules["readme_results"] = readme_results
SPEC.loader.exec_module(readme_results)

HEADER = (
    "| method | peak tau cmd [N m] | tau violation [N m] | joint violation [rad] | "
    "overshoot [deg] | settling 2 % [s] | final error [rad] | IAE [rad s] | step median [ms] |"
)
GOOD = {
    "pd-unconstrained": "| pd-unconstrained | 1806.7 / 207.3 | 1.58e+03 / 171 | 0.419 / 0 | "
    "26.70 / 49.57 | 0.783 / - | 0.1 / 0.2 | 0.137 / 1.529 | - |",
    "pd-saturated": "| pd-saturated | 1806.7 / 208.1 | 1.58e+03 / 172 | 0.614 / 0 | "
    "37.86 / 41.74 | 1.344 / - | 0.1 / 0.2 | 0.385 / 1.809 | - |",
    "governor-unconstrained": "| governor-unconstrained | 3895.8 / 428.1 | 3.67e+03 / 392 | "
    "0.205 / 0 | 14.46 / 2.96 | 0.288 / 0.225 | 0 / 0 | 0.054 / 0.085 | 0.444 |",
    "governor-constrained": "| governor-constrained | 225.0 / 34.6 | 0 / 0 | 0 / 0 | "
    "0.60 / 0.40 | 0.321 / 0.306 | 0 / 0 | 0.188 / 0.198 | 1.015 |",
}


def report(rows: dict[str, str]) -> str:
    table = "\n".join([HEADER, "|---" * 10 + "|", *rows.values()])
    return f"# refgov compare\n\nintro\n\n## paper\n\nthe paper's step.\n\n{table}\n\n## Figures\n"


def write(tmp_path: Path, rows: dict[str, str], block: str = "") -> tuple[Path, Path]:
    rep = tmp_path / "report.md"
    rep.write_text(report(rows), encoding="utf-8")
    readme = tmp_path / "README.md"
    readme.write_text(
        f"# title\n\n{readme_results.BEGIN}\n{block}{readme_results.END}\n\nrest\n",
        encoding="utf-8",
    )
    return rep, readme


def test_the_block_copies_the_reports_cells_and_leaves_out_the_step_times(tmp_path):
    text = readme_results.block(report(GOOD))
    assert "| **governor, constrained (5.4)** | **225.0 / 34.6** | **0 / 0** |" in text
    assert "1.015" not in text  # wall-clock: differs from run to run
    assert "**No constraint violation: yes, on the nominal plant.**" in text


def test_the_verdicts_follow_the_numbers():
    broken = dict(GOOD)
    broken["governor-constrained"] = (
        "| governor-constrained | 230.0 / 34.6 | 4.8 / 0 | 0.002 / 0 | 3.10 / 0.40 | "
        "- / 0.306 | 0 / 0 | 0.188 / 0.198 | 1.0 |"
    )
    text = readme_results.block(report(broken))
    assert "**Less torque with the constraints (5.4): no.**" in text
    assert "**No overshoot: no.**" in text
    assert "**Shorter settling: no.**" in text
    assert "**No constraint violation: no.**" in text


def test_check_fails_on_a_stale_block_and_passes_once_rewritten(tmp_path, capsys):
    rep, readme = write(tmp_path, GOOD, block="old figures\n")
    args = ["--report", str(rep), "--readme", str(readme)]
    assert readme_results.main([*args, "--check"]) == 1
    assert "old figures" in capsys.readouterr().out  # the diff shows what is stale
    assert readme_results.main(args) == 0
    assert readme_results.main([*args, "--check"]) == 0
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("# title\n") and text.endswith("\n\nrest\n")  # the rest kept


@pytest.mark.parametrize("broken", ["no report", "no markers", "no paper"])
def test_a_missing_report_or_block_exits_2_with_one_line(tmp_path, capsys, broken):
    rep, readme = write(tmp_path, GOOD)
    if broken == "no report":
        rep.unlink()
    elif broken == "no markers":
        readme.write_text("# title\n", encoding="utf-8")
    else:
        rep.write_text("# refgov compare\n\n## other\n\ntext\n", encoding="utf-8")
    assert readme_results.main(["--report", str(rep), "--readme", str(readme)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("readme_results: error:") and "\n" not in err


def test_the_readme_is_under_15_kb_with_the_ci_commands_verbatim():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.encode("utf-8")) <= 15_000
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    test_line = (
        'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]" '
        "&& python -m pytest -q"
    )
    assert test_line in ci and test_line in readme
    run_line = "python3 -m venv .venv && . .venv/bin/activate && pip install -e . && refgov compare"
    assert run_line in readme
    readme_results.current_block(readme)  # exactly one results block
