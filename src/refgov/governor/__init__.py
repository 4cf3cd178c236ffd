"""The MPC-NSL reference governor: linearise -> predict -> build QP -> solve.

The pipeline, in the order a step runs it: :mod:`~refgov.governor.linearization`,
:mod:`~refgov.governor.prediction`, :mod:`~refgov.governor.free_response`,
:mod:`~refgov.governor.cost`, :mod:`~refgov.governor.constraints` and
:mod:`~refgov.governor.refinement` (the rows), :mod:`~refgov.governor.qp` and
:mod:`~refgov.governor.solver`, :mod:`~refgov.governor.fallback` (the stages),
:mod:`~refgov.governor.verify` and :mod:`~refgov.governor.simulate` (the nonlinear checks);
:mod:`~refgov.governor.governor` composes them, :mod:`~refgov.governor.log` and
:mod:`~refgov.governor.summary` record and report. The method and its choices:
``src/refgov/governor/README.md``.

A governor for a run is built from a :class:`~refgov.config.RunConfig` by
:func:`refgov.supervisors.build_governor`.
"""

from __future__ import annotations

from refgov.config import CONSTRAINED_INCREMENT_RAD, UNCONSTRAINED_GUARD_RAD, increment_bound
from refgov.governor.governor import Governor
from refgov.governor.log import Event, EventKind, GovernorLog
from refgov.governor.plan import Plan, PlanSource
from refgov.governor.settings import GovernorSettings

__all__ = [
    "CONSTRAINED_INCREMENT_RAD",
    "UNCONSTRAINED_GUARD_RAD",
    "Event",
    "EventKind",
    "Governor",
    "GovernorLog",
    "GovernorSettings",
    "Plan",
    "PlanSource",
    "increment_bound",
]
