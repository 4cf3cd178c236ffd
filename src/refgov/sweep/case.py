"""One case of a sweep, run where a worker runs it: RunConfig -> run() -> one table row.

:func:`run_case` is what a local worker process or a Dask worker executes. It writes no
file into the sweep's folder (only the coordinating process does): with ``keep_run`` it
saves the run directory into a private temporary folder and returns its files' bytes.
"""

from __future__ import annotations

import json
import tempfile
import threading
from pathlib import Path
from typing import Any

STATS = frozenset({"median", "p99", "max", "mean", "min"})
"""Keys of a summary-statistics entry (e.g. ``step_ms``), flattened as ``step_ms_p99``."""

SWING_COLUMN = "last_second_swing_rad"
"""Column of :func:`last_second_swing` (from the trajectory: not a key of metrics.json)."""

LAST_SECOND_S = 1.0

ZERO_FILL_KEY = "_zero_fill"
"""Row entry naming the counter families (``fallbacks``) whose absent kinds count 0."""

# MuJoCo's control callback is process-global: a Dask worker with several threads must
# not run two cases at once in one process.
_RUN_LOCK = threading.Lock()
_ARMS: dict[str, Any] = {}


def _plain(value: Any) -> Any:
    """JSON- and Arrow-ready: tuples as lists, recursively."""
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_stats(value: Any) -> bool:
    return (
        isinstance(value, dict)
        and bool(value)
        and set(value) <= STATS
        and all(v is None or isinstance(v, int | float) for v in value.values())
    )


def metric_columns(metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics.json`` as table columns.

    Every key keeps its name; a dict-valued key other than ``governor`` is flattened as
    ``key_sub``. From the ``governor`` entry: each timing statistic as ``name_stat``
    (``step_ms_median``, ``step_ms_p99``, ``step_ms_max``, ``solve_ms_p99``...), each
    integer counter under its name (``qp_failures``, ``closed_form_steps``...), and each
    dict of counts (``fallbacks``) as its total plus ``fallbacks_<kind>``. A governor
    name that collides with another column gets a ``governor_`` prefix.
    """
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if key == "governor":
            continue
        if isinstance(value, dict):
            for sub, v in value.items():
                out[f"{key}_{sub}"] = _plain(v)
        else:
            out[key] = _plain(value)
    governor = metrics.get("governor")
    if not isinstance(governor, dict):
        return out
    zero_fill: dict[str, list[str]] = {}

    def put(name: str, value: Any) -> str:
        name = name if name not in out else f"governor_{name}"
        out[name] = value
        return name

    for key, value in governor.items():
        if _is_stats(value):
            for stat, v in value.items():
                put(f"{key}_{stat}", v)
        elif _is_int(value):
            put(key, value)
        elif isinstance(value, dict) and all(_is_int(v) for v in value.values()):
            family = put(key, sum(value.values()))
            for kind, count in value.items():
                out[f"{family}_{kind}"] = count
            zero_fill[family] = sorted(value)
    out[ZERO_FILL_KEY] = zero_fill
    return out


def _message(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def _arm(model: str) -> Any:
    """The nominal arm for ``model``, compiled once per worker process."""
    from refgov.arm import load_arm

    if model not in _ARMS:
        _ARMS[model] = load_arm(model)
    return _ARMS[model]


def _run_files(result: Any, recording: bool) -> dict[str, bytes]:
    """The run directory that ``refgov.rundir.save`` writes, as {file name: bytes}."""
    from refgov.rundir import save

    with tempfile.TemporaryDirectory(prefix="refgov-case-") as tmp:
        folder = save(result, Path(tmp) / "run", recording=recording)
        return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def run_cases(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`run_case` for each task, in order (one Dask task carries a batch)."""
    return [run_case(task) for task in tasks]


def _columns(task: dict[str, Any]) -> dict[str, Any]:
    """The varied columns: the case's values as the spec drew them (``columns``), or,
    for a task without them, the config's values of the ``varied`` fields."""
    if "columns" in task:
        return {k: _plain(v) for k, v in task["columns"].items()}
    return {f: _plain(task["config"].get(f)) for f in task.get("varied", ())}


def last_second_swing(result: Any) -> list[float]:
    """Per joint, the peak-to-peak angle over the run's last second, rad (a limit cycle
    or a late settling keeps it above 0; a run shorter than 1 s: the whole run)."""
    import numpy as np

    last = result.q[result.t >= result.t[-1] - LAST_SECOND_S]
    return [float(v) for v in np.ptp(last, axis=0)]


def _unjsonable(row: dict[str, Any]) -> str | None:
    """The first column of ``row`` that JSON cannot hold, with its type, or None."""
    for key, value in row.items():
        try:
            json.dumps(value)
        except (TypeError, ValueError):
            return f"{key} ({type(value).__name__})"
    return None


def run_case(task: dict[str, Any]) -> dict[str, Any]:
    """Run one case; never raises for a failing case.

    Args:
        task: ``case`` (index), ``seed``, ``config`` (RunConfig keyword arguments),
            ``columns`` (the varied columns' values; or ``varied``, the field names whose
            config values become columns), ``keep_run`` and ``recording`` (return the run
            directory's files, with or without the rerun recording).

    Returns:
        ``{"row": {...}, "files": {name: bytes} or None}``; the row has ``case``,
        ``seed``, ``status`` (``ok`` or ``error``), ``error`` (the message), the varied
        columns and, for ``ok``, :func:`metric_columns` of the run's metrics and
        ``last_second_swing_rad``. Every value of the row is JSON (else it is an error
        row that names the column).
    """
    from refgov.simulation import RunConfig, run

    raw = task["config"]
    head: dict[str, Any] = {"case": task["case"], "seed": task["seed"], "status": "ok"}
    head["error"] = None
    varied = _columns(task)

    def failed(message: str) -> dict[str, Any]:
        return {"row": {**head, "status": "error", "error": message, **varied}, "files": None}

    files: dict[str, bytes] | None = None
    try:
        config = RunConfig(**raw)
        with _RUN_LOCK:
            result = run(config, _arm(config.model))
        if task.get("keep_run"):
            files = _run_files(result, bool(task.get("recording")))
        row = {**head, **varied, **metric_columns(result.metrics)}
        row[SWING_COLUMN] = last_second_swing(result)
    except Exception as exc:
        return failed(_message(exc))
    row.update(varied)  # a metric of the same name (target_rad...) holds the same value
    row.update(head)  # never a metric
    bad = _unjsonable(row)
    if bad is not None:
        return failed(f"OutputError: the table cannot hold column {bad}")
    return {"row": row, "files": files}
