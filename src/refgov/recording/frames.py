"""The prediction plots' frame: :class:`PredictionFrame` maps (horizon s, angle rad) of a
joint to its 2D plot (the governor's and the uncertainty set's views draw in it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from refgov.recording.style import PREDICTION_ASPECT
from refgov.recording.validation import FloatArray, Validated, ValidatedGovernor

__all__ = ["PredictionFrame", "frames"]


@dataclass(frozen=True)
class PredictionFrame:
    """Maps (horizon s, angle rad) of one joint to its 2D prediction plot.

    ``x = (horizon - h_lo) * sx``, ``y = -angle``; the angle range [a_lo, a_hi] covers the
    joint's predicted, referenced and realised angles (and the robust set's envelope),
    and a limit only when it lies within half that span of them (a far limit would
    squash the curves).
    """

    h_lo: float
    h_hi: float
    a_lo: float
    a_hi: float
    sx: float

    @classmethod
    def for_joint(cls, v: Validated, gov: ValidatedGovernor, j: int) -> PredictionFrame:
        horizon = gov.predicted_t_s - gov.t_s[:, None]
        h_lo = min(0.0, float(horizon.min()))
        h_hi = max(float(horizon.max()), h_lo + 1e-6)
        in_span = (v.t_s >= gov.t_s[0]) & (v.t_s <= gov.predicted_t_s.max())
        data = np.concatenate(
            [gov.predicted_q_rad[:, :, j].ravel(), gov.reference_rad[:, j], v.q_rad[in_span, j]]
        )
        if gov.robust is not None:
            env = gov.robust.envelope
            band = np.concatenate(
                [env["q_lo_rad"][:, :, j].ravel(), env["q_hi_rad"][:, :, j].ravel()]
            )
            data = np.concatenate([data, band[np.isfinite(band)]])
        d_lo, d_hi = float(data.min()), float(data.max())
        reach = 0.5 * max(d_hi - d_lo, 0.1)
        limits = v.joint_limits_rad[j]
        near = limits[np.isfinite(limits) & (limits >= d_lo - reach) & (limits <= d_hi + reach)]
        a_lo = min(d_lo, *near) if near.size else d_lo
        a_hi = max(d_hi, *near) if near.size else d_hi
        pad = 0.06 * max(a_hi - a_lo, 1e-3)
        a_lo, a_hi = a_lo - pad, a_hi + pad
        sx = PREDICTION_ASPECT * (a_hi - a_lo) / (h_hi - h_lo)
        return cls(h_lo=h_lo, h_hi=h_hi, a_lo=a_lo, a_hi=a_hi, sx=sx)

    def x(self, horizon_s: npt.ArrayLike) -> FloatArray:
        return (np.asarray(horizon_s, dtype=np.float64) - self.h_lo) * self.sx

    @staticmethod
    def y(angle_rad: npt.ArrayLike) -> FloatArray:
        return -np.asarray(angle_rad, dtype=np.float64)

    @property
    def width(self) -> float:
        return (self.h_hi - self.h_lo) * self.sx

    @property
    def height(self) -> float:
        return self.a_hi - self.a_lo

    @property
    def x_range(self) -> tuple[float, float]:
        """Room on the left for the angle labels."""
        return (-0.26 * self.width, 1.06 * self.width)

    @property
    def y_range(self) -> tuple[float, float]:
        """Room above for the axis caption and below for the time labels."""
        return (-self.a_hi - 0.2 * self.height, -self.a_lo + 0.32 * self.height)


def frames(v: Validated, gov: ValidatedGovernor) -> list[PredictionFrame]:
    """One prediction frame per joint (none when the governor made no update)."""
    if gov.t_s.shape[0] == 0:
        return []
    return [PredictionFrame.for_joint(v, gov, j) for j in range(len(v.names))]
