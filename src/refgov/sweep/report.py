"""The sweep's summary (``summary.md``) and figures (``figures/*.png``), from the table.

A case *passes a joint limit* when ``joint_violation_rad`` of some joint is above 0, and
its *commanded torque passes a limit* when ``torque_violation_nm`` is (the torque the PD
asks for: the applied torque is saturated at the limit), as its ``metrics.json`` says.
Counts are written ``k of n``, over the cases that ran (``status == ok``), so that an
empty bin is not read as 0 %. What the governor costs: the settling time, IAE, final
error to the admissible target and motion over the last second (worst joint,
:mod:`refgov.sweep.facts`), its QP failures and fallbacks (per case, and which cases),
its step times against the sample time Ts. Each varied field is cut into bins
(:func:`refgov.sweep.facts.panels`). The worst cases are listed with the command that
reproduces each (:mod:`refgov.sweep.command`).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from refgov.sweep.command import reproduce_command
from refgov.sweep.facts import Facts, bin_stats, panels
from refgov.sweep.figures import field_figure, timing_figure
from refgov.sweep.journal import FIGURES_DIR, RESULTS_FILE, SPEC_FILE, SUMMARY_FILE, write_atomic
from refgov.sweep.results import read_results, result_columns
from refgov.sweep.spec import SweepSpec

N_WORST = 5
N_ERRORS = 10
N_TROUBLED = 20
TIMING_STATS = ("step_ms_median", "step_ms_p99", "step_ms_max")
SETTLED_RAD = math.radians(1.0)
"""A case ends more than this from its admissible target, or moves more than this over
its last second: counted (the property the governor's tests check)."""


def _g(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.4g}"


def _of(k: int, n: int) -> str:
    """``k of n (x %)``; ``none of 0`` for an empty set of cases."""
    return f"{k} of {n} ({100 * k / n:.1f} %)" if n else "none of 0"


def _quantiles(v: np.ndarray) -> tuple[str, str, str]:
    v = v[np.isfinite(v)]
    if not v.size:
        return "n/a", "n/a", "n/a"
    return _g(float(np.median(v))), _g(float(np.quantile(v, 0.9))), _g(float(v.max()))


def _limits(facts: Facts) -> list[str]:
    ok, n_ok = facts.ok, int(facts.ok.sum())
    joint, torque = facts.worst["joint"], facts.worst["torque"]
    lines = ["## Limits", "", "| | cases that ran |", "|---|---|"]
    for title, mask in (
        ("joint limit passed (`joint_violation_rad` > 0)", joint > 0),
        ("commanded torque over its limit (`torque_violation_nm` > 0)", torque > 0),
        ("diverged", facts.diverged),
    ):
        lines.append(f"| {title} | {_of(int((mask & ok).sum()), n_ok)} |")
    lines += [
        "",
        "The torque counted is the one the PD commands; the plant applies it saturated at "
        "the limit, so the applied torque never passes it.",
    ]
    for title, v, unit in (("joint", joint, "rad"), ("commanded torque", torque, "N m")):
        if n_ok and np.nanmax(v[ok]) > 0:
            worst = int(np.nanargmax(np.where(ok, v, -np.inf)))
            lines.append(f"\nWorst {title} violation: {_g(v[worst])} {unit} (case {worst}).")
    return lines


def _costs(facts: Facts) -> list[str]:
    ok, n_ok = facts.ok, int(facts.ok.sum())
    settling = facts.settling[ok]
    lines = ["", "## What it costs (worst joint per case)", ""]
    lines += ["| per case | median | 90 % | max | cases |", "|---|---|---|---|---|"]
    settled = int(np.isfinite(settling).sum())
    rows = [
        ("settling time, 2 % band [s]", settling, f"settled: {_of(settled, n_ok)}"),
        ("IAE [rad s]", facts.worst["iae"][ok], ""),
        ("abs final error to the admissible target [rad]", facts.worst["final_error"][ok], ""),
        ("peak-to-peak over the last second [rad]", facts.worst["swing"][ok], ""),
    ]
    for title, v, note in rows:
        lines.append(f"| {title} | {' | '.join(_quantiles(v))} | {note} |")
    far = int((facts.worst["final_error"][ok] > SETTLED_RAD).sum())
    moving = int((facts.worst["swing"][ok] > SETTLED_RAD).sum())
    lines += [
        "",
        f"Ended more than 1 deg from the admissible target: {_of(far, n_ok)}; still moving "
        f"more than 1 deg peak to peak over the last second: {_of(moving, n_ok)}. The "
        "settling time is to the target itself: a target beyond a joint limit never "
        "settles (the arm stops at the limit); the admissible target is the target clipped "
        "to the joint limits.",
    ]
    return lines


def _fallbacks(spec: SweepSpec, facts: Facts) -> list[str]:
    if not facts.governor:
        return []
    ok, n_ok = facts.ok, int(facts.ok.sum())
    lines = ["", "## QP failures and fallbacks", ""]
    lines += ["| counter | cases with any | total | most in one case |", "|---|---|---|---|"]
    named = {f"fallbacks_{k}": v for k, v in facts.fallback_kinds.items()}
    for name, v in {**facts.counters, **named}.items():
        v = np.nan_to_num(v[ok])
        most = (
            f"{int(v.max())} (case {int(np.flatnonzero(ok)[int(v.argmax())])})" if v.any() else "0"
        )
        lines.append(f"| `{name}` | {_of(int((v > 0).sum()), n_ok)} | {int(v.sum())} | {most} |")
    troubled = np.flatnonzero(facts.troubled())
    if not troubled.size:
        return [*lines, "", "No case had a QP failure or a fallback."]
    shown = troubled[:N_TROUBLED]
    lines += ["", f"Cases with a QP failure or a fallback ({troubled.size}; the first "
              f"{shown.size}):", ""]  # fmt: skip
    lines += [
        "| case | QP failures | fallbacks (by kind) | joint violation [rad] "
        "| commanded torque over [N m] | reproduce |",
        "|---|---|---|---|---|---|",
    ]
    for i in shown:
        kinds = ", ".join(
            f"{k} {int(v[i])}" for k, v in facts.fallback_kinds.items() if np.nan_to_num(v[i]) > 0
        )
        qp = int(np.nan_to_num(facts.counters.get("qp_failures", np.zeros(facts.n))[i]))
        total = int(np.nan_to_num(facts.counters.get("fallbacks", np.zeros(facts.n))[i]))
        lines.append(
            f"| {int(i)} | {qp} | {total}{f' ({kinds})' if kinds else ''} "
            f"| {_g(facts.worst['joint'][i])} | {_g(facts.worst['torque'][i])} "
            f"| `{case_command(spec, int(i))}` |"
        )
    return lines


def _setting_values(spec: SweepSpec, path: Path, name: str, default: Any) -> list[Any]:
    """The values a setting takes in the sweep: its column, [base] or the default."""
    if name in spec.varied:
        return [v for v in read_results(path, columns=[name]).column(name).to_pylist()]
    return [spec.base.get(name, default)]


def _step_times(spec: SweepSpec, path: Path, facts: Facts, staging: Path) -> list[str]:
    times = _timings(path, facts.ok)
    if not times:
        return []
    sample_ms = [1e3 * v for v in _setting_values(spec, path, "sample_time_s", 0.05) if v]
    deadline = [v for v in _setting_values(spec, path, "deadline_ms", None) if v is not None]
    timing_figure(times, sample_ms, deadline, staging / "step_times.png")
    ts = ", ".join(f"{v:g}" for v in sorted(set(sample_ms)))
    lines = ["", "## Governor step times", ""]
    lines += ["| per case | median over cases [ms] | max over cases [ms] |", "|---|---|---|"]
    for name, v in times.items():
        lines.append(f"| `{name}` | {_g(float(np.median(v)))} | {_g(float(v.max()))} |")
    over = {name: int((v > min(sample_ms)).sum()) for name, v in times.items() if sample_ms}
    lines += [
        "",
        f"Sample time Ts = {ts} ms (a step must finish within it to run in real time). "
        f"Cases with a step longer than Ts: {over.get('step_ms_max', 0)} of "
        f"{len(times.get('step_ms_max', []))}. These are wall-clock times of this run on "
        "this machine: the p99 and above all the max of single steps swing with what else "
        "the machine runs (other processes, the number of workers); compare medians, and "
        "measure the worst step on an idle machine.",
        "",
        f"![step times]({FIGURES_DIR}/step_times.png)",
    ]
    return lines


def _field_table(labels: list[str], stats: list[dict[str, Any]], governor: bool) -> list[str]:
    heads = ["bin", "cases", "failed", "joint limit passed", "worst joint [rad]",
             "commanded torque over", "worst [N m]"]  # fmt: skip
    heads += ["QP failure or fallback"] if governor else []
    heads += ["settling median [s] (settled)", "IAE median [rad s]", "final error median [rad]"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for label, s in zip(labels, stats, strict=True):
        cells = [f"`{label}`", str(s["cases"]), str(s["failed"]), _of(s["joint_n"], s["ran"])]
        cells += [_g(s["joint_worst"]), _of(s["torque_n"], s["ran"]), _g(s["torque_worst"])]
        cells += [_of(s["troubled_n"], s["ran"])] if governor else []
        cells += [f"{_g(s['settling_median'])} ({s['settled_n']} of {s['ran']})"]
        cells += [_g(s["iae_median"]), _g(s["final_error_median"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _by_field(spec: SweepSpec, path: Path, facts: Facts, staging: Path) -> list[str]:
    if not spec.vary:
        return []
    table = read_results(path, columns=list(spec.varied))
    values = {name: table.column(name).to_pylist() for name in spec.varied}
    lines = ["", "## By varied field"]
    for dist in spec.vary:
        for panel in panels(dist, values):
            stats = [bin_stats(facts, idx) for idx in panel.members]
            field_figure(panel, stats, staging / f"{panel.stem}.png", facts.governor)
            lines += ["", f"### {panel.title}", ""]
            lines += [f"![{panel.title}]({FIGURES_DIR}/{panel.stem}.png)", ""]
            lines += _field_table(panel.labels, stats, facts.governor)
    return lines


def case_command(spec: SweepSpec, case: int) -> str:
    """The command in the summary that reproduces case ``case`` (saved under runs/)."""
    return reproduce_command(spec.case(case).config, out=f"runs/{spec.name}-case-{case}")


def write_report(out: Path, spec: SweepSpec) -> Path:
    """Write ``out/summary.md`` and ``out/figures/`` from ``out/results.parquet``."""
    path = out / RESULTS_FILE
    facts = Facts.read(path)
    n_ok = int(facts.ok.sum())
    lines = [
        f"# Sweep `{spec.name}`",
        "",
        f"{facts.n} cases ({spec.draws} draws x {spec.combinations} grid combinations), "
        f"seed {spec.seed}, spec `{SPEC_FILE}`: {n_ok} ran, {facts.n - n_ok} failed. "
        f"Every figure is read from `{RESULTS_FILE}`; counts are over the cases that ran.",
        "",
        *_limits(facts),
        *_costs(facts),
        *_fallbacks(spec, facts),
    ]
    staging = Path(tempfile.mkdtemp(prefix=f".{FIGURES_DIR}.partial-", dir=out))
    staging.chmod(0o755)
    try:
        lines += _step_times(spec, path, facts, staging)
        lines += _by_field(spec, path, facts, staging)
        lines += _worst_cases(spec, facts)
        final = out / FIGURES_DIR
        if final.exists():
            shutil.rmtree(final)
        os.replace(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    summary = out / SUMMARY_FILE
    write_atomic(summary, ("\n".join(lines) + "\n").encode())
    return summary


def _timings(path: Path, ok: np.ndarray) -> dict[str, np.ndarray]:
    names = result_columns(path)
    present = [c for c in TIMING_STATS if c in names]
    if not present:
        return {}
    table = read_results(path, columns=present)
    out = {}
    for name in present:
        v = np.array([np.nan if x is None else x for x in table.column(name).to_pylist()], float)
        v = v[ok & np.isfinite(v)]
        if v.size:
            out[name] = v
    return out


def _worst_cases(spec: SweepSpec, facts: Facts) -> list[str]:
    ok = facts.ok
    joint, torque = facts.worst["joint"], facts.worst["torque"]
    lines = ["", "## Worst cases", ""]
    picked: list[int] = []
    for v in (joint, torque):
        order = np.argsort(-np.where(ok & (v > 0), v, -np.inf), kind="stable")
        picked += [int(i) for i in order[:N_WORST] if ok[i] and v[i] > 0 and int(i) not in picked]
    picked += [int(i) for i in np.flatnonzero(facts.diverged & ok)[:N_WORST] if i not in picked]
    fallbacks = facts.counters.get("fallbacks", np.full(facts.n, np.nan))
    if not picked:
        lines.append("No case passed a limit or diverged.")
    else:
        lines += [
            "| case | joint violation [rad] | commanded torque over [N m] | diverged "
            "| fallbacks | reproduce |",
            "|---|---|---|---|---|---|",
        ]
        for i in picked:
            lines.append(
                f"| {i} | {_g(joint[i])} | {_g(torque[i])} "
                f"| {'yes' if facts.diverged[i] else 'no'} | {_g(fallbacks[i])} "
                f"| `{case_command(spec, i)}` |"
            )
    failed = np.flatnonzero(~ok)
    if failed.size:
        shown = min(N_ERRORS, failed.size)
        lines += ["", f"## Failed cases ({failed.size}; the first {shown})", ""]
        lines += ["| case | error | reproduce |", "|---|---|---|"]
        for i in failed[:N_ERRORS]:
            message = str(facts.errors[i]).replace("|", "\\|")
            lines.append(f"| {int(i)} | {message} | `{case_command(spec, int(i))}` |")
    return lines
