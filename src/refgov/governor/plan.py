"""What a governor step applies: a :class:`Plan` and where it came from (:class:`PlanSource`)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from refgov.governor.prediction import Prediction

__all__ = ["Plan", "PlanSource", "shifted_moves"]


class PlanSource(StrEnum):
    """How a step found its plan (the fallback chain's stage, :mod:`refgov.governor.fallback`)."""

    CLOSED_FORM = "closed-form"
    QP = "qp"
    LIKELY = "likely"
    SOFTENED = "softened"
    RELAXED = "relaxed"
    SOFT = "soft"
    SHIFTED = "shifted"
    HOLD = "hold"
    DEADLINE = "deadline"
    CERTIFIED = "certified"  # the certified plan one sample on, in place of the step's own
    SCALED = "scaled"  # the step's plan scaled back toward the certified one


@dataclass(frozen=True)
class Plan:
    """A solved step: increments ``z`` (Nu n,), the prediction they were computed on
    (None for a certified plan applied without a plan of the step's own), where they came
    from, the active rows, the re-solves, ``xa`` = ``prediction.augmented(z)`` when
    already computed, and the active rows by joint, kind and side (n, 3, 2)
    (:attr:`refgov.governor.refinement.Refiner.active_rows`)."""

    z: np.ndarray
    prediction: Prediction | None
    source: PlanSource
    active: int
    refinements: int
    xa: np.ndarray | None = None
    active_rows: np.ndarray | None = None

    @property
    def how(self) -> str:
        """The source's name (``metrics.json`` and the recording spell it this way)."""
        return self.source.value


def shifted_moves(last: Plan | None, n: int, nz: int) -> np.ndarray | None:
    """``last``'s moves one sample on (its last move zero); None without a plan to shift
    (none yet, or the reference was held)."""
    if last is None or last.source is PlanSource.HOLD:
        return None
    prev = last.z.reshape(-1, n)
    return np.vstack([prev[1:], np.zeros((1, n))]).reshape(nz)
