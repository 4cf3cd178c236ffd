"""MPC-NSL (refgov.governor.free_response and the governor's verification): the
constraints hold for any motion on the nominal plant, in bounded work.

* a hypothesis property over random starts and targets (elbow swings from one side of
  its range to the other included): zero commanded-torque violation, no joint beyond
  its limit, settled within 1 deg of the admissible target after 4 s;
* the single-point linearisation (``prediction="point"``) breaks the torque limit on such
  a swing, MPC-NSL does not;
* the free response is the nonlinear model's where it was evaluated, and the applied
  sample is the nonlinear model's at every physics step after verification;
* bounded work: QP size and solves per step are capped, the soft QP is sparse, and the
  optional real-time budget (``deadline_ms``) stops a step and is counted.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings

import refgov.governor.fallback as fallback_module
import refgov.supervisors as supervisors_module
from helpers import PAPER_HI_RAD, PAPER_LO_RAD, governor_with, motions
from refgov.errors import ConfigError
from refgov.governor.free_response import FreeResponse, nominal_plan
from refgov.governor.linearization import Linearizer
from refgov.governor.prediction import predict
from refgov.governor.refinement import MAX_ROWS
from refgov.governor.solver import solve_qp
from refgov.recording.traces import governor_trace
from refgov.simulation import RunConfig, run

TORQUE_TOL_NM = 1e-6
JOINT_TOL_RAD = 1e-6
SETTLED_RAD = math.radians(1.0)

# the reproduction: an elbow swing from -2.6 rad to beyond +2.97 rad, where the
# single-point prediction commanded 251.5 N m on joint 1 (26.3 over its 225.2 N m)
SWING = {"target_rad": (0.49, 3.248), "initial_rad": (0.655, -2.601)}


def _check_nominal_run(result) -> None:
    m = result.metrics
    limit = np.asarray(m["torque_limit_nm"])
    over = np.abs(result.tau_cmd).max(axis=0) - limit
    assert np.all(over <= TORQUE_TOL_NM), f"commanded torque over its limit by {over} N m"
    lim = result.arm.joint_limits_rad
    assert np.all(result.q <= lim[:, 1] + JOINT_TOL_RAD), result.q.max(axis=0)
    assert np.all(result.q >= lim[:, 0] - JOINT_TOL_RAD), result.q.min(axis=0)
    error = np.abs(m["final_admissible_error_rad"])
    assert np.all(error <= SETTLED_RAD), f"final error {error} rad from the admissible target"
    assert not m["diverged"]
    assert m["governor"]["refinement_cap_steps"] == 0
    assert m["governor"]["fallbacks"] == {}


LO, HI = PAPER_LO_RAD, PAPER_HI_RAD


@settings(
    max_examples=40,  # a 15 % failure rate goes unseen with probability 0.85^40 = 0.15 %
    deadline=None,
    derandomize=True,  # the same cases every run
    suppress_health_check=[HealthCheck.too_slow],
)
@given(motions())
def test_constraints_hold_for_any_motion(motion):
    initial, target = motion
    result = run(
        RunConfig("governor-constrained", target_rad=target, initial_rad=initial, duration_s=4.0)
    )
    _check_nominal_run(result)


@pytest.mark.parametrize(
    ("initial", "target"),
    [((HI[0], 0.0), (1.25, 1.0)), ((HI[0], -2.5), (1.05, 3.0)), ((0.3, LO[1]), (0.5, -3.2))],
)
def test_a_start_on_a_limit_is_brought_inside(initial, target):
    """An arm started exactly on a limit, in its stiction band, with the elbow's
    reaction on it: it creeps at most 10 um past (measured 5.3 um); once past, the
    governor brings it back inside, and it ends inside its limits."""
    result = run(
        RunConfig("governor-constrained", target_rad=target, initial_rad=initial, duration_s=4.0)
    )
    lim = result.arm.joint_limits_rad
    over = np.maximum(result.q - lim[:, 1], lim[:, 0] - result.q)
    assert over.max() <= 1e-5, over.max(axis=0)
    final = np.maximum(result.q[-1] - lim[:, 1], lim[:, 0] - result.q[-1])
    assert np.all(final <= 0.0), final
    assert max(result.metrics["torque_violation_nm"]) == 0.0


def test_point_linearisation_breaks_the_torque_limit_on_a_swing_nsl_does_not():
    point = run(RunConfig("governor-constrained", duration_s=2.0, prediction="point", **SWING))
    nsl = run(RunConfig("governor-constrained", duration_s=2.0, **SWING))
    # measured: 26.3 N m over on joint 1 with the single point, none with MPC-NSL
    assert point.metrics["torque_violation_nm"][0] > 10.0
    assert max(nsl.metrics["torque_violation_nm"]) == 0.0
    assert nsl.metrics["governor"]["prediction"] == "nsl"
    assert point.metrics["governor"]["prediction"] == "point"
    assert point.metrics["governor"]["nsl"] is None
    # what the nonlinear free response saw that the point model did not
    assert nsl.metrics["governor"]["nsl"]["point_gap_nm"][0] > 10.0


# ------------------------------------------------------------ the free response itself


@pytest.fixture(scope="module")
def moving(arm):
    """A prediction at a fast elbow state with the nominal plan of a real run's step."""
    result = run(RunConfig("governor-constrained", duration_s=0.2, **SWING), arm)
    gov = result.supervisor
    k = 3 * 50  # the fourth sample: the elbow near 13 rad/s
    x = np.concatenate((result.q[k], result.qd[k]))
    r_prev = np.asarray(gov.r_log[2])
    z_nominal = nominal_plan(gov.last_plan.z, 2, 8)
    kp, kd = np.array([450.0, 60.0]), np.array([10.0, 0.7])
    linearizer = Linearizer(arm, kp, kd)
    lin = linearizer.linearize(x, r_prev)
    prediction = predict(
        lin, x0=x, r_prev=r_prev, v=np.zeros(4), substeps=50, horizon=60, control_horizon=4
    )
    return linearizer, lin, prediction, z_nominal, x


