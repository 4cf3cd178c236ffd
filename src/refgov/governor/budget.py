"""A governor step's budget: wall time (``deadline_ms``) or counted work (``work_budget``).

The governor's planning is a job made of units of work (:class:`Work`): a linearisation
with its prediction and cost, a QP solve with its screening and verification, a
simulated sample of the certification (one unit per plant). A job announces each unit
before doing it; :class:`Budget` says whether the unit fits in what is left of the step.
What does not fit waits for the next step, so that a step ends within its budget and the
job goes on over the next ones (:mod:`refgov.governor.governor`).

* ``deadline_ms``: the wall clock. A unit fits when the time since the step began plus
  the unit's expected duration (the mean of its kind's recent durations) stays within the
  deadline less :data:`RESERVE_MS` (the step's own bookkeeping after the job pauses). A
  step that has done no unit yet does one even when its estimate is over (else a unit
  longer than the budget would never run): such a step may overrun, and is counted.
* ``work_budget``: at most that many units per step, whatever they cost in time: the
  same code path with a deterministic outcome (the tests use it).
* neither: every unit fits (each step plans and certifies to the end).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

__all__ = ["RESERVE_MS", "Budget", "Work"]

RESERVE_MS = 0.3
"""Wall time a step keeps after its last unit (applying the plan, the records), ms."""

HISTORY = 20
"""Recent durations kept per kind of unit for its estimate."""


class Work(NamedTuple):
    """A unit of a job's work, announced before it is done: its kind and its count of
    units (a certification sample counts one per plant simulated)."""

    kind: str
    units: int = 1


@dataclass(eq=False)
class Budget:
    """What a step may spend (see the module docstring).

    Attributes:
        deadline_ms: wall time per step, ms (None: no wall-clock budget).
        work: units per step (None: no count budget).
    """

    deadline_ms: float | None = None
    work: int | None = None
    _started_s: float = field(default=0.0, init=False, repr=False)
    _units: int = field(default=0, init=False, repr=False)
    _durations: dict[str, deque[float]] = field(default_factory=dict, init=False, repr=False)

    @property
    def unlimited(self) -> bool:
        """No budget at all: each step plans and certifies to the end."""
        return self.deadline_ms is None and self.work is None

    def start(self, started_s: float) -> None:
        """A step begins (``started_s``: its ``time.perf_counter()``)."""
        self._started_s = started_s
        self._units = 0

    @property
    def units(self) -> int:
        """Units done in this step."""
        return self._units

    def elapsed_ms(self) -> float:
        """Wall time since the step began, ms."""
        return (time.perf_counter() - self._started_s) * 1e3

    def expected_ms(self, work: Work) -> float:
        """The expected duration of ``work``, from its kind's recent durations (0 before
        the first)."""
        past = self._durations.get(work.kind)
        per_unit = sum(past) / len(past) if past else 0.0
        return per_unit * work.units

    def allows(self, work: Work) -> bool:
        """Whether ``work`` fits in what is left of the step."""
        if self.work is not None and self._units + work.units > self.work:
            return False
        if self.deadline_ms is None or self._units == 0:
            return True
        return self.elapsed_ms() + self.expected_ms(work) <= self.deadline_ms - RESERVE_MS

    def charge(self, work: Work, duration_ms: float) -> None:
        """``work`` was done in ``duration_ms``."""
        self._units += work.units
        past = self._durations.setdefault(work.kind, deque(maxlen=HISTORY))
        past.append(duration_ms / max(work.units, 1))
