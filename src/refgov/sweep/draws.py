"""How a spec's ``[vary]`` keys are drawn: the draw kinds and their parsing.

``KEY = { KIND = PARAMS }`` with KIND one of :data:`KINDS`:

* ``uniform = [low, high]`` or ``[[low1, low2, ...], [high1, high2, ...]]`` (per joint);
* ``normal = [mean, std]`` (scalars or per joint, as uniform);
* ``choice = [v1, v2, ...]``: one value at random;
* ``grid = [v1, v2, ...]``: every value (the cases are the draws times the grid);
* ``mixture = [{ name = "...", weight = W, FIELD = { KIND = ... }, ... }, ...]``: one
  component at random, with probability weight / (sum of weights), whose fields are then
  drawn (uniform, normal or choice). Every component draws the same fields. KEY is not a
  RunConfig field but a column of the table that holds the component's ``name`` (default
  its number, from 1); the fields are columns of their own. A mixture draws quantities
  that go together, e.g. an elbow swing's start on one side of the range and its target
  on the other (``tools/studies/battery.toml``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from refgov.errors import ConfigError

KINDS = ("uniform", "normal", "choice", "grid", "mixture")
COMPONENT_KEYS = ("name", "weight")
"""Keys of a mixture component that are not RunConfig fields."""

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._ +-]*$")


def frozen(value: Any) -> Any:
    """TOML lists as tuples (RunConfig is frozen; its vectors are tuples)."""
    if isinstance(value, list):
        return tuple(frozen(v) for v in value)
    if isinstance(value, dict):
        return {k: frozen(v) for k, v in value.items()}
    return value


def is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _shape(value: Any) -> Any:
    """A value's type signature (ints and floats alike), to keep a column one type."""
    if is_number(value):
        return "number"
    if isinstance(value, list | tuple):
        return ("list", tuple(_shape(v) for v in value))
    if isinstance(value, dict):
        return ("table", tuple(sorted((k, _shape(v)) for k, v in value.items())))
    return type(value).__name__


@dataclass(frozen=True)
class Component:
    """One component of a mixture: its name, its weight and its fields' draws."""

    name: str
    weight: float
    fields: tuple[Distribution, ...]


