"""The sweep spec: a TOML file that names a study, its fixed settings and its draws.

::

    name = "mismatch"
    cases = 1000          # random draws; each grid value multiplies them
    seed = 1

    [base]                # RunConfig fields, fixed for every case
    scenario = "governor-constrained"

    [vary]                # RunConfig fields, drawn per case
    target_rad = { uniform = [[-0.6, -3.2], [1.3, 3.2]] }   # per-joint low / high
    plant_inertia_scale = { normal = [1.0, 0.1] }            # mean, std
    payload_kg = { choice = [0.0, 0.5, 1.0] }
    solver = { grid = ["clarabel", "daqp"] }
    motion = { mixture = [                                  # one component per case
      { name = "any", weight = 2, initial_rad = { uniform = [[-0.4, -2.9], [1.0, 2.9]] } },
      { name = "high", weight = 1, initial_rad = { choice = [[0.9, 2.5]] } },
    ] }

A mixture's components may also be written as TOML tables, one ``[[vary.motion.mixture]]``
header each (``tools/studies/battery.toml``). The draw kinds are
:mod:`refgov.sweep.draws`'s. Case ``i`` is draw ``d = i // G`` with
grid combination ``g = i % G`` (``G`` the number of grid combinations, last grid key
fastest). Draw ``d`` takes its values and its seed from
``numpy.random.SeedSequence(seed, spawn_key=(d,))`` alone, so the same spec gives the
same cases in any order, on any machine, and cases that differ only in a grid value share
their draws and their measurement noise (paired comparisons). Without a grid, ``d = i``.

Field names, their types and their checks come from :class:`refgov.simulation.RunConfig`
itself (``dataclasses.fields``, its annotations, ``RunConfig`` and ``validate``;
:mod:`refgov.sweep.checks`): a field added there can be swept without a change here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from refgov.errors import ConfigError
from refgov.sweep.checks import check_spec_values
from refgov.sweep.draws import Distribution, frozen, parse_distribution

__all__ = ["Case", "Distribution", "SweepSpec", "load_spec", "parse_spec"]

SPEC_KEYS = ("name", "cases", "seed", "base", "vary")
MAX_CASES = 100_000_000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_COLUMN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def config_fields() -> dict[str, dataclasses.Field[Any]]:
    """RunConfig's fields by name (read at call time, so new fields are sweepable)."""
    from refgov.simulation import RunConfig

    return {f.name: f for f in dataclasses.fields(RunConfig)}


@dataclass(frozen=True)
class Case:
    """One case: its index, its seed, the RunConfig keyword arguments and its table
    values of the varied keys (``columns``: JSON-ready, a mixture's component name too)."""

    index: int
    seed: int
    config: dict[str, Any]
    columns: dict[str, Any] = dataclasses.field(default_factory=dict)


