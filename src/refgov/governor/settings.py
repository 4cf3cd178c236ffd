"""What defines a governor: :class:`GovernorSettings` (the paper's values are the defaults
for its arm)."""

from __future__ import annotations

from dataclasses import dataclass

from refgov.config import check_deadline_ms, check_prediction, check_work_budget
from refgov.errors import ConfigError
from refgov.governor.qp import check_weights
from refgov.pd import COULOMB_DEADBAND_RAD_S
from refgov.uncertainty import UncertaintySet

__all__ = ["GovernorSettings"]


@dataclass(frozen=True)
class GovernorSettings:
    """What defines a governor (the paper's values are the defaults for its arm).

    Attributes:
        sample_time_s: Ts.
        horizon: Np samples.
        control_horizon: Nu moves.
        psi, lam: (n,) weights on tracking error and on increments, per sample.
        max_increment_rad: the increment box |dr_p| <= max (the paper gives no value).
        constrained: joint and torque rows in the QP (scenario 4) or not (scenario 3).
        solver: qpsolvers backend.
        disturbance_gain: alpha in v <- v + alpha (x - x_pred); 0 disables v.
        closed_form: skip the solver when the unconstrained minimiser is feasible (exact:
            the QP is convex); such steps are counted in ``closed_form_steps``.
        prediction: ``"nsl"`` or ``"point"`` (see :data:`refgov.config.PREDICTIONS`).
        deadline_ms: real-time budget of one step, ms; None (default) for none.
        work_budget: units of work per step (:mod:`refgov.governor.budget`): the same
            code path as ``deadline_ms`` with a deterministic outcome; None for none.
        pd_mode, coulomb_deadband_rad_s: the PD layer's, for the simulation of the
            closed loop (:mod:`refgov.governor.simulate`).
        robust: the plants to keep the limits for (:class:`refgov.uncertainty.UncertaintySet`);
            None (default): the nominal governor.
    """

    sample_time_s: float = 0.05
    horizon: int = 60
    control_horizon: int = 4
    psi: tuple[float, ...] = (18.0, 3.0)
    lam: tuple[float, ...] = (0.003, 0.01)
    max_increment_rad: float = 1.0
    constrained: bool = True
    solver: str = "clarabel"
    disturbance_gain: float = 0.0
    closed_form: bool = True
    prediction: str = "nsl"
    deadline_ms: float | None = None
    work_budget: int | None = None
    pd_mode: str = "physics"
    coulomb_deadband_rad_s: float = COULOMB_DEADBAND_RAD_S
    robust: UncertaintySet | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.disturbance_gain <= 1.0:
            raise ConfigError(
                f"disturbance gain {self.disturbance_gain!r}: expected a number in [0, 1]"
            )
        check_prediction(self.prediction)
        check_deadline_ms(self.deadline_ms)
        check_work_budget(self.work_budget)
        check_weights(self.psi, self.lam)
