"""What the sweep's report reads from ``results.parquet``: one number per case for each
quantity, the bins of each varied field, and each bin's figures.

Per case, per-joint values are reduced to the worst joint: the largest violation, the
last joint to settle (``inf`` when one never settles), the largest IAE, |final error to
the admissible target| and peak-to-peak angle over the last second. A value a case does
not have (a failed case; governor counters of a PD-only run) is NaN.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from refgov.sweep.case import SWING_COLUMN
from refgov.sweep.results import read_results, result_columns
from refgov.sweep.spec import Distribution

N_BINS = 10
MAX_CATEGORIES = 30
"""A varied field with more distinct values than this (and not numbers) gets no panel."""

COUNTERS = ("qp_failures", "fallbacks", "refinement_cap_steps", "deadline_steps")
"""Governor counters the report counts per case (absent for PD-only runs)."""

PER_JOINT = {
    "joint": "joint_violation_rad",
    "torque": "torque_violation_nm",
    "iae": "iae_rad_s",
    "final_error": "final_admissible_error_rad",
    "swing": SWING_COLUMN,
}


def _worst(values: list[Any], absolute: bool = False) -> np.ndarray:
    """Per case: the largest per-joint value (NaN for a case without it)."""
    out = np.full(len(values), np.nan)
    for i, v in enumerate(values):
        if v:
            a = np.array([np.nan if x is None else x for x in v], dtype=float)
            out[i] = np.nanmax(np.abs(a) if absolute else a)
    return out


def _settling(values: list[Any]) -> np.ndarray:
    """Per case: the last joint's settling time, inf if a joint never settles."""
    out = np.full(len(values), np.nan)
    for i, v in enumerate(values):
        if v:
            out[i] = np.inf if any(x is None for x in v) else max(v)
    return out


