"""Constraints of the governor's QP, as objects that return ``(G, h)`` with G z <= h.

Each output constraint bounds one predicted output channel (joint angle or PD torque) at
chosen physics steps of the horizon. A *derived* bound (:attr:`OutputBound.derived`)
bounds a channel the prediction does not output but the bound computes from it, after
the models' outputs: the joint speeds (:class:`VelocityBound`, from the predicted
states) and the distances between geoms (:mod:`refgov.governor.distance`, from the
predicted angles). The QP does not carry every physics step: the
governor keeps a working set of rows and adds the rows a candidate plan violates
(:mod:`refgov.governor.qp`). Rows are scaled to be dimensionless (torque rows by the
torque limit), so that one slack and one tolerance fit all of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from refgov.errors import ConfigError
from refgov.governor.prediction import Prediction, View
from refgov.governor.solver import FEASIBILITY_TOL


@dataclass(frozen=True)
class OutputBound:
    """lo <= y_c(i, j) <= hi for output channels c, at any physics step of the horizon.

    Attributes:
        name: ``"joint"`` or ``"torque"``.
        channels: indices into the prediction's outputs y = [q (n); tau (n)].
        lo, hi: (len(channels),) bounds, in the channel's unit (rad or N m).
        scale: (len(channels),) divisor making rows dimensionless.
    """

    name: str
    channels: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    scale: np.ndarray
    derived: ClassVar[bool] = False
    _col_channel: np.ndarray = field(init=False, repr=False, compare=False)
    _col_factor: np.ndarray = field(init=False, repr=False, compare=False)
    _col_h: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not np.array_equal(self.channels, np.arange(self.channels[0], self.channels[-1] + 1)):
            raise ConfigError(f"{self.name} channels {self.channels.tolist()}: expected a range")
        if np.any(self.lo >= self.hi):
            raise ConfigError(
                f"{self.name} bounds lo={self.lo.tolist()} hi={self.hi.tolist()}: expected lo < hi"
            )
        # per column (upper bounds first, then lower): channel, sign / scale, bound / scale
        k = self.channels.size
        sign = np.concatenate((np.ones(k), -np.ones(k)))
        scale = np.concatenate((self.scale, self.scale))
        object.__setattr__(self, "_col_channel", np.concatenate((self.channels, self.channels)))
        object.__setattr__(self, "_col_factor", sign / scale)
        object.__setattr__(self, "_col_h", np.concatenate((self.hi, -self.lo)) / scale)

    @property
    def kind(self) -> str:
        """``"joint"``, ``"torque"``, ``"velocity"`` or ``"distance"`` (a vertex model's
        bound is named ``kind@s``)."""
        return self.name.partition("@")[0]

    @property
    def rows_version(self) -> int:
        """Changes when the rows of the same (i, j, col) change on the same prediction
        (a distance row linearised again); 0 for the linear bounds."""
        return 0

    @property
    def model(self) -> int:
        """0 for the nominal model's bound, s for the set's vertex s (``kind@s``)."""
        return int(self.name.partition("@")[2] or 0)

    @property
    def nominal(self) -> bool:
        """Whether the bound is on the nominal model's outputs (not a vertex's)."""
        return "@" not in self.name

    def excess(self, y_max: np.ndarray, y_min: np.ndarray) -> np.ndarray:
        """Scaled excess over the bounds per sample, (2k, Np); <= 0 is satisfied.

        ``y_max``, ``y_min``: (ny, Np) extremes of every output over each sample's physics
        steps. Columns: the upper bounds (y - hi) first, then the lower bounds (lo - y);
        :meth:`rows` takes the same column index.
        """
        c0, k = int(self.channels[0]), self.channels.size  # channels are contiguous
        return np.concatenate(
            [
                (y_max[c0 : c0 + k] - self.hi[:, None]) / self.scale[:, None],
                (self.lo[:, None] - y_min[c0 : c0 + k]) / self.scale[:, None],
            ]
        )

    def rows(
        self, prediction: View, i: np.ndarray, j: np.ndarray, col: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) for the selected (i, j, col), col as in :meth:`excess`."""
        g, G = prediction.rows(i, j, self._col_channel[col])
        f = self._col_factor[col]
        G *= f[:, None]
        return G, self._col_h[col] - f * g

    def at_start(self, state: np.ndarray) -> OutputBound:
        """The bound at the step's measured ``state`` (a derived bound's speeds or
        angles); a bound on the model's own outputs is the same at any state."""
        return self

    def values(self, prediction: View, xa: np.ndarray, outputs: np.ndarray) -> np.ndarray:
        """A derived bound's values along the plan (:class:`VelocityBound`,
        ``DistanceBound``); a plain bound reads ``outputs`` at its channels."""
        raise NotImplementedError(f"the {self.name} bound reads the model's outputs")