@dataclass(frozen=True)
class Distribution:
    """How one ``[vary]`` key is drawn: ``kind`` in :data:`KINDS` and its parameters.

    ``uniform`` and ``normal`` hold two arrays (low/high or mean/std), scalars or one
    entry per joint (``per_joint``); ``choice`` and ``grid`` hold the list of values;
    ``mixture`` holds its components (``field`` is then the column of the component's
    name, not a RunConfig field).
    """

    field: str
    kind: str
    a: np.ndarray | None = None
    b: np.ndarray | None = None
    per_joint: bool = False
    values: tuple[Any, ...] = ()
    components: tuple[Component, ...] = ()

    @property
    def columns(self) -> tuple[str, ...]:
        """The table columns this key fills: its field, and a mixture's fields."""
        if self.kind != "mixture":
            return (self.field,)
        return (self.field, *(d.field for d in self.components[0].fields))

    @property
    def config_fields(self) -> tuple[str, ...]:
        """The RunConfig fields this key sets."""
        return self.columns[1:] if self.kind == "mixture" else (self.field,)

    def draw(self, rng: np.random.Generator) -> Any:
        """One random value of a uniform, normal or choice (not for grid or mixture)."""
        if self.kind == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        if self.a is None or self.b is None or self.kind not in ("uniform", "normal"):
            raise ConfigError(f"vary.{self.field}: a {self.kind} has no single draw")
        x = rng.uniform(self.a, self.b) if self.kind == "uniform" else rng.normal(self.a, self.b)
        return tuple(float(v) for v in x) if self.per_joint else float(x)

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        """One random draw as ``{column: value}`` (a mixture: its name and its fields)."""
        if self.kind != "mixture":
            return {self.field: self.draw(rng)}
        weights = np.array([c.weight for c in self.components])
        cumulative = np.cumsum(weights)
        k = int(np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right"))
        component = self.components[min(k, len(self.components) - 1)]
        out: dict[str, Any] = {self.field: component.name}
        for d in component.fields:
            out[d.field] = d.draw(rng)
        return out

    def representatives(self) -> list[Any]:
        """Values that stand for the whole support when the spec is checked (not for a
        mixture: see :meth:`assignments`)."""
        if self.kind in ("choice", "grid"):
            return list(self.values)
        if self.a is None or self.b is None:
            return []
        ends = [self.a, self.b] if self.kind == "uniform" else [self.a]
        return [tuple(float(v) for v in e) if self.per_joint else float(e) for e in ends]

    def assignments(self) -> list[tuple[str, dict[str, Any]]]:
        """``(where, {field: value})`` pairs that stand for the whole support: the first
        is the key's first representative; ``where`` names the key for a message.

        A mixture: each component's fields at their first representatives, then each of
        its fields through its other representatives with the others at their first.
        """
        if self.kind != "mixture":
            return [(f"vary.{self.field}", {self.field: v}) for v in self.representatives()]
        out = []
        for c in self.components:
            where = f"vary.{self.field}[{c.name}]"
            first = {d.field: d.representatives()[0] for d in c.fields}
            out.append((where, first))
            for d in c.fields:
                for value in d.representatives()[1:]:
                    out.append((f"{where}.{d.field}", {**first, d.field: value}))
        return out


def _pair(key: str, kind: str, raw: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    what = "[low, high]" if kind == "uniform" else "[mean, std]"
    example = "[[low1, low2], [high1, high2]]" if kind == "uniform" else "[[m1, m2], [s1, s2]]"
    if not isinstance(raw, list) or len(raw) != 2:
        raise ConfigError(
            f"spec vary.{key}: {kind} = {raw!r}: expected {what}, or {example} per joint"
        )
    first, second = raw
    if is_number(first) and is_number(second):
        a, b, per_joint = np.array([first], float), np.array([second], float), False
    elif (
        isinstance(first, list)
        and isinstance(second, list)
        and len(first) == len(second) > 0
        and all(is_number(v) for v in (*first, *second))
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


def _component(key: str, k: int, raw: Any, fields: set[str]) -> Component:
    where = f"spec vary.{key}: mixture component {k + 1}"
    if not isinstance(raw, dict):
        raise ConfigError(f"{where} = {raw!r}: expected a table {{ name = ..., FIELD = ... }}")
    name = raw.get("name", str(k + 1))
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"{where}: name = {name!r}: expected a name of letters and digits")
    weight = raw.get("weight", 1.0)
    if not (is_number(weight) and np.isfinite(weight) and weight > 0):
        raise ConfigError(f"{where} ({name}): weight = {weight!r}: expected a positive number")
    draws = []
    for field, spec in raw.items():
        if field in COMPONENT_KEYS:
            continue
        if field not in fields:
            raise ConfigError(
                f"spec vary.{key}[{name}].{field}: unknown RunConfig field (a component "
                "holds name, weight and RunConfig fields)"
            )
        d = parse_distribution(f"{key}[{name}].{field}", spec, inner=True)
        draws.append(Distribution(field, d.kind, d.a, d.b, d.per_joint, d.values))
    if not draws:
        raise ConfigError(f"{where} ({name}): expected at least one RunConfig field to draw")
    return Component(name, float(weight), tuple(draws))


def _mixture(key: str, params: Any, fields: set[str]) -> Distribution:
    if not isinstance(params, list) or not params:
        raise ConfigError(
            f"spec vary.{key}: mixture = {params!r}: expected a non-empty list of components"
        )
    components = tuple(_component(key, k, c, fields) for k, c in enumerate(params))
    names = [c.name for c in components]
    if len(set(names)) != len(names):
        raise ConfigError(f"spec vary.{key}: mixture names {names}: expected distinct names")
    first = [d.field for d in components[0].fields]
    ordered = []
    for c in components:
        if sorted(d.field for d in c.fields) != sorted(first):
            raise ConfigError(
                f"spec vary.{key}[{c.name}]: draws {sorted(d.field for d in c.fields)}: "
                f"expected the fields of every component alike ({sorted(first)})"
            )
        by_field = {d.field: d for d in c.fields}  # one column order for every component
        ordered.append(Component(c.name, c.weight, tuple(by_field[f] for f in first)))
    for k, field in enumerate(first):  # one column type: the same shape in every component
        shapes = {_shape(v) for c in ordered for v in c.fields[k].representatives()}
        if len(shapes) > 1:
            raise ConfigError(
                f"spec vary.{key}: its components draw {field} of different types or "
                "shapes: expected one (e.g. two angles in each)"
            )
    return Distribution(key, "mixture", components=tuple(ordered))


def parse_distribution(
    key: str, raw: Any, *, inner: bool = False, fields: set[str] | None = None
) -> Distribution:
    """``{ uniform = [...] }`` and the like, checked; errors name ``vary.KEY``.

    ``inner``: a mixture component's field (uniform, normal or choice only); ``fields``:
    the RunConfig field names a mixture's components may draw.
    """
    kinds = ("uniform", "normal", "choice") if inner else KINDS
    if not isinstance(raw, dict) or len(raw) != 1 or next(iter(raw)) not in kinds:
        raise ConfigError(
            f"spec vary.{key} = {raw!r}: expected a table with one of {', '.join(kinds)}, "
            "e.g. { uniform = [0.7, 1.3] }"
        )
    kind, params = next(iter(raw.items()))
    if kind == "mixture":
        return _mixture(key, params, fields or set())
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
    return Distribution(key, kind, values=tuple(frozen(v) for v in params))
