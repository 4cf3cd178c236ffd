"""The step's tracking cost (P, q): the paper's cost on the nominal prediction, or with
an uncertainty set on the lightest member plant, plus the plan's continuity
(:meth:`refgov.governor.robust.RobustModels.continuity`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from refgov.governor.plan import Plan, shifted_moves
from refgov.governor.prediction import Prediction
from refgov.governor.qp import CostWeights, tracking_cost
from refgov.governor.robust import RobustModels

__all__ = ["TrackingCost"]


@dataclass(frozen=True)
class TrackingCost:
    """The cost of a step's plan, in the QP's form 1/2 z' P z + q' z.

    Attributes:
        n: joints.
        weights: psi and lambda laid out per sample.
        robust: the set's models; None for the nominal governor.
    """

    n: int
    weights: CostWeights
    robust: RobustModels | None

    def __call__(
        self, prediction: Prediction, q_des: np.ndarray, last: Plan | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(P, q) of the tracking cost of ``q_des`` (Np + 1, n): on the nominal
        prediction, or with an uncertainty set on the blend of the models that
        :class:`~refgov.governor.uncertainty.PlantEstimate` weighs, plus
        PLAN_CONTINUITY lambda^2 |z - z_shifted|^2 / 2 (``last`` one sample on)."""
        robust = self.robust
        rows = None if robust is None else robust.cost_rows(prediction)
        P, q = tracking_cost(prediction, q_des, self.weights, rows=rows)
        if robust is None or not robust.members:  # nominal, or a set shrunk to it
            return P, q
        shifted = shifted_moves(last, self.n, prediction.nz)
        return robust.continuity(P, q, prediction.nz, self.weights.lam2, shifted)
