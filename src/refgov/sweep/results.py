"""The results table: the journal's rows as ``results.parquet``, one row per case.

Columns: ``case``, ``seed``, ``status``, ``error``, the varied fields under their
RunConfig names, then every column of :func:`refgov.sweep.case.metric_columns` in the
order they first appear. Per-joint values are list columns; a value a case does not have
(metrics of a failed case, governor columns of a PD-only case) is null. The table is
sorted by ``case`` and written in two streaming passes over the journal (columns and types,
then rows), a batch at a time, so memory stays flat in the number of cases; a rerun on the
same journal writes the same table.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from itertools import islice
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from refgov.errors import OutputError
from refgov.sweep.case import ZERO_FILL_KEY

LEADING = {"case": pa.int64(), "seed": pa.int64(), "status": pa.string(), "error": pa.string()}
BATCH_ROWS = 2048


def timing_columns(names: Iterable[str]) -> list[str]:
    """The columns that hold measured times (they differ between identical sweeps)."""
    return [n for n in names if n == "wall_s" or "_ms_" in n or n.endswith("_ms")]


def _batches(rows: Iterator[dict[str, Any]], size: int) -> Iterator[list[dict[str, Any]]]:
    while batch := list(islice(rows, size)):
        yield batch


def _filled(batch: list[dict[str, Any]], families: dict[str, set[str]]) -> list[dict[str, Any]]:
    """Counter families' absent kinds as 0 (a governor that never fell back: 0 fallbacks)."""
    for row in batch:
        for family in row.pop(ZERO_FILL_KEY, None) or {}:
            for kind in families.get(family, ()):
                row.setdefault(f"{family}_{kind}", 0)
    return batch


def _array(name: str, values: list[Any], type_: pa.DataType | None = None) -> pa.Array:
    try:
        return pa.array(values, type=type_)
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise OutputError(f"results column {name!r}: values of mixed types ({exc})") from None


def _ordered(columns: dict[str, None], families: dict[str, set[str]]) -> list[str]:
    """Column order: first appearance, with a counter family's kinds right after it."""
    members = {f"{family}_{kind}" for family, kinds in families.items() for kind in kinds}
    out: list[str] = []
    for name in columns:
        if name in members:
            continue
        out.append(name)
        if name in families:
            out += [f"{name}_{kind}" for kind in sorted(families[name])]
    return out


def write_results(
    rows: Callable[[], Iterator[dict[str, Any]]], path: Path, varied: Iterable[str]
) -> int:
    """Write ``results.parquet`` atomically from ``rows()`` (called twice); returns rows."""
    columns: dict[str, None] = dict.fromkeys((*LEADING, *varied))
    families: dict[str, set[str]] = {}
    schemas: list[pa.Schema] = []
    for batch in _batches(rows(), BATCH_ROWS):  # pass 1: columns and their types
        names: dict[str, None] = {}
        for row in batch:
            for family, kinds in (row.get(ZERO_FILL_KEY) or {}).items():
                families.setdefault(family, set()).update(kinds)
            names.update(dict.fromkeys(k for k in row if k != ZERO_FILL_KEY))
        columns.update(names)
        schemas.append(pa.schema([(c, _array(c, [r.get(c) for r in batch]).type) for c in names]))
    schemas.append(pa.schema(list(LEADING.items())))
    try:
        unified = pa.unify_schemas(schemas, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise OutputError(f"results: column types differ between cases ({exc})") from None
    fields = {f.name: f for f in unified}
    schema = pa.schema([fields.get(c, pa.field(c, pa.null())) for c in _ordered(columns, families)])
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    n = 0
    try:
        with pq.ParquetWriter(tmp, schema) as writer:
            for batch in _batches(rows(), BATCH_ROWS):
                batch = _filled(batch, families)
                arrays = [_array(f.name, [r.get(f.name) for r in batch], f.type) for f in schema]
                writer.write_table(pa.Table.from_arrays(arrays, schema=schema))
                n += len(batch)
            if n == 0:
                writer.write_table(schema.empty_table())
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{str(path)!r} is not writable: {exc.strerror or exc}") from exc
    return n


def read_results(path: Path, columns: list[str] | None = None) -> pa.Table:
    """``results.parquet`` (or some of its columns) as an Arrow table."""
    return pq.read_table(path, columns=columns)


def result_columns(path: Path) -> list[str]:
    """The column names of ``results.parquet`` (read from its footer only)."""
    return list(pq.read_schema(path).names)