def test_free_response_is_nonlinear_where_evaluated(moving):
    linearizer, lin, prediction, z_nom, x = moving
    assert abs(x[3]) > 5.0  # the elbow is moving fast: the case that needs it
    point_y = prediction.outputs_by_step(z_nom)  # before: one linearisation
    fr = FreeResponse(linearizer, np.array([1e-9, 1e-9]))  # evaluate wherever it matters
    info = fr.apply(prediction, lin, z_nom)
    assert len(info.segment_starts) > 1 and info.segment_starts[0] == 0
    assert info.evaluations > 0
    xa = prediction.augmented(z_nom)
    y = prediction.outputs_by_step(z_nom, xa)
    # at the start of every sample (j = 0) the nominal states, and the torque there
    states = np.empty((prediction.horizon, 4))
    for i in range(prediction.horizon):
        states[i] = np.dot(prediction.Zj[0], xa[:, i])
    refs = xa[4:6, :-1].T
    exact = linearizer.torques(states, refs)
    # where a correction was made it makes the torque the nonlinear model's (rounding
    # only: measured 1e-12 N m); the point model was off by up to tens of N m there
    corrected = np.abs(prediction.offset[0, 2:, :]).max(axis=0) > 0
    assert corrected.sum() > 10
    gap = np.abs(y[0, 2:, corrected] - exact[corrected]).max()
    assert gap <= 1e-8, gap
    point_gap = np.abs(point_y[0, 2:, corrected] - exact[corrected]).max()
    assert point_gap > 1.0, point_gap
    # the angles are untouched (they are states of the linear model): rounding only
    np.testing.assert_allclose(y[:, :2, :], point_y[:, :2, :], rtol=0, atol=1e-12)


def test_verification_makes_the_applied_sample_the_plants(arm):
    """The sample a plan applies is checked on the nonlinear closed loop; where it comes
    near a bound it is simulated, and then the model of that sample is what the plant
    does: the plant's commanded torque (its Coulomb term aside) and joint angles over the
    next Ts equal the verified model's."""
    # 0.2 s: the last plan (t = 0.15 s) is the first one's near-limit elbow swing, and
    # its whole sample (physics steps 150..199) is simulated by the run
    for duration in (0.05, 1.0):
        result = run(RunConfig("governor-constrained", duration_s=duration, **SWING), arm)
        gov = result.supervisor
        plan = gov.last_plan
        xa = plan.prediction.augmented(plan.z)
        _, y = plan.prediction.first_sample(xa)
        k = len(result.t) - 50
        qd = result.qd[k:]
        coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
        gap_tau = np.abs(result.tau_cmd[k:] - coulomb - y[:, 2:]).max()
        gap_q = np.abs(result.q[k:] - y[:, :2]).max()
        assert gov.simulator.calls > 0
        # bit for bit but for the constraint solver's warm start (measured 6e-17 N m)
        assert gap_tau <= 1e-9, (duration, gap_tau)
        assert gap_q <= 1e-12, (duration, gap_q)