def plain(value: Any) -> Any:
    """JSON- and Arrow-ready: tuples as lists, recursively."""
    if isinstance(value, tuple | list):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, checked spec. ``n_cases = draws * grid combinations``."""

    name: str
    draws: int
    seed: int
    base: dict[str, Any]
    vary: tuple[Distribution, ...]
    text: str
    sha256: str

    @property
    def random(self) -> tuple[Distribution, ...]:
        return tuple(d for d in self.vary if d.kind != "grid")

    @property
    def grids(self) -> tuple[Distribution, ...]:
        return tuple(d for d in self.vary if d.kind == "grid")

    @property
    def combinations(self) -> int:
        return math.prod(len(d.values) for d in self.grids)

    @property
    def n_cases(self) -> int:
        return self.draws * self.combinations

    @property
    def varied(self) -> tuple[str, ...]:
        """The varied columns, in spec order: each key's field (a mixture: its name
        column, then its fields)."""
        return tuple(c for d in self.vary for c in d.columns)

    def case(self, index: int) -> Case:
        """Case ``index``: a pure function of the spec and the index."""
        if not 0 <= index < self.n_cases:
            raise ConfigError(f"case {index}: expected an index in [0, {self.n_cases})")
        draw, combo = divmod(index, self.combinations)
        seq = np.random.SeedSequence(self.seed, spawn_key=(draw,))
        case_seed = int(seq.generate_state(1, np.uint32)[0])
        rng = np.random.default_rng(seq.spawn(1)[0])
        values: dict[str, Any] = {}
        for d in self.random:
            values.update(d.sample(rng))
        for d in reversed(self.grids):  # the last grid key varies fastest
            combo, k = divmod(combo, len(d.values))
            values[d.field] = d.values[k]
        fields = {f for d in self.vary for f in d.config_fields}
        config = {**self.base, **{f: values[f] for f in self.varied if f in fields}}
        config["seed"] = case_seed
        columns = {c: plain(values[c]) for c in self.varied}
        return Case(index=index, seed=case_seed, config=config, columns=columns)

    def cases(self, start: int = 0) -> Iterator[Case]:
        """Every case from ``start`` on, drawn lazily (memory flat in the count)."""
        for i in range(start, self.n_cases):
            yield self.case(i)


def _tables(raw: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``[base]`` and ``[vary]``, their keys checked against RunConfig's fields."""
    fields = config_fields()
    tables: dict[str, dict[str, Any]] = {}
    for table in ("base", "vary"):
        value = raw.get(table, {})
        if not isinstance(value, dict):
            raise ConfigError(f"spec {table} = {value!r}: expected a table [{table}]")
        for key, entry in value.items():
            if key == "seed":
                raise ConfigError(
                    f"spec {table}.seed: each case's seed is derived from the top-level "
                    "seed; set `seed = N` at the top instead"
                )
            is_mixture = table == "vary" and isinstance(entry, dict) and "mixture" in entry
            if is_mixture and key in fields:
                raise ConfigError(
                    f"spec vary.{key}: a mixture's key names its column, not a RunConfig "
                    "field: call it e.g. `motion` and draw the fields inside its components"
                )
            if is_mixture and not _COLUMN.match(key):
                raise ConfigError(
                    f"spec vary.{key}: expected a mixture name of letters, digits and _"
                )
            if not is_mixture and key not in fields:
                known = ", ".join(f for f in fields if f != "seed")
                raise ConfigError(
                    f"spec {table}.{key}: unknown RunConfig field (expected one of {known})"
                )
        tables[table] = value
    for key in tables["vary"]:
        if key in tables["base"]:
            raise ConfigError(f"spec vary.{key}: also set in [base]; keep it in one of them")
    return tables


def _varied(tables: dict[str, dict[str, Any]]) -> tuple[Distribution, ...]:
    names = set(config_fields()) - {"seed"}
    vary = tuple(parse_distribution(k, v, fields=names) for k, v in tables["vary"].items())
    seen: dict[str, str] = {}
    for d in vary:
        for field in d.config_fields:
            where = f"vary.{d.field}" if d.kind == "mixture" else "[vary]"
            if field in tables["base"]:
                raise ConfigError(f"spec {where}: draws {field}, also set in [base]")
            if field in seen:
                raise ConfigError(
                    f"spec vary.{d.field}: draws {field}, also drawn by vary.{seen[field]}"
                )
            seen[field] = d.field
    return vary


def parse_spec(text: str, source: str = "spec") -> SweepSpec:
    """Parse and check a spec's TOML text; raises ConfigError naming the bad key."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    unknown = [k for k in raw if k not in SPEC_KEYS]
    if unknown:
        raise ConfigError(
            f"spec {unknown[0]}: unknown key (expected {', '.join(SPEC_KEYS)}; "
            "RunConfig fields go under [base] or [vary])"
        )
    name = raw.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(
            f"spec name = {name!r}: expected a name of letters, digits, '.', '_' or '-'"
        )
    cases = raw.get("cases", 1)
    if not isinstance(cases, int) or isinstance(cases, bool) or not 1 <= cases <= MAX_CASES:
        raise ConfigError(f"spec cases = {cases!r}: expected an integer in [1, {MAX_CASES}]")
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"spec seed = {seed!r}: expected a non-negative integer")
    tables = _tables(raw)
    vary = _varied(tables)
    canonical = json.dumps(raw, sort_keys=True, separators=(",", ":"))
    spec = SweepSpec(
        name=name,
        draws=cases,
        seed=seed,
        base={k: frozen(v) for k, v in tables["base"].items()},
        vary=vary,
        text=text,
        sha256=hashlib.sha256(canonical.encode()).hexdigest(),
    )
    if spec.n_cases > MAX_CASES:
        raise ConfigError(
            f"spec cases = {cases} times {spec.combinations} grid combinations: "
            f"expected at most {MAX_CASES} cases"
        )
    check_spec_values(spec.base, spec.vary)
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a spec file (see :func:`parse_spec`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"spec {str(p)!r}: cannot be read: {exc}") from None
    return parse_spec(text, source=f"spec {str(p)!r}")
