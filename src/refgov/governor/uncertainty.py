"""The stated uncertainty set, and what the robust governor predicts for it.

A user states the set of plants the governor must keep its limits for
(:class:`UncertaintySet`, ``RunConfig(robust=...)``, ``refgov run --robust``): every
link's mass and inertia (and joint armature) times a factor in [lo, hi], a point payload
at the tool tip in [lo, hi] kg, and Gaussian noise of a standard deviation on the state
the governor measures.

The robust governor is multi-model (scenario) MPC-NSL: the nominal model's prediction
drives the cost; the joint and torque rows are imposed on the nominal model *and* on
every vertex of the set (each corner of inertia x payload: that plant under the nominal
PD law, linearised about the measured state, with the nominal's nonlinear corrections of
the torque map). :class:`MultiPrediction` stacks their outputs as channels, so the
working set and the screening treat them as one prediction. The noise is covered by
tightening every row by ``SIGMAS`` standard deviations of its effect on the prediction's
first state.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from refgov.errors import ConfigError
from refgov.governor.prediction import Prediction

SIGMAS = 3.0
"""Standard deviations of the measurement noise the rows are tightened by."""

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
            fields = {KEYS.get(k, k): v for k, v in value.items()}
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


class MultiPrediction:
    """The nominal prediction and the vertices' as one set of output channels, for the
    working set and the screening (:class:`refgov.governor.refinement.Refiner`).

    Channels: model s (0 nominal, then the vertices) owns [2n s, 2n (s + 1)). The plan's
    augmented states are stacked the same way (:meth:`augmented`): the nominal's first,
    so that code reading the nominal's rows of ``xa`` reads them unchanged.
    """

    def __init__(self, models: list[Prediction]) -> None:
        self.models = models
        nominal = models[0]
        self.n = nominal.n
        self.horizon = nominal.horizon
        self.control_horizon = nominal.control_horizon
        self.substeps = nominal.substeps
        self.nz = nominal.nz
        self._k = nominal.XA0.shape[0]

    @property
    def version(self) -> tuple[int, ...]:
        return tuple(p.version for p in self.models)

    def split(self, xa: np.ndarray) -> list[np.ndarray]:
        k = self._k
        return [xa[s * k : (s + 1) * k] for s in range(len(self.models))]

    def augmented(self, z: np.ndarray) -> np.ndarray:
        return np.concatenate([p.augmented(z) for p in self.models])

    def outputs_by_step(self, z: np.ndarray, xa: np.ndarray | None = None) -> np.ndarray:
        xa = self.augmented(z) if xa is None else xa
        return np.concatenate(
            [
                p.outputs_by_step(z, part)
                for p, part in zip(self.models, self.split(xa), strict=True)
            ],
            axis=1,
        )

    def rows(self, i: np.ndarray, j: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ny = 2 * self.n
        owner = y // ny
        g = np.empty(len(y))
        G = np.empty((len(y), self.nz))
        for s in np.unique(owner).tolist():
            mask = owner == s
            g[mask], G[mask] = self.models[s].rows(i[mask], j[mask], y[mask] - s * ny)
        return g, G


ESTIMATE_GAIN = 0.5
"""Weight of each new fit in the running estimate of where the plant is in the set."""

ESTIMATE_PRIOR = 1.0
"""The fit's pull toward the nominal, in units of its noise floor. The nominal is about the
mean of the vertices, so without the pull the fit wanders to a corner on a nominal
plant, and a much stronger pull keeps a light plant's weight near the nominal (see
M-058)."""

ESTIMATE_FIT = 0.25
"""A fit counts only if it explains the measured state to this fraction of how far apart
the models' predictions are: near rest every model misses by about the stiction, and the
best "fit" is then any corner (see M-058)."""

ESTIMATE_APART = 0.01
"""... and only where the models' predictions lie this far apart, rad (velocities times
Ts): above the size of the stiction every model misses at rest, below their spread
during a move (see M-058)."""

ESTIMATE_MOVING_RAD_S = 0.05
"""Joints slower than this at the sample, rad/s, are left out of the fit: Coulomb friction
holds them still, which no model predicts (their friction is the smoothed law), and the
fit would blame the inertia (see M-058)."""


@dataclass
class PlantEstimate:
    """Where in the set the plant is, from the measured motion: it decides which
    vertices keep their rows (:meth:`refgov.governor.robust.RobustModels.update_members`).

    Each step every model (nominal and vertices) predicted the state one sample on; the
    measured state is fitted as a convex combination of those predictions (non-negative
    least squares, weights summing to one, the nominal's weight pulled toward one by the
    noise floor's size) on the joints that move, where the models lie apart by more
    than the noise and the stiction (ESTIMATE_APART); when the fit explains the
    measurement (its residual under ESTIMATE_FIT of the models' spread) the running
    weights move halfway to it.

    Attributes:
        weights: (S,) current weights of the models (nominal first), summing to one.
        fits: how many steps moved the estimate.
    """

    weights: np.ndarray
    fits: int = 0

    @classmethod
    def nominal(cls, models: int) -> PlantEstimate:
        w = np.zeros(models)
        w[0] = 1.0
        return cls(w)

    def update(
        self, measured: np.ndarray, predicted: np.ndarray, noise: np.ndarray, h: float
    ) -> None:
        """``measured`` (nx,) state, ``predicted`` (S, nx) each model's one-sample
        prediction of it, ``noise`` (nx,) the measurement's standard deviations, ``h``
        the scale of a velocity against an angle (s)."""
        from scipy.optimize import nnls

        n = measured.size // 2
        scale = np.concatenate((np.ones(n), np.full(n, h)))
        moving = np.tile(np.abs(measured[n:]) > ESTIMATE_MOVING_RAD_S, 2)
        if not moving.any():
            return
        X = (predicted * scale).T[moving]  # (rows, S)
        y = (measured * scale)[moving]
        floor = max(float(np.max(noise * scale)) * 5.0, 1e-5)
        apart = float(np.linalg.norm(X - X[:, :1], axis=0).max())
        if apart <= max(floor, ESTIMATE_APART):
            return  # the models agree: the motion says nothing about the plant
        big = 1e3 * max(float(np.abs(X).max()), 1.0)
        S = X.shape[1]
        prior = np.zeros(S)
        prior[0] = 1.0
        rho = ESTIMATE_PRIOR * floor
        # the pull on the nominal's weight alone: a ridge on every weight also favours
        # spreading the rest over the vertices, a blend too heavy for a light plant, whose
        # cost then over-corrects into a period-2 cycle (see M-058)
        A = np.vstack((X, rho * prior[None, :], np.full((1, S), big)))
        b = np.concatenate((y, [rho], [big]))
        w, _ = nnls(A, b)
        total = w.sum()
        if not np.isfinite(total) or total <= 0:
            return
        w = w / total
        if np.linalg.norm(np.dot(X, w) - y) > ESTIMATE_FIT * apart:
            return  # no blend explains the motion: an error the set does not model
        self.weights = (1 - ESTIMATE_GAIN) * self.weights + ESTIMATE_GAIN * w
        self.fits += 1