def test_verification_leaves_a_sample_far_from_the_bounds_to_the_model(arm):
    """Far from every bound the friction (the model's one unmodelled force) cannot carry
    a sample over: no simulation, and the model is then off by no more than the bound
    on that friction says (measured: 0.6 N m against a 6.8 N m bound)."""
    result = run(RunConfig("governor-constrained", duration_s=0.35, **SWING), arm)
    gov = result.supervisor
    plan = gov.last_plan
    xa = plan.prediction.augmented(plan.z)
    _, y = plan.prediction.first_sample(xa)
    k = len(result.t) - 50
    qd = result.qd[k:]
    coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
    gap = np.abs(result.tau_cmd[k:] - coulomb - y[:, 2:]).max(axis=0)
    ctx = gov.last_step
    assert not gov.verifier.near_bounds(ctx, y)
    dq, dtau = ctx.friction_by[1][:2]
    assert np.all(gap <= dtau), (gap, dtau)
    assert np.all(np.abs(result.q[k:] - y[:, :2]).max(axis=0) <= dq)
    assert np.any(gap > 1e-3)  # the model really is off there (no simulation)


def test_same_config_same_run(arm):
    a = run(RunConfig("governor-constrained", duration_s=1.0, **SWING), arm)
    b = run(RunConfig("governor-constrained", duration_s=1.0, **SWING), arm)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau_cmd, b.tau_cmd)
    assert (
        a.metrics["governor"]["nsl"]["evaluations"] == b.metrics["governor"]["nsl"]["evaluations"]
    )


# ------------------------------------------------------------------ bounded work


def test_work_per_step_is_bounded():
    """The issue's 1.1 s step: a soft-QP fallback with 182 slacks, dense, 245 ms per
    clarabel solve. Now every QP is within the row cap, a step never exceeds the solve
    cap, and the soft QP is sparse."""
    sizes: list[tuple[int, int, bool]] = []
    holder = {}

    def counting(P, q, G, h, solver):
        sizes.append((len(holder["gov"].t_log), G.shape[0], sp.issparse(G)))
        return solve_qp(P, q, G, h, solver)

    config = RunConfig(
        "governor-constrained",
        target_rad=(-0.64, 2.822),
        initial_rad=(0.197, -2.72),
        duration_s=1.0,
        prediction="point",  # the prediction that needed the soft fallback
    )
    result = run(config, supervisor=governor_with(counting, holder))
    gov = holder["gov"]
    assert gov.summary()["fallbacks"].get("soft", 0) >= 1  # the fallback was exercised
    per_step: dict[int, int] = {}
    for step, rows, _ in sizes:
        per_step[step] = per_step.get(step, 0) + 1
        assert rows <= MAX_ROWS * 2 + 2 * 8  # output rows (+ their slacks) and the box
    assert max(per_step.values()) <= fallback_module.MAX_SOLVES
    soft = [sparse for _, rows, sparse in sizes if sparse]
    assert soft, "the soft stage's QP is built sparse"
    assert result.metrics["governor"]["steps"] == 20


def test_a_tiny_deadline_applies_the_certified_plan_and_is_counted():
    """A budget of 1 us is spent before any unit but a step's first: no plan is ever
    ready, every step applies the certified plan (holding the initial pose), each is
    counted, and each step's planning is left unfinished."""
    config = RunConfig("governor-constrained", duration_s=1.0, deadline_ms=1e-3)
    result = run(config)
    gov = result.metrics["governor"]
    assert gov["deadline_steps"] == gov["steps"] == gov["held_steps"] == 20
    assert gov["deadline_overruns"] == 20 and gov["overrun_ms"]["max"] > 0.0
    assert gov["uncertified_steps"] == 0 and gov["deadline_ms"] == 1e-3
    np.testing.assert_array_equal(result.q_ref, np.zeros_like(result.q_ref))
    assert max(result.metrics["torque_violation_nm"]) == 0.0
    assert mujoco.get_mjcb_control() is None


