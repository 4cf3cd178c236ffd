"""What the robust governor predicts for the stated uncertainty set
(:class:`refgov.uncertainty.UncertaintySet`, re-exported here).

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

from dataclasses import dataclass

import numpy as np

from refgov.governor.prediction import Prediction
from refgov.uncertainty import UncertaintySet

__all__ = ["SIGMAS", "MultiPrediction", "PlantEstimate", "UncertaintySet"]

SIGMAS = 3.0
"""Standard deviations of the measurement noise the rows are tightened by."""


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
# The fit's pull toward the nominal, in units of its noise floor: the nominal is about the
# mean of the vertices, so without it the fit wandered to a corner on a nominal plant
# (weight 0.67 on the heavy corner, paper step); 10x as strong, it kept a light plant's
# (inertia x0.7) weight near the nominal.
ESTIMATE_PRIOR = 1.0
# A fit counts only if it explains the measured state to this fraction of how far apart
# the models' predictions are: near rest every model misses by ~1 mrad (stiction) and
# the best "fit" was the heavy corner for a plant at inertia x0.7.
ESTIMATE_FIT = 0.25
# ... and only where the models' predictions lie this far apart (rad, with velocities
# times Ts): during a move they differ by 20-150 mrad, at rest by ~1 mrad, which is the
# size of the stiction every model misses.
ESTIMATE_APART = 0.01
# Joints slower than this at the sample are left out of the fit: Coulomb friction holds
# them still, which no model predicts (their friction is the smoothed law); on the
# nominal plant the elbow stuck 4.6 mrad off its target while every model had it moving
# at 0.06 rad/s, and the fit blamed the inertia.
ESTIMATE_MOVING_RAD_S = 0.05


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
        # the pull on the nominal's weight alone: a ridge on every weight also favoured
        # spreading the rest over the vertices (a plant at inertia x0.75 came out as 0.4
        # on each light corner, payload 0 and 1 kg, and 0.2 nominal: too heavy a blend,
        # and the cost's over-correction kept a period-2 cycle)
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
