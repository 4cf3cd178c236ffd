"""Desired trajectories q_d(t): the paper's step and a quintic (Corke's ``jtraj``).

Pure functions of time. Each returns position, velocity and acceleration in rad, rad/s
and rad/s^2, shape ``(n,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from refgov.errors import ConfigError


def _vector(name: str, value: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}={value!r}: expected a non-empty vector of finite angles (rad)")
    return arr.copy()


@dataclass(frozen=True)
class Step:
    """The paper's eq. (10): q_d(t) = goal for t >= 0 (the start is ``initial``)."""

    initial: np.ndarray
    goal: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "initial", _vector("initial", self.initial))
        object.__setattr__(self, "goal", _vector("goal", self.goal))
        if self.initial.shape != self.goal.shape:
            raise ConfigError(
                f"initial has {self.initial.size} joints but goal has {self.goal.size}"
            )

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) of the desired trajectory at time ``t_s``."""
        zero = np.zeros_like(self.goal)
        return (self.goal.copy() if t_s >= 0.0 else self.initial.copy()), zero, zero.copy()

    def positions(self, t_s: np.ndarray) -> np.ndarray:
        """q_d at each time of ``t_s`` (shape (T,)), as a (T, n) array (read-only)."""
        t = np.asarray(t_s, dtype=float)
        if t.size and float(t.min()) >= 0.0:  # after the step: the goal, cached read-only
            cache = self.__dict__.setdefault("_after", {})
            out = cache.get(t.size)
            if out is None:
                out = np.tile(self.goal, (t.size, 1))
                out.setflags(write=False)
                cache[t.size] = out
            return out
        return np.where(t[:, None] >= 0.0, self.goal[None, :], self.initial[None, :])


@dataclass(frozen=True)
class Quintic:
    """Quintic from ``initial`` to ``goal`` over ``duration_s``, zero vel./acc. at both ends.

    s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 with tau = t / T, the same polynomial as
    Corke's ``jtraj`` with zero boundary velocities.
    """

    initial: np.ndarray
    goal: np.ndarray
    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "initial", _vector("initial", self.initial))
        object.__setattr__(self, "goal", _vector("goal", self.goal))
        if self.initial.shape != self.goal.shape:
            raise ConfigError(
                f"initial has {self.initial.size} joints but goal has {self.goal.size}"
            )
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"quintic duration {self.duration_s!r}: expected a positive time (s)")

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) of the desired trajectory at time ``t_s``."""
        big_t = float(self.duration_s)
        tau = min(max(t_s / big_t, 0.0), 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / big_t
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / big_t**2
        if t_s <= 0.0 or t_s >= big_t:
            ds, dds = 0.0, 0.0
        delta = self.goal - self.initial
        return self.initial + s * delta, ds * delta, dds * delta

    def positions(self, t_s: np.ndarray) -> np.ndarray:
        """q_d at each time of ``t_s`` (shape (T,)), as a (T, n) array."""
        tau = np.clip(np.asarray(t_s, dtype=float) / self.duration_s, 0.0, 1.0)[:, None]
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        return self.initial[None, :] + s * (self.goal - self.initial)[None, :]


Reference = Step | Quintic
