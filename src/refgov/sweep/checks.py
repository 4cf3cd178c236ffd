"""A spec's values checked against RunConfig before anything runs.

Each value's type against the field's annotation in :class:`refgov.simulation.RunConfig`
(read with ``typing.get_type_hints``, so a new field is checked without a change here),
then a ``RunConfig`` built and validated against its arm at representative values of
every key. Every failure is a :class:`refgov.errors.ConfigError` of one line that names
the spec key (``base.duration_s``, ``vary.initial_rad``, ``vary.motion[swing].target_rad``).
"""

from __future__ import annotations

import json
import types
import typing
from collections.abc import Sequence
from typing import Any

from refgov.errors import ConfigError, RefgovError
from refgov.sweep.draws import Distribution, is_number


def field_types() -> dict[str, Any]:
    """RunConfig's annotations by field name (resolved)."""
    from refgov.simulation import RunConfig

    return typing.get_type_hints(RunConfig)


def show(value: Any) -> str:
    """A value as the spec writes it (strings quoted)."""
    if isinstance(value, str):
        return repr(value)
    try:
        return json.dumps(value)
    except TypeError:
        return repr(value)


def _union_args(hint: Any) -> tuple[Any, ...] | None:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint)
    return None


def matches(value: Any, hint: Any) -> bool:
    """Whether ``value`` (a TOML value, lists as tuples) fits the annotation ``hint``.

    Unknown annotations accept anything (RunConfig itself judges those values).
    """
    if hint is Any:
        return True
    args = _union_args(hint)
    if args is not None:
        return any(matches(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return is_number(value)
    if hint is str:
        return isinstance(value, str)
    origin, inner = typing.get_origin(hint), typing.get_args(hint)
    if origin in (tuple, list):
        if not isinstance(value, tuple | list):
            return False
        if origin is list or (len(inner) == 2 and inner[1] is Ellipsis):
            item = inner[0] if inner else Any
            return all(matches(v, item) for v in value)
        return len(inner) == len(value) and all(
            matches(v, h) for v, h in zip(value, inner, strict=True)
        )
    if origin is dict or hint is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value)
    return True


def describe(hint: Any) -> str:
    """What an annotation asks for, in words (``a number``, ``a list of numbers``...)."""
    args = _union_args(hint)
    if args is not None:
        return " or ".join(describe(a) for a in args if a is not type(None))
    if hint is int:
        return "an integer"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    if hint is bool:
        return "true or false"
    origin, inner = typing.get_origin(hint), typing.get_args(hint)
    if origin in (tuple, list):
        item = describe(inner[0]) if inner else "value"
        return "a list of " + item.removeprefix("an ").removeprefix("a ") + "s"
    if origin is dict or hint is dict:
        return "a table"
    return str(hint)


def check_type(where: str, field: str, value: Any, hints: dict[str, Any]) -> None:
    """Refuse a value whose type does not fit RunConfig's ``field``; ``where`` is the key."""
    hint = hints.get(field, Any)
    if not matches(value, hint):
        raise ConfigError(f"spec {where} = {show(value)}: expected {describe(hint)} for {field}")


def _arm_checker() -> Any:
    """``check(kwargs)``: build a RunConfig and validate it against its arm (arms cached)."""
    from refgov.arm import load_arm
    from refgov.simulation import RunConfig, validate

    arms: dict[Any, Any] = {}

    def check(kwargs: dict[str, Any]) -> None:
        try:
            config = RunConfig(**kwargs)
        except RefgovError:
            raise
        except (TypeError, ValueError) as exc:  # a value RunConfig cannot take
            raise ConfigError(f"RunConfig rejects it: {exc}") from None
        if config.model not in arms:
            arms[config.model] = load_arm(config.model)
        validate(config, arms[config.model])

    return check


def _check_base(base: dict[str, Any]) -> None:
    """RunConfig of ``[base]`` alone; a failure names the key that causes it."""
    from refgov.simulation import RunConfig

    def builds(kwargs: dict[str, Any]) -> Exception | None:
        try:
            RunConfig(**kwargs)
        except (TypeError, ValueError) as exc:  # ConfigError is a ValueError
            return exc
        return None

    error = builds(base)
    if error is None:
        return
    for key in base:
        if builds({k: v for k, v in base.items() if k != key}) is None:
            raise ConfigError(f"spec base.{key} = {show(base[key])}: {error}") from None
    raise ConfigError(f"spec [base]: {error}") from None


def check_spec_values(base: dict[str, Any], vary: Sequence[Distribution]) -> None:
    """Types, then a RunConfig validated against its arm at every representative value
    of a spec's ``[base]`` and ``[vary]``.

    Every key at its first assignment together, then each key through all of its
    assignments (uniform: both ends; normal: the mean; choice and grid: every value; a
    mixture: each component) with the others at their first.
    """
    hints = field_types()
    for key, value in base.items():
        check_type(f"base.{key}", key, value, hints)
    options = {d.field: d.assignments() for d in vary}
    for where_values in options.values():
        for where, values in where_values:
            for field, value in values.items():
                # a mixture's component: vary.KEY[NAME].FIELD
                label = f"{where.split(']')[0]}].{field}" if "[" in where else where
                check_type(label, field, value, hints)
    _check_base(base)
    check = _arm_checker()
    first = {key: opts[0][1] for key, opts in options.items()}

    def merged(values: dict[str, dict[str, Any]]) -> dict[str, Any]:
        out = dict(base)
        for v in values.values():
            out.update(v)
        return out

    try:
        check(merged(first))
    except RefgovError as exc:
        culprit = "[base]"
        for key, opts in options.items():
            try:
                check(merged({k: v for k, v in first.items() if k != key}))
            except RefgovError:
                continue
            where, values = opts[0]
            culprit = f"{where} = {show(_one(values))}"
            break
        raise ConfigError(f"spec {culprit}: {exc}") from None
    for key, opts in options.items():
        for where, values in opts[1:]:
            try:
                check(merged({**first, key: values}))
            except RefgovError as exc:
                raise ConfigError(f"spec {where} = {show(_one(values))}: {exc}") from None


def _one(values: dict[str, Any]) -> Any:
    """A single field's value as itself; several (a mixture component) as a table."""
    return next(iter(values.values())) if len(values) == 1 else values
