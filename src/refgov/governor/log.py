"""What a governor run records: :class:`GovernorLog`, its :class:`Event` list and the
:class:`EventKind` vocabulary (``metrics.json`` and the recording read them)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from refgov.governor.free_response import FreeResponseInfo

__all__ = ["CERTIFICATION", "Event", "EventKind", "GovernorLog"]


class EventKind(StrEnum):
    """What happened in a step that did not take the hard QP's (or the closed form's)
    plan: a failed hard solve, then the fallback it took."""

    QP_FAILED = "qp_failed"
    LIKELY = "likely"
    SOFTENED = "softened"
    RELAXED = "relaxed"
    SOFT = "soft"
    SHIFTED = "shifted"
    HOLD = "hold"
    DEADLINE = "deadline"
    CERTIFIED = "certified"  # the step's plan was not certified: the certified one applied
    UNCERTIFIED = "uncertified"  # no certified plan to apply: the step's own, unchecked
    SCALED = "scaled"  # the step's plan scaled back toward the certified one, certified


CERTIFICATION = frozenset({EventKind.CERTIFIED, EventKind.UNCERTIFIED, EventKind.SCALED})
"""The certification's event kinds (:mod:`refgov.governor.certify`)."""


class Event(NamedTuple):
    """One event: when (s), what, and why (the solver's status, the fallback's reason)."""

    t_s: float
    kind: EventKind
    detail: str


def _timings() -> dict[str, list[float]]:
    return {"step_ms": [], "linearize_ms": [], "build_ms": [], "solve_ms": [], "certify_ms": []}


@dataclass
class GovernorLog:
    """Per-step records and counters of a governor run.

    Per step (one entry each): ``t_log`` (s), ``r_log`` the applied reference (n,),
    ``pred_log`` the applied plan's predicted angles (Np, n), ``active_log`` the active
    rows, ``refinements`` the re-solves, ``simulated_log`` whether the closed loop was
    simulated, ``drift_log`` the linearisation's (closed, torque) maps,
    ``active_rows_log`` the active rows by joint, kind and side (n, 3, 2),
    ``noise_torque_log`` how far the measurement noise can move each torque (n,), and
    ``timings`` (ms: the step; its linearisation with the prediction and cost; the QP
    stages' rows, screening and verification; the QP solver; the certification's
    simulation). Per event or call: ``nsl_log`` (the
    free response's :class:`FreeResponseInfo`), ``verify_log`` (the verification's
    largest torque correction, N m), ``solve_calls_ms``, ``events``. Counters: the
    steps whose hard QP failed (``qp_failures``), that had the increment box active
    in the plan / in the applied move, that took the closed form, that reached the
    re-solve cap, and that ended with their planning unfinished (``deadline_steps``); the
    certification's: the steps that applied the certified plan in place of their own,
    that had no certified plan, that certified a new plan (by simulation, or by the
    terminal sets alone), that scaled their plan, and the physics steps simulated to
    certify; the budget's: the steps that applied the certified plan one sample on
    because no plan was ready for them (``held_steps``), the planning jobs dropped (their
    step passed, or the arm was not where they planned from), and the steps whose wall
    time passed ``deadline_ms`` (``deadline_overruns``).
    """

    t_log: list[float] = field(default_factory=list)
    r_log: list[np.ndarray] = field(default_factory=list)
    pred_log: list[np.ndarray] = field(default_factory=list)
    active_log: list[int] = field(default_factory=list)
    nsl_log: list[FreeResponseInfo] = field(default_factory=list)
    verify_log: list[float] = field(default_factory=list)
    simulated_log: list[bool] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    timings: dict[str, list[float]] = field(default_factory=_timings)
    refinements: list[int] = field(default_factory=list)
    solve_calls_ms: list[float] = field(default_factory=list)
    drift_log: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list, repr=False)
    active_rows_log: list[np.ndarray] = field(default_factory=list, repr=False)
    noise_torque_log: list[np.ndarray] = field(default_factory=list, repr=False)
    qp_failures: int = 0
    box_active_steps: int = 0
    box_applied_steps: int = 0
    closed_form_steps: int = 0
    refinement_cap_steps: int = 0
    deadline_steps: int = 0
    certified_fallback_steps: int = 0
    uncertified_steps: int = 0
    held_steps: int = 0
    late_jobs: int = 0
    deadline_overruns: int = 0
    scaled_steps: int = 0
    certified_steps: int = 0
    chain_certified_steps: int = 0
    certified_physics_steps: int = 0

    def event(self, t_s: float, kind: EventKind, detail: str) -> None:
        """Record an event."""
        self.events.append(Event(t_s, EventKind(kind), detail))

    def fallback_counts(self) -> dict[str, int]:
        """How many times each fallback of the QP stages was taken (failed hard solves
        and the certification's events left out: :data:`CERTIFICATION` counts those)."""
        counts: dict[str, int] = {}
        for _, kind, _ in self.events:
            if kind is not EventKind.QP_FAILED and kind not in CERTIFICATION:
                counts[kind.value] = counts.get(kind.value, 0) + 1
        return counts