JOINT_MARGIN_RAD = 1e-3
"""Back-off from each joint limit, rad. Near rest MuJoCo's soft ``frictionloss`` lets the
arm creep while the PD's Coulomb compensation fs sign(qdot) pushes it along, past an
unguarded limit (see M-025). The margin keeps the real limit."""


def joint_limits(
    n: int, limits_rad: np.ndarray, margin_rad: float = JOINT_MARGIN_RAD, model: int = 0
) -> OutputBound:
    """Predicted joint angles within [lo + margin, hi - margin] (the model's ``jnt_range``);
    ``model`` > 0: the angles of that vertex model (channels 2n model + [0, n))."""
    return OutputBound(
        name="joint" if model == 0 else f"joint@{model}",
        channels=np.arange(n) + 2 * n * model,
        lo=limits_rad[:, 0] + margin_rad,
        hi=limits_rad[:, 1] - margin_rad,
        scale=np.ones(n),
    )


TORQUE_MARGIN = 1e-3
"""Fraction of each torque limit held back for solver tolerance and linearisation error."""


def torque_limits(
    n: int,
    limit_nm: np.ndarray,
    coulomb_nm: np.ndarray,
    margin: float = TORQUE_MARGIN,
    model: int = 0,
) -> OutputBound:
    """|PD torque| <= limit (1 - margin) - fs at every physics step.

    The prediction leaves out the PD's Coulomb compensation fs sign(qdot), whose size is
    at most fs, so bounding the predicted torque by limit - fs bounds the real one by the
    limit (see :mod:`refgov.governor.linearization`). The small ``margin`` absorbs the
    QP's feasibility tolerance and the change of M(q) within one sample.
    """
    bound = limit_nm * (1.0 - margin) - coulomb_nm
    if np.any(bound <= 0):
        raise ConfigError(
            f"torque limits {limit_nm.tolist()} N m do not exceed the Coulomb levels "
            f"{coulomb_nm.tolist()} N m"
        )
    return OutputBound(
        name="torque" if model == 0 else f"torque@{model}",
        channels=np.arange(n, 2 * n) + 2 * n * model,
        lo=-bound,
        hi=bound.copy(),
        scale=limit_nm.copy(),
    )


VELOCITY_MARGIN = 0.02
"""Fraction of each joint's speed limit the rows hold back: the prediction's states are
the linearisation's, without the Coulomb friction that the certification simulates."""


def model_of(prediction: Any, model: int = 0) -> Prediction:
    """Model ``model``'s prediction of a view (a MultiPrediction's s-th model; 0 is the
    nominal, the view itself when it is one prediction)."""
    models = getattr(prediction, "models", None)
    if models:
        return models[model]
    if model:
        raise ValueError(f"model {model} of a single prediction")
    return prediction


def model_xa(prediction: Any, xa: np.ndarray, model: int) -> np.ndarray:
    """Model ``model``'s rows of a view's stacked plan ``xa`` (the nominal's first)."""
    k = model_of(prediction, 0).XA0.shape[0]
    return xa[model * k : (model + 1) * k]


