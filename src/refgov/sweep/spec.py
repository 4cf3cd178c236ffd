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

Case ``i`` is draw ``d = i // G`` with grid combination ``g = i % G`` (``G`` the number of
grid combinations, last grid key fastest). Draw ``d`` takes its values and its seed from
``numpy.random.SeedSequence(seed, spawn_key=(d,))`` alone, so the same spec gives the
same cases in any order, on any machine, and cases that differ only in a grid value share
their draws and their measurement noise (paired comparisons). Without a grid, ``d = i``.

Field names and their checks come from :class:`refgov.simulation.RunConfig` itself
(``dataclasses.fields``): a field added there can be swept without a change here.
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

from refgov.errors import ConfigError, RefgovError

KINDS = ("uniform", "normal", "choice", "grid")
SPEC_KEYS = ("name", "cases", "seed", "base", "vary")
MAX_CASES = 100_000_000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def config_fields() -> dict[str, dataclasses.Field[Any]]:
    """RunConfig's fields by name (read at call time, so new fields are sweepable)."""
    from refgov.simulation import RunConfig

    return {f.name: f for f in dataclasses.fields(RunConfig)}


def _frozen(value: Any) -> Any:
    """TOML lists as tuples (RunConfig is frozen; its vectors are tuples)."""
    if isinstance(value, list):
        return tuple(_frozen(v) for v in value)
    if isinstance(value, dict):
        return {k: _frozen(v) for k, v in value.items()}
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _shape(value: Any) -> Any:
    """A value's type signature (ints and floats alike), to keep a column one type."""
    if _is_number(value):
        return "number"
    if isinstance(value, list | tuple):
        return ("list", tuple(_shape(v) for v in value))
    if isinstance(value, dict):
        return ("table", tuple(sorted((k, _shape(v)) for k, v in value.items())))
    return type(value).__name__


@dataclass(frozen=True)
class Distribution:
    """How one field is drawn: ``kind`` in :data:`KINDS` and its parameters.

    ``uniform`` and ``normal`` hold two arrays (low/high or mean/std), scalars or one
    entry per joint (``per_joint``); ``choice`` and ``grid`` hold the list of values.
    """

    field: str
    kind: str
    a: np.ndarray | None = None
    b: np.ndarray | None = None
    per_joint: bool = False
    values: tuple[Any, ...] = ()

    def draw(self, rng: np.random.Generator) -> Any:
        """One random value (not for ``grid``)."""
        if self.kind == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        assert self.a is not None and self.b is not None  # set for uniform / normal
        x = rng.uniform(self.a, self.b) if self.kind == "uniform" else rng.normal(self.a, self.b)
        return tuple(float(v) for v in x) if self.per_joint else float(x)

    def representatives(self) -> list[Any]:
        """Values that stand for the whole support when the spec is checked."""
        if self.kind in ("choice", "grid"):
            return list(self.values)
        assert self.a is not None and self.b is not None
        ends = [self.a, self.b] if self.kind == "uniform" else [self.a]
        return [tuple(float(v) for v in e) if self.per_joint else float(e) for e in ends]


