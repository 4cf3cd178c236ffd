"""The explicit reference governor (ERG) over the computed-torque PD loop.

Nicotra and Garone, "The Explicit Reference Governor: A General Framework for the
Closed-Form Control of Constrained Nonlinear Systems", IEEE Control Systems Magazine
38(5), 2018; discrete-time conditions after Momani and Hosseinzadeh, "Discrete-Time
Implementation of Explicit Reference Governor", arXiv 2405.20549.

No optimisation and no horizon: the applied reference v (the PD's q_ref) moves toward
the target r along a navigation field, at a speed scaled by a dynamic safety margin.

**Dynamic safety margin.** The PD loop held at v keeps the invariant sets of
:class:`refgov.invariant.HoldSet`: S(v) = {rho_i(x, v) <= R_i(v) for all i}, with
rho_i = sqrt(e_i^2 + qd_i^2 / Kp_i) the error radius (a Lyapunov function of joint i,
rad) and R_i(v) the largest thresholds that keep every joint and torque limit. Then

    Delta(x, v) = kappa * min_i (R_i(v) - rho_i(x, v))          (rad/s),

kappa * (threshold - Lyapunov value) over the constraints: the joint rows are
R_i <= d_i(v) (exact on the sets), the torque rows share the common radius.

**Navigation field** (Nicotra and Garone, Sec. "Navigation field"):

    rho(v, r) = (r - v) / max(||r - v||, eta)
              + sum_i [max((zeta - (v_i - lo_i)) / (zeta - delta), 0)
                       - max((zeta - (hi_i - v_i)) / (zeta - delta), 0)] u_i,

attraction to the target with smoothing radius eta, and repulsion from each joint limit
(lo, hi less the joint margin) that acts within the influence margin zeta and
balances a unit attraction at the static margin delta < zeta, so a target beyond a
limit is approached to delta inside it.

**Discrete time.** Every Ts, at the measured state x_k, with v_k held since the last
update: v_{k+1} = v_k + Ts Delta_k rho(v_k, r) with Delta_k = min(Delta(x_k, v_k),
max(||r - v_k||, eta) / Ts) (the attraction never carries v past the target in one
sample). The step is accepted only if x_k is in S(v_{k+1}) (Delta(x_k, v_{k+1}) >= 0);
otherwise it is halved, up to :data:`HALVINGS` times, and else v_{k+1} = v_k (the search
starts from one halving fewer than the last accepted step took, to spare evaluations:
the step can double from one sample to the next, not more). That is
the per-step condition on the gain of Momani and Hosseinzadeh, enforced by evaluating
the margin at the new reference instead of by a Lipschitz estimate. It keeps the
guarantee: x_k in S(v_{k+1}), S(v_{k+1}) invariant while v_{k+1} is held and inside
the limits, so every state of [t_k, t_{k+1}] keeps the limits and x_{k+1} is in
S(v_{k+1}), where v_{k+1} is again a valid step (recursive feasibility from x_0 at rest
in S(q_0)). A state found outside S(v_k) (model mismatch, noise, friction) re-anchors:
v_{k+1} = q_k + (v_k - q_k) / 2^j for the first j = 0..HALVINGS with x_k in S(v_{k+1}),
else v_{k+1} = q_k if that holds x_k (a state at rest at an admissible q_k), else
v_{k+1} = v_k. Any v_{k+1} with x_k in S(v_{k+1}) restores the guarantee. The sets and
the guarantee are those of the nominal model with the PD run at every physics step
(``pd_mode="physics"``); friction is a bounded disturbance (:mod:`refgov.invariant`).

Parameters (``RunConfig.extra``, ``refgov run`` flags): ``erg_kappa`` (--erg-kappa),
``erg_influence_rad`` (--erg-influence), ``erg_smoothing_rad`` (--erg-smoothing),
``erg_static_margin_rad`` (--erg-static-margin). The defaults are the rule's choice:
the smallest summed IAE on the paper's case over :data:`DEFAULT_GRID`, static margin
fixed (``python tools/erg_grid.py`` runs the grid; settling is printed but not ranked:
on the paper's arm the elbow's dry friction decides where it stops).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from refgov.arm import Arm
from refgov.config import RunConfig
from refgov.errors import ConfigError
from refgov.invariant import Hold, HoldSet, friction_allowance
from refgov.metrics import percentiles
from refgov.reference import Reference

DEFAULT_KAPPA_PER_S = 1000.0
"""kappa of the dynamic safety margin, 1/s. At the default the first trial step reaches
for the target (the cap at max(||r - v||, eta) / Ts binds) and the acceptance test sets
the step: the per-step largest gain of Momani and Hosseinzadeh's dynamic kappa, to a
factor 2."""

DEFAULT_INFLUENCE_RAD = 0.05
"""zeta: distance from a joint limit within which the repulsion acts, rad."""

DEFAULT_STATIC_MARGIN_RAD = 0.005
"""delta: distance from a joint limit where the repulsion balances a unit attraction, rad."""

DEFAULT_SMOOTHING_RAD = 0.02
"""eta: radius within which the attraction shrinks linearly to zero at the target, rad."""

DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "kappa": (5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0),
    "influence_rad": (0.02, 0.05, 0.1),
    "smoothing_rad": (0.005, 0.02, 0.05),
}
"""The grid the defaults were picked from (static margin fixed at its default)."""

HALVINGS = 8
"""Times a rejected step is halved before v is held."""

EXTRA_KEYS = {
    "kappa": "erg_kappa",
    "influence_rad": "erg_influence_rad",
    "static_margin_rad": "erg_static_margin_rad",
    "smoothing_rad": "erg_smoothing_rad",
}
"""The ``RunConfig.extra`` key of each setting."""


FLAGS = {
    "kappa": "--erg-kappa",
    "influence_rad": "--erg-influence",
    "static_margin_rad": "--erg-static-margin",
    "smoothing_rad": "--erg-smoothing",
}
"""The ``refgov run`` flag of each setting."""


def _label(name: str) -> str:
    return f"{EXTRA_KEYS[name]} ({FLAGS[name]})"


@dataclass(frozen=True)
class ErgSettings:
    """The ERG's parameters (module docstring)."""

    kappa: float = DEFAULT_KAPPA_PER_S
    influence_rad: float = DEFAULT_INFLUENCE_RAD
    static_margin_rad: float = DEFAULT_STATIC_MARGIN_RAD
    smoothing_rad: float = DEFAULT_SMOOTHING_RAD

    def __post_init__(self) -> None:
        for name in EXTRA_KEYS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise ConfigError(f"{_label(name)}={value!r}: expected a number")
            object.__setattr__(self, name, float(value))
        if not (np.isfinite(self.kappa) and self.kappa > 0):
            raise ConfigError(f"{_label('kappa')}={self.kappa!r}: expected a gain > 0 in 1/s")
        if not (np.isfinite(self.smoothing_rad) and self.smoothing_rad > 0):
            raise ConfigError(
                f"{_label('smoothing_rad')}={self.smoothing_rad!r}: expected a radius > 0 rad"
            )
        if not (np.isfinite(self.static_margin_rad) and self.static_margin_rad >= 0):
            raise ConfigError(
                f"{_label('static_margin_rad')}={self.static_margin_rad!r}: expected an "
                "angle >= 0 rad"
            )
        if not (np.isfinite(self.influence_rad) and self.influence_rad > self.static_margin_rad):
            raise ConfigError(
                f"{_label('influence_rad')}={self.influence_rad!r}: expected an angle in rad "
                f"greater than the static margin {self.static_margin_rad!r}"
            )

    @classmethod
    def from_config(cls, config: RunConfig) -> ErgSettings:
        """The settings in ``config.extra`` (``erg_*`` keys), defaults for the rest."""
        given = {name: config.extra[key] for name, key in EXTRA_KEYS.items() if key in config.extra}
        return cls(**given)


