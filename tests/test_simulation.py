"""Runs end to end: determinism, array contract, saturation, the callback, metrics,
and the desired trajectories."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import refgov.plant
from refgov import metrics
from refgov.errors import ConfigError
from refgov.plant import control_callback
from refgov.reference import Quintic, Step
from refgov.simulation import RunConfig, run

H = 0.001  # the model's physics step, s
TS = 0.05  # the paper's sampling time, s
ARRAY_KEYS = ("t", "q", "qd", "q_ref", "tau_cmd", "tau_applied", "target")


# ------------------------------------------------------------------ determinism


@pytest.mark.parametrize(
    "config",
    [
        RunConfig("pd-saturated", duration_s=1.0),
        RunConfig("pd-unconstrained", duration_s=1.0, reference="quintic", quintic_time_s=0.6),
    ],
    ids=["saturated-step", "unconstrained-quintic"],
)
def test_same_config_gives_bitwise_identical_arrays(config):
    first, second = run(config).arrays(), run(config).arrays()
    assert set(first) == set(ARRAY_KEYS) == set(second)
    for key in ARRAY_KEYS:
        assert first[key].dtype == second[key].dtype == np.float64
        assert np.array_equal(first[key], second[key]), key


# --------------------------------------------------------------- array contract


def test_array_shapes_time_grid_and_finiteness(paper_step):
    steps = round(5.0 / H)
    arrays = paper_step.arrays()
    assert arrays["t"].shape == (steps,)
    for key in ARRAY_KEYS[1:]:
        assert arrays[key].shape == (steps, 2), key
    for key, value in arrays.items():
        assert np.all(np.isfinite(value)), key
    np.testing.assert_array_equal(arrays["t"], np.arange(steps) * H)
    assert paper_step.t[1] - paper_step.t[0] == pytest.approx(paper_step.arm.timestep_s)


def test_odd_duration_rounds_to_whole_steps():
    result = run(RunConfig("pd-unconstrained", duration_s=0.123))
    assert result.t.shape == (123,)
    assert result.q.shape == (123, 2)


def test_starts_at_rest_at_initial_and_step_target(paper_step):
    np.testing.assert_array_equal(paper_step.q[0], [0.0, 0.0])
    np.testing.assert_array_equal(paper_step.qd[0], [0.0, 0.0])
    np.testing.assert_array_equal(paper_step.target, np.ones((len(paper_step.t), 2)))
    np.testing.assert_array_equal(paper_step.q_ref, np.ones((len(paper_step.t), 2)))


def test_reference_is_sampled_every_ts_and_held():
    config = RunConfig(
        "pd-unconstrained",
        target_rad=(0.4, -0.6),
        duration_s=1.0,
        reference="quintic",
        quintic_time_s=0.8,
    )
    result = run(config)
    quintic = Quintic(np.zeros(2), np.array([0.4, -0.6]), 0.8)
    n_sub = round(TS / H)
    for k in range(len(result.t)):
        held_at = (k // n_sub) * n_sub * H
        np.testing.assert_array_equal(result.q_ref[k], quintic.sample(held_at)[0])
    np.testing.assert_allclose(result.target, quintic.positions(result.t), rtol=0, atol=1e-15)


def test_applied_equals_commanded_without_saturation(paper_step):
    limits = paper_step.arm.torque_limits_nm
    # the paper's step commands far more than the limits: the test is not vacuous
    assert np.all(np.abs(paper_step.tau_cmd).max(axis=0) > limits)
    np.testing.assert_allclose(paper_step.tau_applied, paper_step.tau_cmd, rtol=0, atol=1e-9)


def test_applied_is_clipped_command_with_saturation():
    result = run(RunConfig("pd-saturated", duration_s=1.0))
    limits = result.arm.torque_limits_nm
    over = np.abs(result.tau_cmd) > limits
    assert over[:, 0].any() and over[:, 1].any()
    assert (~over[:, 0]).any() and (~over[:, 1]).any()
    np.testing.assert_allclose(
        result.tau_applied, np.clip(result.tau_cmd, -limits, limits), rtol=0, atol=1e-9
    )
    assert np.all(np.abs(result.tau_applied) <= limits + 1e-9)
    m = result.metrics
    np.testing.assert_allclose(m["peak_applied_torque_nm"], limits, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        m["torque_violation_nm"], np.abs(result.tau_cmd).max(axis=0) - limits, rtol=0, atol=1e-9
    )


def test_any_target_from_any_initial_rest_position():
    initial, goal = np.array([0.5, -1.0]), np.array([0.2, 0.3])
    result = run(RunConfig("pd-unconstrained", initial_rad=tuple(initial), target_rad=tuple(goal)))
    np.testing.assert_array_equal(result.q[0], initial)
    np.testing.assert_array_equal(result.qd[0], [0.0, 0.0])
    np.testing.assert_array_equal(result.target, np.tile(goal, (len(result.t), 1)))
    m = result.metrics
    assert m["initial_rad"] == initial.tolist()
    assert m["target_rad"] == goal.tolist()
    assert abs(m["final_error_rad"][0]) < 1e-3
    # joint 1 travels downwards: its overshoot is measured below the goal
    assert m["overshoot_deg"][0] == pytest.approx(
        np.degrees(max(0.0, (goal[0] - result.q[:, 0]).max())), abs=1e-12
    )
    assert m["overshoot_deg"][0] > 0.0


def test_wrong_joint_count_is_a_config_error():
    with pytest.raises(ConfigError, match="3 angles"):
        run(RunConfig("pd-unconstrained", target_rad=(1.0, 1.0, 1.0), duration_s=0.1))
    with pytest.raises(ConfigError, match=r"kp=\[1.0, 2.0, 3.0\].*expected 2 values"):
        run(RunConfig("pd-unconstrained", kp=(1.0, 2.0, 3.0), duration_s=0.1))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "nope"},
        {"duration_s": 0.0},
        {"duration_s": -1.0},
        {"duration_s": float("nan")},
        {"target_rad": (1.0, float("inf"))},
        {"reference": "ramp"},
        {"pd_mode": "fast"},
    ],
)
def test_run_config_validation(kwargs):
    with pytest.raises(ConfigError):
        RunConfig(**kwargs)


# ---------------------------------------------------------------- the callback


def test_run_does_not_leak_the_callback():
    run(RunConfig("pd-unconstrained", duration_s=0.05))
    assert mujoco.get_mjcb_control() is None


def test_callback_restored_when_the_loop_raises(monkeypatch):
    original = refgov.plant.Plant.step
    calls = {"n": 0}

    def failing_step(self):
        calls["n"] += 1
        if calls["n"] > 20:
            # the PD callback is live inside the loop
            assert mujoco.get_mjcb_control() is not None
            raise RuntimeError("injected failure")
        original(self)

    monkeypatch.setattr(refgov.plant.Plant, "step", failing_step)
    with pytest.raises(RuntimeError, match="injected failure"):
        run(RunConfig("pd-unconstrained", duration_s=0.5))
    assert calls["n"] == 21
    assert mujoco.get_mjcb_control() is None


def test_control_callback_restores_a_previous_callback():
    def previous(model, data):
        pass

    def mine(model, data):
        pass

    mujoco.set_mjcb_control(previous)
    try:
        with control_callback(mine):
            assert mujoco.get_mjcb_control() is mine
        assert mujoco.get_mjcb_control() is previous
        with pytest.raises(KeyError), control_callback(mine):
            raise KeyError("boom")
        assert mujoco.get_mjcb_control() is previous
    finally:
        mujoco.set_mjcb_control(None)


# ------------------------------------------------------------- paper's metrics


def test_paper_step_overshoots_and_violates_joint_1_limit(paper_step):
    m = paper_step.metrics
    assert m["diverged"] is False
    assert m["overshoot_deg"][0] > 0.0 and m["overshoot_deg"][1] > 0.0
    assert m["joint_violation_rad"][0] > 0.0
    assert m["q_max_rad"][0] > np.deg2rad(60.0)
    # the metrics are those of the arrays
    q = paper_step.q
    np.testing.assert_array_equal(m["q_max_rad"], q.max(axis=0))
    np.testing.assert_array_equal(m["q_min_rad"], q.min(axis=0))
    np.testing.assert_allclose(
        m["overshoot_deg"], np.degrees(np.maximum(q.max(axis=0) - 1.0, 0)), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        m["joint_violation_rad"][0], q[:, 0].max() - np.deg2rad(60.0), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(m["final_error_rad"], 1.0 - q[-1], rtol=0, atol=0)
    np.testing.assert_allclose(
        m["peak_commanded_torque_nm"], np.abs(paper_step.tau_cmd).max(axis=0), rtol=0, atol=0
    )


# ------------------------------------------------------ metrics on hand arrays


def test_overshoot_rad_hand_made():
    q = np.array([[0.0, 0.0, 0.3], [0.5, -0.5, 0.1], [1.2, -1.1, 0.4], [1.0, -0.9, 0.3]])
    initial = np.array([0.0, 0.0, 0.3])
    goal = np.array([1.0, -1.0, 0.3])  # up, down, no step
    np.testing.assert_allclose(
        metrics.overshoot_rad(q, initial, goal), [0.2, 0.1, 0.2], rtol=0, atol=1e-12
    )
    # never past the goal: 0, not negative
    np.testing.assert_array_equal(
        metrics.overshoot_rad(q[:2, :2], initial[:2], goal[:2]), [0.0, 0.0]
    )


def test_settling_time_hand_made():
    t = np.arange(6) * 0.1
    q = np.array(
        [
            [0.0, 0.0, 1.0],
            [0.5, 0.9, 1.0],
            [1.1, 0.99, 1.0],
            [0.99, 1.0, 1.0],
            [1.01, 1.0, 1.0],
            [1.0, 0.5, 1.0],
        ]
    )
    initial = np.array([0.0, 0.0, 1.0])
    goal = np.ones(3)
    # joint 1: last outside the 2 % band at t = 0.2 -> settled at 0.3; joint 2: the last
    # sample is outside -> None; joint 3: no step, inside the 1 mrad floor from the start
    assert metrics.settling_time_s(t, q, initial, goal) == [pytest.approx(0.3), None, 0.0]


def test_joint_violation_hand_made():
    limits = np.array([[-0.5, 1.0], [-2.0, 2.0], [0.0, 1.0]])
    q = np.array([[-0.7, 0.0, 0.2], [1.3, 1.0, 0.8]])
    np.testing.assert_allclose(
        metrics.joint_violation_rad(q, limits), [0.3, 0.0, 0.0], rtol=0, atol=1e-12
    )


def test_torque_violation_hand_made():
    limits = np.array([225.2, 36.4])
    tau = np.array([[100.0, -40.0], [-300.0, 10.0], [225.2, 36.4]])
    np.testing.assert_allclose(
        metrics.torque_violation_nm(tau, limits), [300.0 - 225.2, 40.0 - 36.4], rtol=0, atol=1e-12
    )
    np.testing.assert_array_equal(metrics.torque_violation_nm(tau[2:], limits), [0.0, 0.0])


def test_iae_hand_made():
    t = np.array([0.0, 0.5, 1.0, 1.5])
    q = np.array([[0.0, 1.0], [0.5, 1.0], [1.0, 1.0], [1.0, 2.0]])
    target = np.ones((4, 2))
    # rectangle rule, each sample weighted by the step to the next (last by the previous)
    np.testing.assert_allclose(
        metrics.iae_rad_s(t, q, target), [0.5 * (1.0 + 0.5), 0.5 * 1.0], rtol=0, atol=1e-12
    )


# ------------------------------------------------------------ desired trajectories


def test_quintic_boundary_conditions_and_midpoint():
    initial = np.array([0.2, -1.0])
    goal = np.array([1.1, 0.5])
    duration = 1.7
    quintic = Quintic(initial, goal, duration)
    for t_s, q_expected in ((0.0, initial), (duration, goal)):
        q, qd, qdd = quintic.sample(t_s)
        np.testing.assert_allclose(q, q_expected, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(qd, [0.0, 0.0])
        np.testing.assert_array_equal(qdd, [0.0, 0.0])
    # before the start and after the end it rests
    np.testing.assert_allclose(quintic.sample(-0.3)[0], initial, rtol=0, atol=0)
    np.testing.assert_allclose(quintic.sample(duration + 5)[0], goal, rtol=0, atol=0)
    q_mid, qd_mid, qdd_mid = quintic.sample(duration / 2)
    np.testing.assert_allclose(q_mid, (initial + goal) / 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(qd_mid, 15 / 8 * (goal - initial) / duration, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qdd_mid, 0.0, rtol=0, atol=1e-12)
    # velocity and acceleration approach zero continuously at the ends
    for t_s in (1e-4, duration - 1e-4):
        _, qd, qdd = quintic.sample(t_s)
        assert np.all(np.abs(qd) < 1e-6) and np.all(np.abs(qdd) < 1e-1)


def test_quintic_derivatives_are_consistent():
    quintic = Quintic(np.array([0.0, 0.3]), np.array([1.0, -0.7]), 2.0)
    eps = 1e-5
    for t_s in np.linspace(0.05, 1.95, 17):
        q_plus, qd_plus, _ = quintic.sample(t_s + eps)
        q_minus, qd_minus, _ = quintic.sample(t_s - eps)
        _, qd, qdd = quintic.sample(t_s)
        np.testing.assert_allclose((q_plus - q_minus) / (2 * eps), qd, rtol=0, atol=1e-8)
        np.testing.assert_allclose((qd_plus - qd_minus) / (2 * eps), qdd, rtol=0, atol=1e-6)
        np.testing.assert_allclose(
            quintic.positions(np.array([t_s]))[0], quintic.sample(t_s)[0], rtol=0, atol=1e-15
        )


def test_step_reference():
    step = Step(np.array([0.1, 0.2]), np.array([1.0, 1.0]))
    q, qd, qdd = step.sample(0.0)
    np.testing.assert_array_equal(q, [1.0, 1.0])
    np.testing.assert_array_equal(qd, [0.0, 0.0])
    np.testing.assert_array_equal(qdd, [0.0, 0.0])
    np.testing.assert_array_equal(step.sample(-0.01)[0], [0.1, 0.2])
    np.testing.assert_array_equal(
        step.positions(np.array([-1.0, 0.0, 2.0])), [[0.1, 0.2], [1.0, 1.0], [1.0, 1.0]]
    )
    # sample() hands out copies: mutating one does not change the reference
    q[0] = 99.0
    np.testing.assert_array_equal(step.sample(1.0)[0], [1.0, 1.0])
    # after the step, positions() is the goal on every row, shared and read-only
    after = step.positions(np.array([0.5, 1.0, 1.5]))
    np.testing.assert_array_equal(after, [[1.0, 1.0]] * 3)
    assert not after.flags.writeable
    with pytest.raises(ValueError):
        after[0, 0] = 5.0
    np.testing.assert_array_equal(step.positions(np.array([2.0, 3.0, 4.0])), after)


@pytest.mark.parametrize("cls", [Step, Quintic])
def test_reference_rejects_mismatched_or_bad_vectors(cls):
    extra = (1.0,) if cls is Quintic else ()
    with pytest.raises(ConfigError):
        cls(np.zeros(2), np.zeros(3), *extra)
    with pytest.raises(ConfigError):
        cls(np.zeros(2), np.array([0.0, np.nan]), *extra)


def test_extra_takes_its_known_keys_and_refuses_others_naming_them():
    """A typo in ``extra`` is an error naming the key and the known keys, never ignored;
    a known key takes a value of its type and range."""
    from refgov.config import EXTRA_KEYS

    config = RunConfig(
        "governor-constrained", extra={"disturbance_gain": 0.1, "closed_form": False}
    )
    assert config.extra == {"disturbance_gain": 0.1, "closed_form": False}
    with pytest.raises(ConfigError, match="'disturbence_gain'") as err:
        RunConfig("governor-constrained", extra={"disturbence_gain": 0.1})
    assert all(key in str(err.value) for key in EXTRA_KEYS)
    with pytest.raises(ConfigError, match="closed_form='no': expected a bool"):
        RunConfig("governor-constrained", extra={"closed_form": "no"})
    with pytest.raises(ConfigError, match=r"disturbance_gain=1.5: expected a number in \[0, 1\]"):
        RunConfig("governor-constrained", extra={"disturbance_gain": 1.5})