def _numbers(values: list[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


@dataclass
class Facts:
    """The per-case quantities of the report (see the module docstring)."""

    n: int
    ok: np.ndarray
    errors: list[str | None]
    diverged: np.ndarray
    worst: dict[str, np.ndarray]  # PER_JOINT's keys, reduced to the worst joint
    settling: np.ndarray
    counters: dict[str, np.ndarray]  # COUNTERS present in the table
    fallback_kinds: dict[str, np.ndarray]  # fallbacks_<kind> -> per case
    columns: list[str] = field(default_factory=list)

    @classmethod
    def read(cls, path: Path) -> Facts:
        names = result_columns(path)
        kinds = [c for c in names if c.startswith("fallbacks_")]
        wanted = {"status", "error", "diverged", "settling_time_s", *PER_JOINT.values()}
        wanted |= {*COUNTERS, *kinds}
        table = read_results(path, columns=[c for c in names if c in wanted])
        col = {name: table.column(name).to_pylist() for name in table.schema.names}
        n = table.num_rows
        none = [None] * n
        return cls(
            n=n,
            ok=np.array([s == "ok" for s in col.get("status", ["error"] * n)], dtype=bool),
            errors=col.get("error", none),
            diverged=np.array([bool(d) for d in col.get("diverged", none)], dtype=bool),
            worst={
                key: _worst(col.get(name, none), absolute=key == "final_error")
                for key, name in PER_JOINT.items()
            },
            settling=_settling(col.get("settling_time_s", none)),
            counters={c: _numbers(col[c]) for c in COUNTERS if c in col},
            fallback_kinds={k.removeprefix("fallbacks_"): _numbers(col[k]) for k in kinds},
            columns=names,
        )

    @property
    def governor(self) -> bool:
        """Whether some case that ran has governor counters."""
        q = self.counters.get("qp_failures")
        return q is not None and bool(np.isfinite(q[self.ok]).any())

    def troubled(self) -> np.ndarray:
        """Cases with a QP failure or a fallback."""
        out = np.zeros(self.n, dtype=bool)
        for name in ("qp_failures", "fallbacks"):
            if name in self.counters:
                out |= np.nan_to_num(self.counters[name]) > 0
        return out & self.ok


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
    if isinstance(value, dict):
        return {k: _floats(v) for k, v in value.items()}
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return value


def label(value: Any) -> str:
    """One label for a value, whether it reads 1 or 1.0, (1, 1) or [1.0, 1.0]."""
    if isinstance(value, str):
        return value
    return json.dumps(_floats(value), sort_keys=True)


def _categorical(name: str, categories: list[Any], values: list[Any]) -> list[Panel]:
    keys = [label(v) for v in values]
    labels = list(dict.fromkeys([*(label(c) for c in categories), *keys]))
    if len(labels) > MAX_CATEGORIES:
        return []
    members = [np.flatnonzero([k == lab for k in keys]) for lab in labels]
    return [Panel(name, name, labels, members, None)]


def _numeric(name: str, values: list[Any]) -> list[Panel] | None:
    """Equal-width bins of a number, or one set of bins per joint; None if not numbers."""
    try:
        x = np.array(values, dtype=float)
    except (TypeError, ValueError):
        return None
    if x.ndim == 1:
        columns = [("", x)]
    elif x.ndim == 2:
        columns = [(f" (joint {j + 1})", x[:, j]) for j in range(x.shape[1])]
    else:
        return None
    panels = []
    for suffix, v in columns:
        if not np.all(np.isfinite(v)) or v.size == 0:
            return None
        lo, hi = float(np.min(v)), float(np.max(v))
        if hi <= lo:
            hi = lo + 1e-12
        edges = np.linspace(lo, hi, N_BINS + 1)
        which = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, N_BINS - 1)
        labels = [f"[{edges[k]:.4g}, {edges[k + 1]:.4g}]" for k in range(N_BINS)]
        members = [np.flatnonzero(which == k) for k in range(N_BINS)]
        stem = name + (f"_{suffix.split()[-1].rstrip(')')}" if suffix else "")
        centers = 0.5 * (edges[:-1] + edges[1:])
        width = float(edges[1] - edges[0])
        panels.append(Panel(name + suffix, stem, labels, members, centers, width))
    return panels


def panels(dist: Distribution, values: dict[str, list[Any]]) -> list[Panel]:
    """The panels of one ``[vary]`` key: numbers in 10 equal-width bins (per joint for
    per-joint values), a choice or a grid one bin per value, a mixture one bin per
    component and its fields each as numbers or, if only chosen, one bin per value."""
    if dist.kind in ("choice", "grid"):
        return _categorical(dist.field, list(dist.values), values[dist.field])
    if dist.kind in ("uniform", "normal"):
        return _numeric(dist.field, values[dist.field]) or []
    out = _categorical(dist.field, [c.name for c in dist.components], values[dist.field])
    for k, name in enumerate(dist.config_fields):
        inner = [c.fields[k] for c in dist.components]
        column = values[name]
        if all(d.kind == "choice" for d in inner):
            chosen = [v for d in inner for v in d.values]
            out += _categorical(name, chosen, column)
        else:
            out += _numeric(name, column) or _categorical(name, [], column)
    return out


def _median(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else np.nan


def _max(v: np.ndarray) -> float:
    v = v[~np.isnan(v)]
    return float(np.max(v)) if v.size else np.nan


def bin_stats(facts: Facts, idx: np.ndarray) -> dict[str, Any]:
    """A bin's case counts and figures (over the cases of the bin that ran)."""
    ok = idx[facts.ok[idx]]
    w = {k: v[ok] for k, v in facts.worst.items()}
    settling = facts.settling[ok]
    return {
        "cases": len(idx),
        "ran": len(ok),
        "failed": int(len(idx) - len(ok)),
        "joint_n": int((w["joint"] > 0).sum()),
        "joint_worst": _max(w["joint"]),
        "torque_n": int((w["torque"] > 0).sum()),
        "torque_worst": _max(w["torque"]),
        "troubled_n": int(facts.troubled()[ok].sum()),
        "settled_n": int(np.isfinite(settling).sum()),
        "settling_median": _median(settling),
        "settling_max": _max(np.where(np.isfinite(settling), settling, np.nan)),
        "iae_median": _median(w["iae"]),
        "iae_max": _max(w["iae"]),
        "final_error_median": _median(w["final_error"]),
        "final_error_max": _max(w["final_error"]),
    }