def check_config(config: RunConfig) -> ErgSettings:
    """The ERG's settings of ``config``; refuses what the ERG cannot run.

    Raises:
        ConfigError: a bad ``erg_*`` setting, or ``pd_mode`` other than ``"physics"``
            (the invariant sets are those of the PD computed at every physics step).
    """
    if config.pd_mode != "physics":
        raise ConfigError(
            f"pd_mode {config.pd_mode!r}: the ERG's invariant sets are those of the PD "
            "computed at every physics step; expected 'physics'"
        )
    return ErgSettings.from_config(config)


@dataclass
class ExplicitGovernor:
    """The ERG (module docstring) as a supervisor of :func:`refgov.simulation.run`."""

    arm: Arm
    reference: Reference
    config: RunConfig
    settings: ErgSettings = field(default_factory=ErgSettings)
    v: np.ndarray | None = field(init=False, default=None)
    timings: dict[str, list[float]] = field(init=False)
    margins: list[float] = field(init=False, default_factory=list)
    halvings: int = field(init=False, default=0)
    held_steps: int = field(init=False, default=0)
    outside_steps: int = field(init=False, default=0)
    reanchored_steps: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        check_config(self.config)
        self.kp = np.asarray(self.config.kp, dtype=float)
        self.kd = np.asarray(self.config.kd, dtype=float)
        room = friction_allowance(self.arm, self.kp)
        self.sets = HoldSet(self.arm, self.kp, self.kd, allowance_rad=room)
        self.ts = float(self.config.sample_time_s)
        self.timings = {"step_ms": []}
        self._hold: Hold | None = None
        self._last_halvings = 0
        s = self.settings
        self._lo, self._hi = self.sets.lo, self.sets.hi
        self._limited_lo = np.isfinite(self._lo)
        self._limited_hi = np.isfinite(self._hi)
        self._repulsion_span = s.influence_rad - s.static_margin_rad

    def navigation(self, v: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The navigation field rho(v, r) (module docstring), (n,)."""
        s = self.settings
        gap = goal - v
        out = gap / max(float(np.linalg.norm(gap)), s.smoothing_rad)
        zeta, span = s.influence_rad, self._repulsion_span
        with np.errstate(invalid="ignore"):
            up = np.where(self._limited_lo, np.maximum((zeta - (v - self._lo)) / span, 0.0), 0.0)
            down = np.where(self._limited_hi, np.maximum((zeta - (self._hi - v)) / span, 0.0), 0.0)
        return out + up - down

    def _first_inside(
        self, q: np.ndarray, qd: np.ndarray, base: np.ndarray, step: np.ndarray, first: int = 0
    ) -> int | None:
        """The first k in first..HALVINGS with the state (q, qd) in S(base + step / 2^k),
        which becomes the applied reference; None if there is none."""
        for k in range(first, HALVINGS + 1):
            candidate = base + step / 2.0**k
            trial = self.sets.hold(candidate)
            if trial.margin(q, qd, self.kp) >= 0.0:
                self.v, self._hold = candidate, trial
                return k
        return None

    def update(
        self, t_s: float, q: np.ndarray, qd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        if self.v is None or self._hold is None:
            self.v = np.array(q, dtype=float)
            self._hold = self.sets.hold(self.v)
        v, hold = self.v, self._hold
        goal = np.asarray(self.reference.sample(t_s)[0], dtype=float)
        margin = hold.margin(q, qd, self.kp)
        self.margins.append(margin)
        if margin < 0:
            # outside S(v): move v toward the measured angles until the state is inside
            # (v = q last: a state at rest is in S(q) where q is admissible), else hold
            self.outside_steps += 1
            found = self._first_inside(q, qd, np.array(q, dtype=float), v - q)
            if found is None:
                found = self._first_inside(q, qd, np.array(q, dtype=float), np.zeros_like(v))
            self.reanchored_steps += found is not None
        elif margin > 0:
            reach = max(float(np.linalg.norm(goal - v)), self.settings.smoothing_rad) / self.ts
            delta = min(self.settings.kappa * margin, reach)
            # warm start: one halving fewer than the last accepted step took
            first = max(self._last_halvings - 1, 0)
            step = self.ts * delta * self.navigation(v, goal)
            found = self._first_inside(q, qd, v, step, first)
            self.halvings += HALVINGS - first if found is None else found - first
            self._last_halvings = first if found is None else found
        else:
            found = None
        if found is None and float(np.max(np.abs(goal - v))) > 0.0:
            self.held_steps += 1
        self.timings["step_ms"].append((time.perf_counter() - t0) * 1e3)
        zero = np.zeros(self.arm.n)
        return self.v.copy(), zero, zero.copy()

    def summary(self) -> dict[str, Any]:
        margins = np.asarray(self.margins, dtype=float)
        finite = margins[np.isfinite(margins)]
        return {
            "solver": "closed-form",
            "method": "erg",
            "steps": len(self.timings["step_ms"]),
            "qp_failures": 0,
            "fallbacks": {},
            "step_ms": percentiles(self.timings["step_ms"]),
            "margin_rad": {
                "median": float(np.median(finite)) if finite.size else None,
                "min": float(finite.min()) if finite.size else None,
            },
            "halvings": self.halvings,
            "held_steps": self.held_steps,
            "outside_set_steps": self.outside_steps,
            "reanchored_steps": self.reanchored_steps,
            "settings": asdict(self.settings),
        }


def erg(config: RunConfig, arm: Arm, reference: Reference) -> ExplicitGovernor:
    """Factory for :func:`refgov.simulation.run` (settings from ``config.extra``)."""
    return ExplicitGovernor(arm, reference, config, check_config(config))
