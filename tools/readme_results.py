"""Rewrite the README's results block from the comparison's report.

The block between ``<!-- results:paper -->`` and ``<!-- /results -->`` in README.md holds
the paper case's table, one line per paper claim with its verdict, and the model-mismatch
table. Every value is read from ``runs/compare/report.md`` (written by ``refgov compare``),
and every verdict is computed from those values, so the README states what the code
produces::

    refgov compare --no-recording           # writes runs/compare/report.md (M-001)
    python tools/readme_results.py          # rewrites the block in README.md
    python tools/readme_results.py --check  # exit 1 (and a diff) when the block is stale

Exit codes: 0 done (or, with ``--check``, the block is current); 1 the block differs from
the report; 2 a missing or malformed report or README (one line on stderr).
"""

from __future__ import annotations

import argparse
import difflib
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN = "<!-- results:paper -->"
END = "<!-- /results -->"

LABELS = {
    "pd-unconstrained": "PD alone, unsaturated (5.1)",
    "pd-saturated": "PD alone, saturated (5.2)",
    "governor-unconstrained": "governor, unconstrained (5.3)",
    "governor-constrained": "**governor, constrained (5.4)**",
    "conventional": "conventional (non-integrated) MPC",
    "scalar": "scalar reference governor",
    "governor-point": "governor, single-point prediction",
    "governor-robust": "governor, robust (uncertainty set)",
    "erg": "explicit reference governor (ERG)",
    "governor-realtime": "governor, work budget 20 units per step",
}
"""The report's method names as the README shows them (unknown methods keep their name)."""

COLUMNS = (
    ("peak tau cmd [N m]", "peak torque cmd [N m]"),
    ("tau violation [N m]", "torque violation [N m]"),
    ("joint violation [rad]", "joint violation [rad]"),
    ("overshoot [deg]", "overshoot [deg]"),
    ("settling 2 % [s]", "settling 2 % [s]"),
    ("IAE [rad s]", "IAE [rad s]"),
)
"""(report column, README column) of the paper table; wall-clock columns are left out."""

NOMINAL_CASES = (
    "paper",
    "outside-range",
    "near-q2-limit",
    "elbow-swing",
    "ur5e",
    "panda",
    "panda-table",
)
"""The report's cases on the nominal plant (the model is the plant)."""

MISMATCH_CASES = ("inertia+30", "inertia-30", "payload", "noise")
"""The report's cases where the plant differs from the governor's model."""


class ReportError(Exception):
    """The report or the README is missing or not in the expected form."""


@dataclass(frozen=True)
class Case:
    """One case of the report: its description and its table (method -> column -> cell)."""

    name: str
    description: str
    rows: dict[str, dict[str, str]]

    def cell(self, method: str, column: str) -> str:
        try:
            return self.rows[method][column]
        except KeyError:
            raise ReportError(
                f"report case {self.name!r}: no {column!r} for method {method!r}"
            ) from None

    def values(self, method: str, column: str) -> list[float | None]:
        """The per-joint numbers of a cell (``-``, never settled, is None)."""
        out: list[float | None] = []
        for part in self.cell(method, column).split("/"):
            text = part.strip()
            if text == "-":
                out.append(None)
                continue
            try:
                out.append(float(text))
            except ValueError:
                raise ReportError(
                    f"report case {self.name!r}, {method} {column}: {text!r} is not a number"
                ) from None
        return out


def parse_report(text: str) -> dict[str, Case]:
    """Every ``## case`` section with a table, in the report's order."""
    cases: dict[str, Case] = {}
    sections = text.split("\n## ")[1:]
    for section in sections:
        lines = section.splitlines()
        name = lines[0].strip()
        table = [line for line in lines if line.startswith("|")]
        if len(table) < 3:
            continue  # a section without a table (the figures)
        header = [c.strip() for c in table[0].strip("|").split("|")]
        rows: dict[str, dict[str, str]] = {}
        for line in table[2:]:
            cells = [c.strip() for c in line.strip("|").split("|")]
            if len(cells) != len(header):
                raise ReportError(f"report case {name!r}: row {line!r} has the wrong width")
            rows[cells[0]] = dict(zip(header, cells, strict=True))
        prose = [line for line in lines[1:] if line.strip() and not line.startswith("|")]
        cases[name] = Case(name, prose[0].strip() if prose else "", rows)
    if "paper" not in cases:
        raise ReportError("report has no '## paper' table: expected refgov compare's report.md")
    return cases


def _joined(values: list[float | None], fmt: str) -> str:
    return " / ".join("never" if v is None else format(v, fmt) for v in values)