@dataclass(frozen=True)
class VelocityBound(OutputBound):
    """|qdot_c(i, j)| <= limit (1 - :data:`VELOCITY_MARGIN`) at any physics step of the
    horizon, on its model's predicted states (the nominal's, or a member vertex's as
    ``velocity@s``; a derived bound: its channels follow the models' outputs).

    The predicted joint speed inside sample i is the state rows of Z^j carrying xa_i,
    qdot(i, j) = Zj[j, n + c] xa_i (+ j/m of the disturbance estimate), affine in z, plus
    the verification's correction where it simulated the sample
    (``Prediction.velocity_offset``).

    Attributes:
        limit_rad_s: (n,) the speed limits themselves (inf: none on that joint).
    """

    limit_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    derived: ClassVar[bool] = True

    def joint(self, col: np.ndarray) -> np.ndarray:
        """The joint of each column (see :meth:`OutputBound.excess`)."""
        return self._col_channel[col] - int(self.channels[0])

    def values(self, prediction: Any, xa: np.ndarray, outputs: np.ndarray) -> np.ndarray:
        """(m, n, Np) its model's joint speeds at every physics step of the view's plan
        ``xa``; the current speed (0, 0) reads as the next step's: no reference changes
        it."""
        nominal = model_of(prediction, self.model)
        n, m, Np = nominal.n, nominal.substeps, nominal.horizon
        Zv = nominal.intra()[:, n : 2 * n, :]  # (m, n, k)
        k = Zv.shape[2]
        own = model_xa(prediction, xa, self.model)
        V = np.dot(Zv.reshape(m * n, k), own[:, :Np]).reshape(m, n, Np)
        if nominal.v.any():
            V += (np.arange(m) / m)[:, None, None] * nominal.v[None, n:, None]
        if nominal.velocity_offset is not None:
            V += nominal.velocity_offset
        V[0, :, 0] = V[1, :, 0]
        return V

    def rows(
        self, prediction: View, i: np.ndarray, j: np.ndarray, col: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) for the selected (i, j, col), col as in :meth:`excess`."""
        nominal = model_of(prediction, self.model)
        n, m = nominal.n, nominal.substeps
        h_rows = nominal.intra()[j, n + self.joint(col), :]  # (rows, k)
        g = np.einsum("rk,kr->r", h_rows, nominal.XA0[:, i])
        if nominal.v.any():
            g = g + (j / m) * nominal.v[n + self.joint(col)]
        if nominal.velocity_offset is not None:
            g = g + nominal.velocity_offset[j, self.joint(col), i]
        G = np.einsum("rk,krz->rz", h_rows, nominal.SA[:, i, :])
        f = self._col_factor[col]
        G *= f[:, None]
        return G, self._col_h[col] - f * g

    def at_start(self, qd: np.ndarray) -> VelocityBound:
        """This step's bound: a joint already faster than the margined bound (but within
        its limit) keeps its own speed as the bound, as a joint inside its margin does
        (:meth:`refgov.governor.refinement.Refiner.start_step`)."""
        limit = self.limit_rad_s
        speed = np.abs(qd)
        hi = np.where(speed > limit, self.hi, np.minimum(np.maximum(self.hi, speed), limit))
        if np.array_equal(hi, self.hi):
            return self
        return replace(self, hi=hi, lo=-hi)


def velocity_limits(
    limit_rad_s: np.ndarray, first_channel: int, margin: float = VELOCITY_MARGIN, model: int = 0
) -> VelocityBound:
    """|qdot| <= limit (1 - margin) on every joint, as channels ``first_channel + [0, n)``;
    a joint without a limit (inf) has no rows. ``model`` > 0: that vertex's speeds."""
    limit = np.asarray(limit_rad_s, dtype=float)
    n = limit.size
    bound = limit * (1.0 - margin)
    return VelocityBound(
        name="velocity" if model == 0 else f"velocity@{model}",
        channels=np.arange(n) + first_channel,
        lo=-bound,
        hi=bound.copy(),
        scale=np.where(np.isfinite(limit), limit, 1.0),
        limit_rad_s=limit.copy(),
    )


@dataclass(frozen=True)
class IncrementBound:
    """|dr_p| <= max_rad for every move p (box constraint on z)."""

    max_rad: float

    def box(self, nz: int) -> tuple[np.ndarray, np.ndarray]:
        """(G, h) of the box: [I; -I] z <= max (built once per size; read-only arrays)."""
        cache = self.__dict__.setdefault("_cache", {})
        if nz not in cache:
            eye = np.eye(nz)
            G, h = np.vstack([eye, -eye]), np.full(2 * nz, self.max_rad)
            G.setflags(write=False)
            h.setflags(write=False)
            cache[nz] = (G, h)
        return cache[nz]

    def broken(self, z: np.ndarray) -> np.ndarray:
        """Indices of the moves of ``z`` past the box (beyond FEASIBILITY_TOL)."""
        return np.nonzero(np.abs(z) > self.max_rad + FEASIBILITY_TOL)[0]
