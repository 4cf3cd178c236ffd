"""refgov.plant: the control callback (installed for a run only, removed when the loop
raises, a previous one restored) and the torque the plant applies (the command; clipped
at the limits on a saturated plant; held over each whole step of an RK4 model)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import refgov.plant
from helpers.models import CONTINUOUS, write_model
from refgov.arm import load_arm
from refgov.plant import control_callback
from refgov.simulation import RunConfig, run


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


def test_rk4_model_runs_pd_with_the_torque_held_over_each_step(tmp_path):
    rk4 = load_arm(write_model(tmp_path, "rk4.xml", CONTINUOUS.format(integrator="RK4")))
    euler = load_arm(write_model(tmp_path, "euler.xml", CONTINUOUS.format(integrator="Euler")))
    config = RunConfig(
        "pd-unconstrained",
        target_rad=(1.0, 0.8),
        initial_rad=(0.0, 0.0),
        kp=(100.0,),
        kd=(20.0,),
        duration_s=1.0,
    )
    a = run(config, rk4)
    b = run(config, euler)
    # the torque recorded for [t_k, t_k + h] is the one applied over the whole step
    np.testing.assert_array_equal(a.tau_cmd, a.tau_applied)
    # and it is the PD law at the step's start: the same as Euler's at t = 0
    np.testing.assert_allclose(a.tau_cmd[0], b.tau_cmd[0], rtol=1e-12)
    # two integrators of one smooth closed loop: close, not equal (h = 1 ms)
    # (explicit Euler errs by about h wn / 2 = 0.5 % of the 1 rad step here)
    assert 0 < np.abs(a.q - b.q).max() < 5e-3
