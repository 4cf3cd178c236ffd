"""One governor step's working state: :class:`StepContext`, built at the top of
:meth:`refgov.governor.governor.Governor.update` and dropped at its end."""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from refgov.governor.linearization import Linearization
from refgov.governor.refinement import Refiner

__all__ = ["StepContext", "finish"]

FrictionBounds = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(dq (n,) rad, dtau (n,) N m, both as one (2n,) array): the friction bounds of
:func:`refgov.governor.simulate.friction_bounds`."""


@dataclass
class StepContext:
    """What one step computes and shares between its parts.

    Attributes:
        t_s: the step's time.
        started_s: ``time.perf_counter()`` at the step's start (the deadline's clock).
        lin: the closed loop's linearisation at the measured state.
        refiner: the working set (the governor's, for this step).
        q_des: (Np + 1, n) the desired angles the cost tracks.
        nominal_r0: the nominal plan's first reference (MPC-NSL).
        solves: QP solves so far.
        next_checks: verifications of the next sample that may still force a re-solve.
        simulated: whether the closed loop was simulated this step.
        cost_stale: the free response moved since the cost was built.
        candidate: the last QP solution (the deadline fallback's first candidate).
        friction_by: the friction bounds over 1 and 2 samples, computed when first needed.
    """

    t_s: float
    started_s: float
    lin: Linearization
    refiner: Refiner
    q_des: np.ndarray
    nominal_r0: np.ndarray
    solves: int = 0
    next_checks: int = 0
    simulated: bool = False
    cost_stale: bool = False
    candidate: np.ndarray | None = None
    friction_by: dict[int, FrictionBounds] = field(default_factory=dict)

    def elapsed_ms(self) -> float:
        """Wall time since the step started, ms."""
        return (time.perf_counter() - self.started_s) * 1e3


T = TypeVar("T")


def finish(job: Generator[Any, None, T]) -> T:
    """Run a job (a generator announcing its units of work) to its end; its result."""
    while True:
        try:
            next(job)
        except StopIteration as done:
            return done.value