def _worst(values: list[float | None]) -> float:
    return max(v for v in values if v is not None) if any(v is not None for v in values) else 0.0


def _settles_sooner(mine: list[float | None], theirs: list[float | None]) -> bool:
    """Every joint settles, and none later than the other method's (never = infinitely late)."""
    inf = float("inf")
    return all(
        m is not None and m <= (inf if t is None else t) for m, t in zip(mine, theirs, strict=True)
    ) and any(t is None or (m is not None and m < t) for m, t in zip(mine, theirs, strict=True))


def paper_table(paper: Case) -> list[str]:
    lines = [
        "| method | " + " | ".join(readme for _, readme in COLUMNS) + " |",
        "|---" * (len(COLUMNS) + 1) + "|",
    ]
    for method in paper.rows:
        bold = method == "governor-constrained"
        cells = [paper.cell(method, col) for col, _ in COLUMNS]
        if bold:
            cells = [f"**{c}**" for c in cells]
        lines.append(f"| {LABELS.get(method, method)} | " + " | ".join(cells) + " |")
    return lines


def claims(cases: dict[str, Case]) -> list[str]:
    """One line per paper claim, with the verdict the report's numbers give."""
    p = cases["paper"]
    gov, unc = "governor-constrained", "governor-unconstrained"
    pd, sat = "pd-unconstrained", "pd-saturated"
    peak_gov, peak_pd, peak_unc = (p.values(m, "peak tau cmd [N m]") for m in (gov, pd, unc))
    tau_gov, q_gov = p.values(gov, "tau violation [N m]"), p.values(gov, "joint violation [rad]")
    over_gov, over_pd = p.values(gov, "overshoot [deg]"), p.values(pd, "overshoot [deg]")
    set_gov, set_pd = p.values(gov, "settling 2 % [s]"), p.values(pd, "settling 2 % [s]")
    set_sat = p.values(sat, "settling 2 % [s]")
    lines = []

    within = _worst(tau_gov) == 0.0
    lines.append(
        f"- **Less torque with the constraints (5.4): {'yes' if within else 'no'}.** The "
        f"constrained governor's peak commanded torque is {_joined(peak_gov, '.1f')} N m, "
        f"torque violation {_joined(tau_gov, 'g')} N m (saturation never acts), where PD "
        f"alone asks for {_joined(peak_pd, '.1f')} N m."
    )
    lower = _worst(peak_unc) < _worst(peak_pd)
    lines.append(
        f"- **Less torque without constraints (5.3): {'yes' if lower else 'not reproduced'}.** "
        f"The unconstrained governor's peak is {_joined(peak_unc, '.1f')} N m against PD "
        f"alone's {_joined(peak_pd, '.1f')} N m: with the paper's light lambda the "
        "increments are nearly free, and only a binding increment bound, which the paper "
        "does not give, lowers the peak (M-003)."
    )
    small = _worst(over_gov) < 1.0
    lines.append(
        f"- **No overshoot: {'yes (below 1 deg)' if small else 'no'}.** "
        f"{_joined(over_gov, '.2f')} deg against PD alone's {_joined(over_pd, '.2f')} deg."
    )
    sooner = _settles_sooner(set_gov, set_pd) and _settles_sooner(set_gov, set_sat)
    lines.append(
        f"- **Shorter settling: {'yes' if sooner else 'no'}.** {_joined(set_gov, 'g')} s "
        f"against PD alone's {_joined(set_pd, 'g')} s (saturated: {_joined(set_sat, 'g')} s)."
    )
    nominal = [c for c in NOMINAL_CASES if c in cases]
    clean = [
        c
        for c in nominal
        if _worst(cases[c].values(gov, "tau violation [N m]")) == 0.0
        and _worst(cases[c].values(gov, "joint violation [rad]")) == 0.0
    ]
    held = _worst(q_gov) == 0.0 and within and clean == nominal
    lines.append(
        f"- **No constraint violation: {'yes, on the nominal plant' if held else 'no'}.** "
        f"Torque and joint violations are zero in {len(clean)} of the report's {len(nominal)} "
        f"nominal-plant cases ({', '.join(f'`{c}`' for c in nominal)})."
    )
    if "elbow-swing" in cases and "governor-point" in cases["elbow-swing"].rows:
        swing = cases["elbow-swing"]
        point = swing.values("governor-point", "tau violation [N m]")
        nsl = swing.values(gov, "tau violation [N m]")
        lines.append(
            f"  This takes the nonlinear free response: on `elbow-swing` the single-point "
            f"prediction passes the torque limits by {_joined(point, 'g')} N m, MPC-NSL by "
            f"{_joined(nsl, 'g')} N m."
        )
    conv = "conventional"
    if conv in p.rows:
        c_tau, c_over = p.values(conv, "tau violation [N m]"), p.values(conv, "overshoot [deg]")
        c_q = p.values(conv, "joint violation [rad]")
        better = (_worst(c_tau) > 0.0 or _worst(c_q) > 0.0) and held
        lines.append(
            f"- **Integrated beats non-integrated: {'yes' if better else 'no'}.** The "
            f"conventional MPC (same weights and horizon, the PD taken as an ideal tracker) "
            f"passes the torque limit by {_joined(c_tau, 'g')} N m and overshoots by "
            f"{_joined(c_over, '.2f')} deg."
        )
    if "scalar" in p.rows:
        s_tau = p.values("scalar", "tau violation [N m]")
        s_over = p.values("scalar", "overshoot [deg]")
        lines.append(
            f"- The scalar reference governor keeps the limits "
            f"({'yes' if _worst(s_tau) == 0.0 else 'no'}: {_joined(s_tau, 'g')} N m) but leaves "
            f"the elbow's oscillation ({_joined(s_over, '.2f')} deg overshoot)."
        )
    return lines


