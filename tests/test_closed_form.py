"""The closed-form step is exact: skipping the solver when the unconstrained minimiser is
feasible must not change the run (beyond the QP solver's tolerance)."""

from __future__ import annotations

import numpy as np
import pytest

from refgov.simulation import RunConfig, run

# measured: max |dq| 2e-6 rad (paper case) and 1e-6 rad (+30 % inertia) over 3 s; the
# QP backend's own tolerance (~1e-8 on the increments) is what the runs differ by
Q_TOL_RAD = 1e-4


@pytest.mark.parametrize(
    "settings", [{}, {"plant_inertia_scale": 1.3}], ids=["paper", "inertia+30"]
)
def test_closed_form_steps_do_not_change_the_run(settings):
    shortcut = run(RunConfig("governor-constrained", duration_s=3.0, **settings))
    solver = run(
        RunConfig("governor-constrained", duration_s=3.0, extra={"closed_form": False}, **settings)
    )
    assert shortcut.metrics["governor"]["closed_form_steps"] > 10  # the shortcut is used
    assert solver.metrics["governor"]["closed_form_steps"] == 0
    assert np.abs(shortcut.q - solver.q).max() <= Q_TOL_RAD
    for key in ("torque_violation_nm", "joint_violation_rad"):
        np.testing.assert_allclose(
            shortcut.metrics[key], solver.metrics[key], rtol=0, atol=1e-3, err_msg=key
        )


def test_a_candidate_violating_a_carried_row_is_not_taken():
    """Regression: rows already in the working set were not counted as violations, so a
    closed-form candidate that broke one of them was accepted (+30 % inertia: 387 N m)."""
    result = run(RunConfig("governor-constrained", plant_inertia_scale=1.3, duration_s=1.0))
    assert max(result.metrics["peak_commanded_torque_nm"]) < 300.0
