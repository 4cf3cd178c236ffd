"""A planning job of the governor and the running of it within a step's budget.

A job (:class:`Job`) is a generator that plans for one step and announces each unit of
work before doing it (:class:`~refgov.governor.budget.Work`); :func:`drive` does the units
the step's :class:`~refgov.governor.budget.Budget` allows, so that a job can run over
several steps; :func:`plan_delay` says how many steps ahead the next job plans. What a
job finds is a :class:`Planned` (:meth:`refgov.governor.governor.Governor._planning`).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np

from refgov.governor.budget import RESERVE_MS, Budget, Work
from refgov.governor.certified import Admission
from refgov.governor.free_response import FreeResponseInfo
from refgov.governor.log import GovernorLog
from refgov.governor.plan import Plan
from refgov.governor.step import StepContext

__all__ = ["JOB_HISTORY", "MAX_DELAY", "PREDICT", "Job", "Planned", "drive", "plan_delay"]

PREDICT = Work("predict")
"""The unit of a linearisation with its prediction, free response and cost."""

MAX_DELAY = 30
"""Most steps a budgeted job plans ahead."""

JOB_HISTORY = 5
"""Recent jobs' costs kept (the last one sets how far ahead the next one plans)."""


@dataclass(frozen=True)
class Planned:
    """What a planning job found: the plan to apply at its step, its admission (None
    without certification), whether its prediction was finite, the plan's augmented
    states, the job's context and its free response's information."""

    plan: Plan
    admission: Admission | None
    finite: bool
    xa: np.ndarray
    ctx: StepContext
    nsl: FreeResponseInfo | None


@dataclass(eq=False)
class Job:
    """A planning job: the step it plans for, the reference in force when it was
    started, its generator, the unit it waits to do, its result and its cost so far."""

    start: int
    r_prev: np.ndarray
    work: Generator[Work, None, Planned]
    announced: Work | None = None
    result: Planned | None = None
    units: int = 0
    ms: float = 0.0


def plan_delay(budget: Budget, costs: deque[tuple[int, float]], ready: bool) -> int:
    """Steps ahead a job plans: none without a budget, without a certified plan to apply
    meanwhile (``ready``), or when the last job's work (``costs``: (units, ms) of recent
    jobs) fits in a step; else that work over a step's, in steps."""
    if budget.unlimited or not ready:
        return 0
    if not costs:
        return 1
    units, ms = costs[-1]
    if budget.work is not None:
        capacity, expected = float(budget.work), float(units)
    else:
        capacity, expected = float(budget.deadline_ms or 0.0) - RESERVE_MS, ms
    if expected <= capacity:
        return 0
    return int(min(MAX_DELAY, np.ceil(expected / max(capacity, 1e-3))))


def drive(job: Job, budget: Budget, log: GovernorLog) -> dict[str, float]:
    """Run ``job``'s units while ``budget`` allows; returns the step's time by kind of
    unit (ms: ``predict``, ``build`` and ``solve`` of the QP units, ``certify``) and
    ``simulated`` (samples simulated). The QP units' solver time is read from ``log``."""
    spent: dict[str, float] = {}
    while job.result is None:
        if job.announced is None:
            try:
                job.announced = next(job.work)
            except StopIteration as done:
                job.result = done.value
                break
        work = job.announced
        if not budget.allows(work):
            break
        calls = len(log.solve_calls_ms)
        t = time.perf_counter()
        try:
            job.announced = next(job.work)
        except StopIteration as done:
            job.announced = None
            job.result = done.value
        ms = (time.perf_counter() - t) * 1e3
        budget.charge(work, ms)
        job.units += work.units
        job.ms += ms
        if work.kind == "solve":  # the solver's own time, and the rows' and checks'
            solver = sum(log.solve_calls_ms[calls:])
            spent["solve"] = spent.get("solve", 0.0) + solver
            spent["build"] = spent.get("build", 0.0) + max(ms - solver, 0.0)
        elif work.kind == "sample":
            spent["certify"] = spent.get("certify", 0.0) + ms
            spent["simulated"] = spent.get("simulated", 0.0) + work.units
        else:
            spent["predict"] = spent.get("predict", 0.0) + ms
    return spent
