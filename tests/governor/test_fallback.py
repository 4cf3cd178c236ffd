"""The fallback chain (refgov.governor.fallback): what a step applies when its QPs fail,
and the closed-form shortcut.

* every solve failing holds the reference; failures after k calls shift the previous
  plan; a governor that raises leaves no callback installed;
* the closed-form step is exact: skipping the solver when the unconstrained minimiser is
  feasible does not change the run (beyond the QP solver's tolerance), and a candidate
  that breaks a carried row is not taken.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from helpers.governor import event_counts, failed_qp, governor_with
from helpers.paper import SAMPLE_S
from refgov.governor.solver import (
    FEASIBILITY_TOL,
    solve_qp,
)
from refgov.simulation import RunConfig, run
from refgov.supervisors import build_governor

# ------------------------------------------------------------------------- failed QPs


def test_every_solve_fails_holds_reference():
    calls = []

    def failing(P, q, G, h, solver):
        calls.append(solver)
        return failed_qp(solver)

    initial = (0.3, -0.5)
    config = RunConfig("governor-constrained", initial_rad=initial, duration_s=0.5)
    result = run(config, supervisor=governor_with(failing))
    gov = result.supervisor
    steps = 10
    assert len(gov.t_log) == steps
    # every step walks the same chain of QP stages (hard, ..., soft), each failing once
    assert len(calls) % steps == 0 and len(calls) // steps >= 2, len(calls)
    expected = []
    for t in gov.t_log:
        expected += [(t, "qp_failed"), (t, "hold")]
    assert [(t, kind) for t, kind, _ in gov.events] == expected
    assert all(detail for _, _, detail in gov.events)
    summary = gov.summary()
    # at least the hard QP of every step failed, at most every attempt is counted
    assert steps <= summary["qp_failures"] <= len(calls)
    assert summary["fallbacks"] == {"hold": steps}
    # r held at the initial rest position: the arm never moves
    assert np.all(result.q_ref == np.asarray(initial))
    assert np.all(result.q == np.asarray(initial))
    assert mujoco.get_mjcb_control() is None


def test_failures_after_k_calls_shift_previous_plan(runs):
    K = 30
    holder = {}
    calls: list[int] = []  # governor step of each call
    good: dict[int, np.ndarray] = {}  # step -> x of its last successful solve

    def flaky(P, q, G, h, solver):
        step = len(holder["gov"].t_log)
        calls.append(step)
        if len(calls) > K:
            return failed_qp(solver)
        result = solve_qp(P, q, G, h, solver)
        if result.found:
            good[step] = result.x.copy()
        return result

    # every step must reach the solver: switch off the closed-form shortcut
    config = RunConfig("governor-constrained", duration_s=1.0, extra={"closed_form": False})
    reference = run(config)  # unpatched
    result = run(config, supervisor=governor_with(flaky, holder))
    gov = holder["gov"]
    n, Nu = 2, config.control_horizon
    first_bad = calls[K]  # the step during which the first forced failure happened
    assert 1 <= first_bad < 20, "K must leave good steps before and failing steps after"

    # up to the first failure the run is the unpatched one, bit for bit
    k = first_bad * round(SAMPLE_S / result.arm.timestep_s)
    np.testing.assert_array_equal(result.q[: k + 1], reference.q[: k + 1])
    t_bad = gov.t_log[first_bad]
    assert [e for e in gov.events if e[0] < t_bad] == [
        e for e in reference.supervisor.events if e[0] < t_bad
    ]

    # from then on: every step fails both QPs and shifts the previous plan
    failing_steps = len(gov.t_log) - first_bad
    late = [(t, kind) for t, kind, _ in gov.events if t >= t_bad]
    expected = []
    for t in gov.t_log[first_bad:]:
        expected += [(t, "qp_failed"), (t, "shifted")]
    assert late == expected
    summary = gov.summary()
    counts = event_counts(gov.events)
    assert summary["fallbacks"].get("shifted", 0) == counts["shifted"] == failing_steps
    # the paper's case itself never fails a QP (measured), so every failure is forced:
    # at least one per failing step (its hard QP), at most every forced call
    assert reference.metrics["governor"]["qp_failures"] == 0
    assert failing_steps <= summary["qp_failures"] <= len(calls) - K

    # the shifted plan: increments dr_1, dr_2, ... of the last good plan, then zeros
    z_last = good[first_bad - 1][: n * Nu].reshape(Nu, n)
    r = np.asarray(gov.r_log)
    for p, step in enumerate(range(first_bad, len(gov.t_log)), start=1):
        expected_dr = z_last[p] if p < Nu else np.zeros(n)
        np.testing.assert_allclose(r[step] - r[step - 1], expected_dr, rtol=0, atol=1e-12)


def test_callback_removed_when_governor_raises():
    def broken(P, q, G, h, solver):
        raise RuntimeError("solver exploded (test)")

    with pytest.raises(RuntimeError, match="solver exploded"):
        run(RunConfig("governor-constrained", duration_s=0.2), supervisor=governor_with(broken))
    assert mujoco.get_mjcb_control() is None


# -------------------------------------------------------------------- the closed form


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
