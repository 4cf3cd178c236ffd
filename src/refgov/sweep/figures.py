"""The sweep's figures (``DIR/figures/*.png``), drawn from :mod:`refgov.sweep.facts`.

* per varied field (or joint of one): the share of cases that pass a joint limit, whose
  commanded torque passes its limit and that had a QP failure or a fallback (each bar
  labelled ``k/n``, an empty bin marked as such, not drawn as 0 %); the settling time,
  IAE and final error to the admissible target (median bar, max marker);
* the governor's step times per case, with the sample time Ts (and the deadline).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from refgov.sweep.facts import Panel

EMPTY = "#dddddd"


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _positions(panel: Panel) -> tuple[np.ndarray, float]:
    if panel.centers is not None:
        return panel.centers, 0.9 * panel.width
    return np.arange(len(panel.labels), dtype=float), 0.8


def _shares(ax: Any, x: np.ndarray, width: float, counts: list[tuple[int, int]], colour: str):
    """Bars of k/n in %, each labelled k/n; a bin without cases is a grey 'none' mark."""
    top = max([100.0 * k / n for k, n in counts if n] + [1.0])
    for xi, (k, n) in zip(x, counts, strict=True):
        if n == 0:
            ax.bar(xi, top, width=width, color="none", edgecolor=EMPTY, hatch="//")
            ax.text(xi, 0.02 * top, "none", ha="center", va="bottom", fontsize=7, color="grey")
            continue
        ax.bar(xi, 100.0 * k / n, width=width, color=colour)
        ax.text(xi, 100.0 * k / n, f"{k}/{n}", ha="center", va="bottom", fontsize=7)
    ax.set_ylim(0, top * 1.18)
    ax.set_ylabel("% of the bin's cases")


def _spread(ax: Any, x: np.ndarray, width: float, stats: list[dict[str, Any]], key: str, c: str):
    """Median bars and max markers of one quantity; n (cases with a value) on top."""
    med = np.array([s[f"{key}_median"] for s in stats], dtype=float)
    top = np.array([s[f"{key}_max"] for s in stats], dtype=float)
    ax.bar(x, np.nan_to_num(med), width=width, color=c)
    ax.plot(x, top, linestyle="none", marker="v", color="black", markersize=4)
    finite = top[np.isfinite(top)]
    ax.set_ylim(0, 1.25 * float(finite.max()) if finite.size and finite.max() > 0 else 1.0)
    where = ax.get_xaxis_transform()  # x in data, y in axes fractions
    for xi, s in zip(x, stats, strict=True):
        if s["ran"] == 0:
            ax.text(xi, 0.02, "none", transform=where, ha="center", fontsize=7, color="grey")
        elif key == "settling" and s["ran"] > s["settled_n"]:
            never = f"never\n{s['ran'] - s['settled_n']}/{s['ran']}"
            ax.text(xi, 0.84, never, transform=where, ha="center", fontsize=7, color="tab:red")


def field_figure(panel: Panel, stats: list[dict[str, Any]], path: Path, governor: bool) -> None:
    """The six plots of one varied field (module docstring)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    x, width = _positions(panel)
    shares = [
        ("joint_n", "joint limit passed", "tab:red"),
        ("torque_n", "commanded torque over its limit", "tab:orange"),
        ("troubled_n", "QP failure or fallback", "tab:purple"),
    ]
    for ax, (key, title, colour) in zip(axes[0], shares, strict=True):
        ax.set_title(title, fontsize=10)
        if key == "troubled_n" and not governor:
            ax.text(0.5, 0.5, "no governor", transform=ax.transAxes, ha="center", color="grey")
        else:
            _shares(ax, x, width, [(s[key], s["ran"]) for s in stats], colour)
        ax.grid(True, alpha=0.3)
    spreads = [
        ("settling", "settling time, last joint [s]", "tab:blue"),
        ("iae", "IAE, worst joint [rad s]", "tab:green"),
        ("final_error", "final |error| to admissible target, worst joint [rad]", "tab:gray"),
    ]
    for ax, (key, title, colour) in zip(axes[1], spreads, strict=True):
        ax.set_title(title, fontsize=10)
        _spread(ax, x, width, stats, key, colour)
        ax.grid(True, alpha=0.3)
        ax.set_xlabel(panel.title)
        if panel.centers is None:
            ax.set_xticks(x, panel.labels, rotation=30, ha="right", fontsize=8)
    n = sum(s["cases"] for s in stats)
    ran = sum(s["ran"] for s in stats)
    fig.suptitle(
        f"by {panel.title}: {ran} of {n} cases ran. Top: k/n of a bin's cases; "
        "bottom: median bar, max \u25bc"
    )
    bottom = 0.2 if panel.centers is None else 0.09  # room for slanted category labels
    fig.subplots_adjust(left=0.06, right=0.99, top=0.9, bottom=bottom, hspace=0.3, wspace=0.22)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def timing_figure(
    times: dict[str, np.ndarray], sample_ms: list[float], deadline_ms: list[float], path: Path
) -> None:
    """Histograms of the per-case step-time statistics, with Ts (and the deadline)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 4.8))
    every = np.concatenate(list(times.values()))
    lo = max(float(every.min()), 1e-3)
    hi = max(float(every.max()), *sample_ms, *deadline_ms, 2e-3)
    bins = np.geomspace(lo, hi * 1.0001, 40)
    for name, v in times.items():
        ax.hist(np.clip(v, lo, None), bins=bins, histtype="step", linewidth=1.5, label=name)
    for k, ts in enumerate(sorted(set(sample_ms))):
        ax.axvline(ts, color="black", linestyle="--", linewidth=1.2,
                   label="sample time Ts" if k == 0 else None)  # fmt: skip
    for k, d in enumerate(sorted(set(deadline_ms))):
        ax.axvline(d, color="tab:red", linestyle=":", linewidth=1.2,
                   label="deadline" if k == 0 else None)  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("governor step time per case [ms] (wall clock)")
    ax.set_ylabel("cases")
    ax.set_title(
        "p99 and max are wall-clock times of single steps: they swing with the machine's load",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.subplots_adjust(left=0.09, right=0.97, top=0.92, bottom=0.12)
    fig.savefig(path, dpi=90)
    plt.close(fig)