def mismatch_table(cases: dict[str, Case]) -> list[str]:
    """The nominal and the robust governor on the plants that differ from the model: one
    row per case, each violation as nominal, then robust."""
    rows = [c for c in MISMATCH_CASES if c in cases and "governor-robust" in cases[c].rows]
    if not rows:
        return []
    lines = [
        "| case | torque violation [N m]: nominal; robust | joint violation [rad]: nominal; "
        "robust | IAE [rad s]: robust |",
        "|---|---|---|---|",
    ]
    for name in rows:
        case = cases[name]
        cells = [
            "; ".join(case.cell(m, col) for m in ("governor-constrained", "governor-robust"))
            for col in ("tau violation [N m]", "joint violation [rad]")
        ]
        cells.append(case.cell("governor-robust", "IAE [rad s]"))
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return lines


def block(report: str) -> str:
    """The README's results block (markers included) for a report's text."""
    cases = parse_report(report)
    paper = cases["paper"]
    parts = [
        BEGIN,
        f"`paper`: {paper.description.rstrip('.')} (5 s, 1 ms physics), from "
        "`runs/compare/report.md` (joint 1 / joint 2; `-`: not inside the 2 % band at the end):",
        "",
        *paper_table(paper),
        "",
        *claims(cases),
    ]
    mismatch = mismatch_table(cases)
    if mismatch:
        parts += [
            "",
            "Off the nominal plant (plant inertia +-30 %, a 1 kg payload, noise on q and qdot; "
            "the PD and the governor keep the model; not in the paper), the nominal governor "
            "has no margin, and the robust one keeps the limits for every plant of its set:",
            "",
            *mismatch,
        ]
    parts.append(END)
    return "\n".join(parts)


def current_block(readme: str) -> tuple[int, int]:
    """(start, end) offsets of the block in ``readme``, markers included."""
    start = readme.find(BEGIN)
    end = readme.find(END)
    if start < 0 or end < start or readme.count(BEGIN) != 1 or readme.count(END) != 1:
        raise ReportError(f"README: expected one {BEGIN} ... {END} block")
    return start, end + len(END)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", type=Path, default=ROOT / "runs" / "compare" / "report.md")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--check", action="store_true", help="exit 1 if the block is stale")
    args = parser.parse_args(argv)
    try:
        if not args.report.is_file():
            raise ReportError(f"{args.report} not found: run `refgov compare` first")
        if not args.readme.is_file():
            raise ReportError(f"{args.readme} not found")
        fresh = block(args.report.read_text(encoding="utf-8"))
        readme = args.readme.read_text(encoding="utf-8")
        start, end = current_block(readme)
    except ReportError as exc:
        print(f"readme_results: error: {exc}", file=sys.stderr)
        return 2
    old = readme[start:end]
    if args.check:
        if old == fresh:
            print("README results block is current")
            return 0
        diff = difflib.unified_diff(
            old.splitlines(), fresh.splitlines(), "README.md", str(args.report), lineterm=""
        )
        print("\n".join(diff))
        print("README results block is stale: run python tools/readme_results.py", file=sys.stderr)
        return 1
    if old != fresh:
        args.readme.write_text(readme[:start] + fresh + readme[end:], encoding="utf-8")
        print(f"rewrote the results block of {args.readme}")
    else:
        print("README results block is current")
    return 0


if __name__ == "__main__":
    sys.exit(main())