def test_no_deadline_by_default():
    result = run(RunConfig("governor-constrained", duration_s=0.5))
    gov = result.metrics["governor"]
    assert gov["deadline_ms"] is None and gov["deadline_steps"] == 0


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("prediction", "bogus", "prediction 'bogus': expected 'nsl' or 'point'"),
        ("deadline_ms", -1.0, "deadline -1.0 ms: expected a positive time in ms"),
        ("deadline_ms", float("nan"), "deadline nan ms"),
    ],
)
def test_bad_prediction_settings_are_refused(field, value, match):
    with pytest.raises(ConfigError, match=match):
        RunConfig("governor-constrained", **{field: value})


# ------------------------------------------------------------------------------ CLI


def test_cli_prediction_and_deadline(tmp_path, capsys):
    from helpers import call

    out = tmp_path / "point"
    code, stdout, _ = call(
        [
            "run",
            "governor-constrained",
            "--prediction",
            "point",
            "--target=0.49,3.248",
            "--initial=0.655,-2.601",
            "--duration",
            "1",
            "--deadline-ms",
            "50",
            "--no-recording",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0, stdout
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    config = json.loads((out / "config.json").read_text())
    assert metrics["governor"]["prediction"] == "point" == config["prediction"]
    assert metrics["governor"]["deadline_ms"] == 50.0 == config["deadline_ms"]
    assert metrics["torque_violation_nm"][0] > 10.0  # the swing breaks the point model


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--deadline-ms", "abc"], "refgov: error: --deadline-ms 'abc': expected a number\n"),
        (["--deadline-ms", "0"], "error: deadline 0.0 ms: expected a positive time in ms\n"),
        (["--prediction", "exact"], "invalid choice: 'exact'"),
    ],
)
def test_cli_bad_prediction_settings_exit_2(argv, message, tmp_path, capsys):
    from helpers import call

    out = tmp_path / "bad"
    code, _, err = call(["run", "governor-constrained", *argv, "--out", out], capsys)
    assert code == 2
    assert err.count("\n") == 1 and message in err
    assert not out.exists()


def test_cli_warns_of_fallbacks(tmp_path, capsys, monkeypatch):
    """A run that completes on fallbacks is never silent: one warning line on stderr."""
    from helpers import call
    from refgov.governor.solver import QPResult

    def failing(P, q, G, h, solver):
        return QPResult(False, "forced failure (test)", None, 0.0, solver)

    monkeypatch.setattr(supervisors_module, "build_governor", governor_with(failing))
    out = tmp_path / "held"
    code, _, err = call(
        ["run", "governor-constrained", "--duration", "0.5", "--no-recording", "--out", out],
        capsys,
    )
    assert code == 0
    assert err == (
        f"refgov: warning: governor fallbacks {{'hold': 10}} in 10 steps "
        f"(see {out / 'metrics.json'}, 'events')\n"
    )


# ------------------------------------------------------------------------ recording


def _entity_rows(path) -> dict[str, int]:
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_recording_shows_what_mpc_nsl_added(tmp_path, arm):
    from refgov.rundir import save

    result = run(RunConfig("governor-constrained", duration_s=1.0, **SWING), arm)
    out = save(result, tmp_path / "nsl")
    rows = _entity_rows(out / "recording.rrd")
    steps = result.metrics["governor"]["steps"]
    for joint in ("shoulder", "elbow"):
        assert rows[f"/governor/nsl/{joint}/point_gap"] == steps
        assert rows[f"/governor/nsl/{joint}/correction"] == steps
        assert rows[f"/governor/prediction/{joint}/relinearized"] == steps
    assert rows["/governor/nsl/segments"] == rows["/governor/nsl/simulated"] == steps
    trace = governor_trace(result.supervisor)
    # the swing is relinearised along its way, and its near-limit samples simulated
    assert trace.nsl.relinearized.any() and trace.nsl.simulated.any()
    assert trace.nsl.point_gap_nm.max() > 10.0  # what the single point missed, N m
    point = run(RunConfig("governor-constrained", duration_s=1.0, prediction="point", **SWING), arm)
    rows = _entity_rows(save(point, tmp_path / "point") / "recording.rrd")
    assert not any(path.startswith("/governor/nsl") for path in rows)