def _pair(key: str, kind: str, raw: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    what = "[low, high]" if kind == "uniform" else "[mean, std]"
    example = "[[low1, low2], [high1, high2]]" if kind == "uniform" else "[[m1, m2], [s1, s2]]"
    if not isinstance(raw, list) or len(raw) != 2:
        raise ConfigError(
            f"spec vary.{key}: {kind} = {raw!r}: expected {what}, or {example} per joint"
        )
    first, second = raw
    if _is_number(first) and _is_number(second):
        a, b, per_joint = np.array([first], float), np.array([second], float), False
    elif (
        isinstance(first, list)
        and isinstance(second, list)
        and len(first) == len(second) > 0
        and all(_is_number(v) for v in (*first, *second))
    ):
        a, b, per_joint = np.array(first, float), np.array(second, float), True
    else:
        raise ConfigError(
            f"spec vary.{key}: {kind} = {raw!r}: expected {what}, or {example} per joint "
            "(two lists of numbers of the same length)"
        )
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ConfigError(f"spec vary.{key}: {kind} = {raw!r}: expected finite numbers")
    if kind == "uniform" and np.any(a > b):
        raise ConfigError(f"spec vary.{key}: uniform = {raw!r}: low > high")
    if kind == "normal" and np.any(b < 0):
        raise ConfigError(f"spec vary.{key}: normal = {raw!r}: std < 0")
    return (a, b, True) if per_joint else (a[0], b[0], False)


def parse_distribution(key: str, raw: Any) -> Distribution:
    """``{ uniform = [...] }`` and the like, checked; errors name ``vary.KEY``."""
    if not isinstance(raw, dict) or len(raw) != 1 or next(iter(raw)) not in KINDS:
        raise ConfigError(
            f"spec vary.{key} = {raw!r}: expected a table with one of {', '.join(KINDS)}, "
            "e.g. { uniform = [0.7, 1.3] }"
        )
    kind, params = next(iter(raw.items()))
    if kind in ("uniform", "normal"):
        a, b, per_joint = _pair(key, kind, params)
        return Distribution(key, kind, a=a, b=b, per_joint=per_joint)
    if not isinstance(params, list) or not params:
        raise ConfigError(f"spec vary.{key}: {kind} = {params!r}: expected a non-empty list")
    shapes = {_shape(v) for v in params}
    if len(shapes) > 1:
        raise ConfigError(
            f"spec vary.{key}: {kind} = {params!r}: expected values of one type and shape"
        )
    return Distribution(key, kind, values=tuple(_frozen(v) for v in params))


@dataclass(frozen=True)
class Case:
    """One case: its index, its seed and the RunConfig keyword arguments."""

    index: int
    seed: int
    config: dict[str, Any]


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
        """The varied field names, in spec order (the table's columns)."""
        return tuple(d.field for d in self.vary)

    def case(self, index: int) -> Case:
        """Case ``index``: a pure function of the spec and the index."""
        if not 0 <= index < self.n_cases:
            raise ConfigError(f"case {index}: expected an index in [0, {self.n_cases})")
        draw, combo = divmod(index, self.combinations)
        seq = np.random.SeedSequence(self.seed, spawn_key=(draw,))
        case_seed = int(seq.generate_state(1, np.uint32)[0])
        rng = np.random.default_rng(seq.spawn(1)[0])
        drawn = {d.field: d.draw(rng) for d in self.random}
        grid: dict[str, Any] = {}
        for d in reversed(self.grids):  # the last grid key varies fastest
            combo, k = divmod(combo, len(d.values))
            grid[d.field] = d.values[k]
        values = {**drawn, **grid}
        config = {**self.base, **{f: values[f] for f in self.varied}, "seed": case_seed}
        return Case(index=index, seed=case_seed, config=config)

    def cases(self, start: int = 0) -> Iterator[Case]:
        """Every case from ``start`` on, drawn lazily (memory flat in the count)."""
        for i in range(start, self.n_cases):
            yield self.case(i)


def _check_configs(spec: SweepSpec) -> None:
    """Build and validate a RunConfig for every representative value, before any run.

    Every varied field at its first representative, then each field through all of its
    representatives (uniform: both ends; normal: the mean; choice and grid: every value)
    with the others at their first. A failure names the key that causes it.
    """
    from refgov.arm import load_arm
    from refgov.simulation import RunConfig, validate

    arms: dict[Any, Any] = {}

    def check(kwargs: dict[str, Any]) -> None:
        try:
            config = RunConfig(**kwargs)
        except RefgovError:
            raise
        except (TypeError, ValueError) as exc:  # e.g. a string where RunConfig wants a number
            raise ConfigError(f"RunConfig rejects it: {exc}") from None
        if config.model not in arms:
            arms[config.model] = load_arm(config.model)
        validate(config, arms[config.model])

    try:
        RunConfig(**spec.base)
    except (TypeError, ValueError) as exc:  # RefgovError's ConfigError is a ValueError
        raise ConfigError(f"spec [base]: {exc}") from None
    first = {d.field: d.representatives()[0] for d in spec.vary}
    try:
        check({**spec.base, **first})
    except RefgovError as exc:
        culprit = "[base]"
        for d in spec.vary:
            others = {k: v for k, v in first.items() if k != d.field}
            try:
                check({**spec.base, **others})
            except RefgovError:
                continue
            culprit = f"vary.{d.field} = {_show(first[d.field])}"
            break
        raise ConfigError(f"spec {culprit}: {exc}") from None
    for d in spec.vary:
        for value in d.representatives()[1:]:
            try:
                check({**spec.base, **first, d.field: value})
            except RefgovError as exc:
                raise ConfigError(f"spec vary.{d.field} = {_show(value)}: {exc}") from None


def _show(value: Any) -> str:
    return json.dumps(value) if not isinstance(value, str) else repr(value)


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
    fields = config_fields()
    tables: dict[str, dict[str, Any]] = {}
    for table in ("base", "vary"):
        value = raw.get(table, {})
        if not isinstance(value, dict):
            raise ConfigError(f"spec {table} = {value!r}: expected a table [{table}]")
        for key in value:
            if key == "seed":
                raise ConfigError(
                    f"spec {table}.seed: each case's seed is derived from the top-level "
                    "seed; set `seed = N` at the top instead"
                )
            if key not in fields:
                known = ", ".join(f for f in fields if f != "seed")
                raise ConfigError(
                    f"spec {table}.{key}: unknown RunConfig field (expected one of {known})"
                )
        tables[table] = value
    for key in tables["vary"]:
        if key in tables["base"]:
            raise ConfigError(f"spec vary.{key}: also set in [base]; keep it in one of them")
    vary = tuple(parse_distribution(k, v) for k, v in tables["vary"].items())
    canonical = json.dumps(raw, sort_keys=True, separators=(",", ":"))
    spec = SweepSpec(
        name=name,
        draws=cases,
        seed=seed,
        base={k: _frozen(v) for k, v in tables["base"].items()},
        vary=vary,
        text=text,
        sha256=hashlib.sha256(canonical.encode()).hexdigest(),
    )
    if spec.n_cases > MAX_CASES:
        raise ConfigError(
            f"spec cases = {cases} times {spec.combinations} grid combinations: "
            f"expected at most {MAX_CASES} cases"
        )
    _check_configs(spec)
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a spec file (see :func:`parse_spec`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"spec {str(p)!r}: cannot be read: {exc}") from None
    return parse_spec(text, source=f"spec {str(p)!r}")
