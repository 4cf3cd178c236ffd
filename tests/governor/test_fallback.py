"""The closed-form step is exact: skipping the solver when the unconstrained minimiser is
feasible must not change the run (beyond the QP solver's tolerance)."""

from __future__ import annotations

import numpy as np
import pytest

from refgov.governor.solver import FEASIBILITY_TOL
from refgov.simulation import RunConfig, run
from refgov.supervisors import build_governor

# With the single-point prediction the QP is one convex problem per step: measured max
# |dq| 2e-6 rad (paper case) and 1e-6 rad (+30 % inertia) over 3 s, the QP backend's own
# tolerance (~1e-8 on the increments). With MPC-NSL the QP of a step is corrected at the
# plans it verifies, so the rows the closed-form candidate added change which plans are
# verified on the way, and the accepted plan moves within the verification's acceptance
# band (its room: 0.1 mrad of the joint margin, 0.01 % of a torque limit): measured
# 1.9e-4 rad (paper case), the references 1 mrad apart in the transient.
Q_TOL_RAD = {"point": 1e-4, "nsl": 1e-3}


@pytest.mark.parametrize("prediction", ["point", "nsl"])
@pytest.mark.parametrize(
    "settings", [{}, {"plant_inertia_scale": 1.3}], ids=["paper", "inertia+30"]
)
def test_closed_form_steps_do_not_change_the_run(settings, prediction):
    settings = {**settings, "prediction": prediction}
    shortcut = run(RunConfig("governor-constrained", duration_s=3.0, **settings))
    solver = run(
        RunConfig("governor-constrained", duration_s=3.0, extra={"closed_form": False}, **settings)
    )
    assert shortcut.metrics["governor"]["closed_form_steps"] > 10  # the shortcut is used
    assert solver.metrics["governor"]["closed_form_steps"] == 0
    assert np.abs(shortcut.q - solver.q).max() <= Q_TOL_RAD[prediction]
    for key in ("torque_violation_nm", "joint_violation_rad"):
        np.testing.assert_allclose(
            shortcut.metrics[key], solver.metrics[key], rtol=0, atol=1e-3, err_msg=key
        )


def test_a_candidate_violating_a_carried_row_is_not_taken():
    """Regression: rows already in the working set were not counted as violations, so a
    closed-form candidate that broke one of them was accepted (+30 % inertia: 387 N m)."""
    result = run(RunConfig("governor-constrained", plant_inertia_scale=1.3, duration_s=1.0))
    peak = np.asarray(result.metrics["peak_commanded_torque_nm"])
    limit = result.arm.torque_limits_nm
    # Each joint against its own limit. The governor has no margin for model error
    # (README, known limits): measured 253.5 / 35.3 N m against 225.2 / 36.4, i.e.
    # joint 1 12.6 % over, joint 2 within. 15 % bounds the model error's share.
    assert np.all(peak <= 1.15 * limit), (peak, limit)


class _Checked:
    """The scenario's governor, with every closed-form plan checked as it is taken."""

    plans: list[float]

    def __init__(self, config, arm, reference):
        self.gov = build_governor(config, arm, reference)
        self.plans = []

    def update(self, t_s, q, qd):
        out = self.gov.update(t_s, q, qd)
        plan = self.gov.last_plan
        if plan is not None and plan.how == "closed-form":
            self.plans.append(_worst_excess(self.gov, plan))
        return out

    def summary(self):
        return self.gov.summary()


def _worst_excess(gov, plan) -> float:
    """The plan's largest excess over the increment box and over every joint and torque
    row at every physics step of the horizon (scaled as the rows are; <= 0: kept)."""
    n = gov.arm.n
    box = float(np.abs(plan.z).max()) - gov.increment.max_rad
    Y = plan.prediction.outputs_by_step(plan.z)  # (m, ny, Np)
    Y[0, :n, 0] = Y[1, :n, 0]  # the current angle is no row: no reference changes it
    rows = [float(b.excess(Y.max(axis=0), Y.min(axis=0)).max()) for b in gov.bounds]
    return max([box, *rows])


@pytest.mark.parametrize(
    "settings",
    [
        {},
        {"plant_inertia_scale": 1.3},
        {"target_rad": (0.5, -2.9)},  # a long move to near q2's lower limit
        {"plant_inertia_scale": 1.3, "noise_q_rad": 1e-3, "noise_qd_rad_s": 1e-2},
    ],
    ids=["paper", "inertia+30", "q2-near-lo", "inertia+30-noise"],
)
def test_closed_form_plans_keep_every_row(settings):
    """A closed-form plan is taken only if it satisfies the increment box and every
    modelled row, whatever rows were carried from earlier steps."""
    result = run(RunConfig("governor-constrained", duration_s=3.0, **settings), supervisor=_Checked)
    plans = result.supervisor.plans
    assert len(plans) > 10  # the shortcut is used (measured 50-53 of 60 steps)
    assert max(plans) <= FEASIBILITY_TOL, max(plans)
