"""The stated uncertainty set: the plants the robust governor keeps its limits for.

A user states it as :class:`UncertaintySet` (``RunConfig(robust=...)``, ``refgov run
--robust``): every link's mass and inertia (and joint armature) times a factor in [lo, hi],
a point payload at the tool tip in [lo, hi] kg, and Gaussian noise of a standard deviation
on the state the governor measures. It is a configuration value: what the governor does
with it is :mod:`refgov.governor.robust`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from refgov.errors import ConfigError

__all__ = ["KEYS", "UncertaintySet"]

KEYS = {"inertia": "inertia", "payload": "payload_kg", "noise_q": "noise_q_rad"}
KEYS["noise_qd"] = "noise_qd_rad_s"


def _pair(key: str, text: str) -> tuple[float, float]:
    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(f"robust {key}={text!r}: expected LO:HI (numbers)") from None
    if len(values) == 1:
        values = values * 2
    if len(values) != 2:
        raise ConfigError(f"robust {key}={text!r}: expected LO:HI")
    return values[0], values[1]


@dataclass(frozen=True)
class UncertaintySet:
    """The plants the robust governor keeps its limits for.

    Attributes:
        inertia: (lo, hi) factor on every link's mass and inertia and joint armature.
        payload_kg: (lo, hi) point mass at the tool tip, kg.
        noise_q_rad, noise_qd_rad_s: standard deviations of the noise on the state the
            governor measures.
    """

    inertia: tuple[float, float] = (1.0, 1.0)
    payload_kg: tuple[float, float] = (0.0, 0.0)
    noise_q_rad: float = 0.0
    noise_qd_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name, lowest in (("inertia", None), ("payload_kg", 0.0)):
            value = getattr(self, name)
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(f"robust {name}={value!r}: expected (lo, hi)") from None
            label = "inertia" if name == "inertia" else "payload"
            if not (np.isfinite(lo) and np.isfinite(hi)):
                raise ConfigError(f"robust {label}={lo:g}:{hi:g}: expected finite numbers")
            if lo > hi:
                raise ConfigError(f"robust {label}={lo:g}:{hi:g}: expected LO <= HI")
            if lowest is None and lo <= 0:
                raise ConfigError(f"robust inertia={lo:g}:{hi:g}: expected a positive factor")
            if lowest is not None and lo < lowest:
                raise ConfigError(f"robust payload={lo:g}:{hi:g}: expected a mass >= 0 kg")
            object.__setattr__(self, name, (lo, hi))
        for name in ("noise_q_rad", "noise_qd_rad_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
                key = "noise_q" if name == "noise_q_rad" else "noise_qd"
                raise ConfigError(f"robust {key}={value!r}: expected a standard deviation >= 0")
            object.__setattr__(self, name, float(value))

    @classmethod
    def parse(cls, text: str) -> UncertaintySet:
        """``inertia=LO:HI,payload=LO:HI,noise_q=RAD,noise_qd=RAD_S`` (any subset)."""
        fields: dict[str, Any] = {}
        for item in (part.strip() for part in text.split(",")):
            if not item:
                continue
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or key not in KEYS:
                raise ConfigError(
                    f"robust {item!r}: expected KEY=VALUE with KEY one of {', '.join(KEYS)}"
                )
            if KEYS[key] in fields:
                raise ConfigError(f"robust {item!r}: {key} given twice in {text!r}")
            if key in ("inertia", "payload"):
                fields[KEYS[key]] = _pair(key, value.strip())
            else:
                try:
                    fields[KEYS[key]] = float(value)
                except ValueError:
                    raise ConfigError(f"robust {key}={value!r}: expected a number") from None
        if not fields:
            raise ConfigError(f"robust {text!r}: expected at least one KEY=VALUE")
        return cls(**fields)

    @classmethod
    def coerce(cls, value: Any) -> UncertaintySet | None:
        """None, an UncertaintySet, its text (:meth:`parse`) or a dict of its fields
        (or of the text's keys)."""
        if value is None or isinstance(value, UncertaintySet):
            return value
        if isinstance(value, str):
            return cls.parse(value)
        if isinstance(value, dict):
            given: dict[str, Any] = value
            fields = {KEYS.get(k, k): v for k, v in given.items()}
            unknown = sorted(set(fields) - {f for f in cls.__dataclass_fields__})
            if unknown:
                raise ConfigError(
                    f"robust {unknown[0]!r}: expected one of {', '.join(KEYS.values())}"
                )
            return cls(**fields)
        raise ConfigError(f"robust {value!r}: expected KEY=VALUE text or a dict")

    def vertices(self) -> list[tuple[float, float]]:
        """(inertia factor, payload kg) of every corner of the set, nominal (1, 0) left
        out (the nominal model is always predicted)."""
        corners = itertools.product(sorted(set(self.inertia)), sorted(set(self.payload_kg)))
        return [c for c in corners if c != (1.0, 0.0)]

    def to_dict(self) -> dict[str, Any]:
        return {
            "inertia": list(self.inertia),
            "payload_kg": list(self.payload_kg),
            "noise_q_rad": self.noise_q_rad,
            "noise_qd_rad_s": self.noise_qd_rad_s,
        }

    def text(self) -> str:
        """The ``--robust`` text of this set."""
        return (
            f"inertia={self.inertia[0]:g}:{self.inertia[1]:g},"
            f"payload={self.payload_kg[0]:g}:{self.payload_kg[1]:g},"
            f"noise_q={self.noise_q_rad:g},noise_qd={self.noise_qd_rad_s:g}"
        )
