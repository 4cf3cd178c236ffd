"""The sweep's summary (``summary.md``) and figures (``figures/*.png``), from the table.

A case *violates* a limit when ``joint_violation_rad`` (or ``torque_violation_nm``) of
some joint is above 0, as its ``metrics.json`` says. Rates are over the cases that ran
(``status == ok``). Each varied field is cut into bins (numbers: 10 equal-width bins,
one figure per joint for per-joint values; choices and grids: one bin per value); each
bin shows its violation rates and its worst violations. The worst cases are listed with
the command that reproduces each (:mod:`refgov.sweep.command`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from refgov.sweep.command import reproduce_command
from refgov.sweep.journal import FIGURES_DIR, RESULTS_FILE, SPEC_FILE, SUMMARY_FILE, write_atomic
from refgov.sweep.results import read_results, result_columns
from refgov.sweep.spec import Distribution, SweepSpec

N_BINS = 10
N_WORST = 5
N_ERRORS = 10
TIMING_STATS = ("step_ms_median", "step_ms_p99", "step_ms_max")


def _worst(values: list[Any]) -> np.ndarray:
    """Per case: the largest per-joint value (NaN for a case without metrics)."""
    return np.array([max(v) if v else np.nan for v in values], dtype=float)


@dataclass
class Facts:
    """The per-case columns the report reads."""

    n: int
    ok: np.ndarray
    joint: np.ndarray
    torque: np.ndarray
    diverged: np.ndarray
    errors: list[str | None]

    @classmethod
    def read(cls, path: Path) -> Facts:
        table = read_results(path, columns=_present(result_columns(path)))
        col = {name: table.column(name).to_pylist() for name in table.schema.names}
        n = table.num_rows
        status = col.get("status", ["error"] * n)
        return cls(
            n=n,
            ok=np.array([s == "ok" for s in status], dtype=bool),
            joint=_worst(col.get("joint_violation_rad", [None] * n)),
            torque=_worst(col.get("torque_violation_nm", [None] * n)),
            diverged=np.array([bool(d) for d in col.get("diverged", [False] * n)], dtype=bool),
            errors=col.get("error", [None] * n),
        )


def _present(names: list[str]) -> list[str]:
    wanted = {"status", "error", "joint_violation_rad", "torque_violation_nm", "diverged"}
    return [n for n in names if n in wanted]


def _rate(mask: np.ndarray, ok: np.ndarray) -> float | None:
    return float(mask[ok].mean()) if ok.any() else None


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def _g(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.4g}"


@dataclass
class Panel:
    """One varied quantity cut into bins: labels and, per bin, the case indices."""

    title: str
    stem: str
    labels: list[str]
    members: list[np.ndarray]
    centers: np.ndarray | None  # numeric bins: centres and width for the x axis
    width: float = 1.0


def _floats(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return [_floats(v) for v in value]
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return value


def _label(value: Any) -> str:
    """One label for a value, whether it reads 1 or 1.0, (1, 1) or [1.0, 1.0]."""
    return value if isinstance(value, str) else json.dumps(_floats(value))


def _panels(dist: Distribution, values: list[Any]) -> list[Panel]:
    if dist.kind in ("choice", "grid"):
        labels = list(dict.fromkeys(_label(v) for v in dist.values))
        keys = [_label(v) for v in values]
        members = [np.flatnonzero([k == lab for k in keys]) for lab in labels]
        return [Panel(dist.field, dist.field, labels, members, None)]
    columns = (
        [("", np.array(values, dtype=float))]
        if not dist.per_joint
        else [
            (f" (joint {j + 1})", np.array([v[j] for v in values], dtype=float))
            for j in range(len(dist.a))  # type: ignore[arg-type]
        ]
    )
    panels = []
    for suffix, x in columns:
        lo, hi = float(np.min(x)), float(np.max(x))
        if hi <= lo:
            hi = lo + 1e-12
        edges = np.linspace(lo, hi, N_BINS + 1)
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, N_BINS - 1)
        labels = [f"[{edges[k]:.4g}, {edges[k + 1]:.4g}]" for k in range(N_BINS)]
        members = [np.flatnonzero(which == k) for k in range(N_BINS)]
        stem = dist.field + (f"_{suffix.split()[-1].rstrip(')')}" if suffix else "")
        centers = 0.5 * (edges[:-1] + edges[1:])
        panels.append(
            Panel(dist.field + suffix, stem, labels, members, centers, float(edges[1] - edges[0]))
        )
    return panels


def _bin_stats(facts: Facts, idx: np.ndarray) -> dict[str, Any]:
    ok = idx[facts.ok[idx]]
    j, t = facts.joint[ok], facts.torque[ok]
    return {
        "cases": len(idx),
        "failed": int(len(idx) - len(ok)),
        "joint_rate": float((j > 0).mean()) if len(ok) else None,
        "joint_worst": float(np.nanmax(j)) if len(ok) else np.nan,
        "torque_rate": float((t > 0).mean()) if len(ok) else None,
        "torque_worst": float(np.nanmax(t)) if len(ok) else np.nan,
    }


def _figure(panel: Panel, stats: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    x = panel.centers if panel.centers is not None else np.arange(len(panel.labels))
    width = 0.9 * panel.width if panel.centers is not None else 0.8
    series = [
        ("joint_rate", "joint limit violated [share]", 100.0, "tab:red"),
        ("torque_rate", "torque limit violated [share]", 100.0, "tab:orange"),
        ("joint_worst", "worst joint violation [rad]", 1.0, "tab:red"),
        ("torque_worst", "worst torque violation [N m]", 1.0, "tab:orange"),
    ]
    for ax, (key, title, scale, colour) in zip(axes.flat, series, strict=True):
        y = np.array([np.nan if s[key] is None else s[key] * scale for s in stats], dtype=float)
        ax.bar(x, np.nan_to_num(y), width=width, color=colour)
        ax.set_title(title.replace("[share]", "[%]"), fontsize=10)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel(panel.title)
        if panel.centers is None:
            ax.set_xticks(x, panel.labels, rotation=30, ha="right", fontsize=8)
    fig.suptitle(f"violations by {panel.title} ({sum(s['cases'] for s in stats)} cases)")
    # a fixed layout: tight_layout measured at 40 % of the report's time
    bottom = 0.2 if panel.centers is None else 0.1  # room for slanted category labels
    fig.subplots_adjust(left=0.08, right=0.98, top=0.9, bottom=bottom, hspace=0.3, wspace=0.2)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _timing_figure(times: dict[str, np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    finite = np.concatenate([v for v in times.values()])
    lo, hi = max(float(finite.min()), 1e-3), max(float(finite.max()), 2e-3)
    bins = np.geomspace(lo, hi * 1.0001, 40)
    for name, v in times.items():
        ax.hist(np.clip(v, lo, None), bins=bins, histtype="step", linewidth=1.5, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("governor step time per case [ms]")
    ax.set_ylabel("cases")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.subplots_adjust(left=0.1, right=0.97, top=0.95, bottom=0.13)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def case_command(spec: SweepSpec, case: int) -> str:
    """The command in the summary that reproduces case ``case`` (saved under runs/)."""
    return reproduce_command(spec.case(case).config, out=f"runs/{spec.name}-case-{case}")


def write_report(out: Path, spec: SweepSpec) -> Path:
    """Write ``out/summary.md`` and ``out/figures/`` from ``out/results.parquet``."""
    path = out / RESULTS_FILE
    facts = Facts.read(path)
    table = read_results(path, columns=[c for c in spec.varied])
    ok = facts.ok
    n_ok = int(ok.sum())
    lines = [
        f"# Sweep `{spec.name}`",
        "",
        f"{facts.n} cases ({spec.draws} draws x {spec.combinations} grid combinations), "
        f"seed {spec.seed}, spec `{SPEC_FILE}`: {n_ok} ran, {facts.n - n_ok} failed. "
        f"Every figure is read from `{RESULTS_FILE}`. A case violates a limit when "
        "`joint_violation_rad` or `torque_violation_nm` is above 0 for some joint; "
        "rates are over the cases that ran.",
        "",
        "| | cases | share of the cases that ran |",
        "|---|---|---|",
    ]
    for title, mask in (
        ("joint limit violated", facts.joint > 0),
        ("torque limit violated", facts.torque > 0),
        ("diverged", facts.diverged),
    ):
        lines.append(f"| {title} | {int((mask & ok).sum())} | {_pct(_rate(mask, ok))} |")
    for title, v, unit in (("joint", facts.joint, "rad"), ("torque", facts.torque, "N m")):
        if n_ok and np.nanmax(v[ok]) > 0:
            worst = int(np.nanargmax(np.where(ok, v, -np.inf)))
            lines.append(f"\nWorst {title} violation: {_g(v[worst])} {unit} (case {worst}).")
    staging = Path(tempfile.mkdtemp(prefix=f".{FIGURES_DIR}.partial-", dir=out))
    staging.chmod(0o755)
    try:
        times = _timings(path, ok)
        if times:
            _timing_figure(times, staging / "step_times.png")
            lines += ["", "## Governor step times", ""]
            lines += ["| per case | median over cases [ms] | max over cases [ms] |"]
            lines += ["|---|---|---|"]
            for name, v in times.items():
                lines.append(f"| `{name}` | {_g(float(np.median(v)))} | {_g(float(v.max()))} |")
            lines += ["", f"![step times]({FIGURES_DIR}/step_times.png)"]
        if spec.vary:
            lines += ["", "## By varied field"]
        for dist in spec.vary:
            values = table.column(dist.field).to_pylist()
            for panel in _panels(dist, values):
                stats = [_bin_stats(facts, idx) for idx in panel.members]
                _figure(panel, stats, staging / f"{panel.stem}.png")
                image = f"![{panel.title}]({FIGURES_DIR}/{panel.stem}.png)"
                lines += ["", f"### {panel.title}", "", image, ""]
                lines += [
                    "| bin | cases | failed | joint violated | worst joint [rad] "
                    "| torque violated | worst torque [N m] |",
                    "|---|---|---|---|---|---|---|",
                ]
                for label, s in zip(panel.labels, stats, strict=True):
                    lines.append(
                        f"| `{label}` | {s['cases']} | {s['failed']} | {_pct(s['joint_rate'])} "
                        f"| {_g(s['joint_worst'])} | {_pct(s['torque_rate'])} "
                        f"| {_g(s['torque_worst'])} |"
                    )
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
    lines = ["", "## Worst cases", ""]
    picked: list[int] = []
    for v in (facts.joint, facts.torque):
        order = np.argsort(-np.where(ok & (v > 0), v, -np.inf), kind="stable")
        picked += [int(i) for i in order[:N_WORST] if ok[i] and v[i] > 0 and int(i) not in picked]
    picked += [int(i) for i in np.flatnonzero(facts.diverged & ok)[:N_WORST] if i not in picked]
    if not picked:
        lines.append("No case violated a limit or diverged.")
    else:
        lines += [
            "| case | joint violation [rad] | torque violation [N m] | diverged | reproduce |",
            "|---|---|---|---|---|",
        ]
        for i in picked:
            lines.append(
                f"| {i} | {_g(facts.joint[i])} | {_g(facts.torque[i])} "
                f"| {'yes' if facts.diverged[i] else 'no'} | `{case_command(spec, i)}` |"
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
