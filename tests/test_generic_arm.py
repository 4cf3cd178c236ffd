"""Nothing hard-codes two joints: a 3-link arm in a vertical plane (gravity acts) runs
through the PD layer, the governor, the metrics and the recording."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from helpers import check_documented_recording, rrd_scalars, run_rerun
from refgov.arm import load_arm
from refgov.rundir import save
from refgov.simulation import RunConfig, run

THREE_LINK = """
<mujoco model="three_link_test">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81"/>
  <default>
    <!-- axes along y: the arm moves in the vertical x-z plane, so G(q) != 0 -->
    <joint type="hinge" axis="0 1 0" limited="false" damping="0.5" frictionloss="0.2"/>
    <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
    <motor ctrllimited="true" ctrlrange="-150 150"/>
  </default>
  <worldbody>
    <body name="l1">
      <joint name="j1" range="-1.5 1.5"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom fromto="0 0 0 0.4 0 0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="j2" range="-2 2"/>
        <inertial pos="0.15 0 0" mass="2" diaginertia="0.005 0.02 0.02"/>
        <geom fromto="0 0 0 0.3 0 0"/>
        <body name="l3" pos="0.3 0 0">
          <joint name="j3" range="-2 2"/>
          <inertial pos="0.1 0 0" mass="1" diaginertia="0.002 0.005 0.005"/>
          <geom fromto="0 0 0 0.2 0 0"/>
          <site name="tip" pos="0.2 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="j1" joint="j1"/>
    <motor name="j2" joint="j2"/>
    <motor name="j3" joint="j3"/>
  </actuator>
</mujoco>
"""

KP = np.array([200.0, 200.0, 200.0])


def _config(model: Path, scenario: str) -> RunConfig:
    return RunConfig(
        scenario,
        model=str(model),
        target_rad=(0.5, -0.5, 0.8),
        initial_rad=(0.0, 0.0, 0.0),
        kp=tuple(KP),
        kd=(20.0, 20.0, 20.0),
        psi=(10.0, 10.0, 10.0),
        lam=(0.01, 0.01, 0.01),
        duration_s=3.0,
    )


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("arm") / "three_link.xml"
    path.write_text(THREE_LINK)
    return path


@pytest.fixture(scope="module")
def governed(model_file: Path):
    return run(_config(model_file, "governor-constrained"))


def test_the_model_is_read_by_name_with_three_joints(model_file: Path) -> None:
    arm = load_arm(model_file)
    assert arm.joint_names == ("j1", "j2", "j3")
    np.testing.assert_array_equal(arm.torque_limits_nm, [150.0, 150.0, 150.0])
    # gravity enters qfrc_bias at rest: the PD's N(q, qdot) carries G(q) here
    data = mujoco.MjData(arm.model)
    mujoco.mj_forward(arm.model, data)
    assert np.abs(data.qfrc_bias).max() > 1.0


def test_pd_and_governor_run_on_three_joints(model_file: Path, governed) -> None:
    pd = run(_config(model_file, "pd-unconstrained"))
    goal = np.array([0.5, -0.5, 0.8])
    for result in (pd, governed):
        assert result.q.shape == (3000, 3)
        assert all(np.all(np.isfinite(a)) for a in result.arrays().values())
        m = result.metrics
        # per joint, in joint order, the values of the arrays
        np.testing.assert_array_equal(
            m["peak_commanded_torque_nm"], np.abs(result.tau_cmd).max(axis=0)
        )
        np.testing.assert_array_equal(m["final_error_rad"], goal - result.q[-1])
        np.testing.assert_allclose(
            m["iae_rad_s"], np.abs(result.target - result.q).sum(axis=0) * 1e-3, rtol=1e-9
        )
        np.testing.assert_allclose(
            m["overshoot_deg"], np.degrees(np.maximum(_past_goal(result.q, goal), 0.0))
        )
    assert governed.metrics["governor"]["steps"] == 60
    # The PD's first command, at rest: M(q0) Kp (goal - q0) + G(q0). Gravity is the whole
    # bias at rest; a PD that dropped it, or mixed the joints up, would differ.
    arm = pd.arm
    data = mujoco.MjData(arm.model)
    mujoco.mj_forward(arm.model, data)
    mass = np.zeros((3, 3))
    mujoco.mj_fullM(arm.model, data, mass)
    expected = mass @ (KP * goal) + data.qfrc_bias
    np.testing.assert_allclose(pd.tau_cmd[0], expected, rtol=0, atol=1e-9)
    # the PD alone is handed the goal itself; the governor moves its reference there
    np.testing.assert_array_equal(pd.q_ref, np.tile(goal, (3000, 1)))
    assert np.abs(governed.q_ref[0] - goal).max() > 0.1
    np.testing.assert_allclose(governed.q_ref[-1], goal, rtol=0, atol=0.02)


def _past_goal(q: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Largest excursion past the goal in the direction of travel from 0."""
    direction = np.sign(goal)
    return ((q - goal) * direction).max(axis=0)


def test_governor_keeps_the_torque_limits_against_gravity(governed) -> None:
    limit = governed.arm.torque_limits_nm
    assert np.all(np.abs(governed.tau_cmd).max(axis=0) <= limit)
    assert governed.metrics["joint_violation_rad"] == [0.0, 0.0, 0.0]


def test_governor_settles_within_the_pd_dead_band(governed) -> None:
    arm = governed.arm
    data = mujoco.MjData(arm.model)
    data.qpos[:] = governed.q[-1]
    mujoco.mj_forward(arm.model, data)
    mass = np.zeros((3, 3))
    mujoco.mj_fullM(arm.model, data, mass)
    band = np.abs(np.linalg.inv(mass) / KP[:, None]) @ arm.coulomb_nm
    error = np.abs(np.asarray(governed.metrics["final_error_rad"]))
    # measured 0.4 / 1.0 / 2.5 mrad against bands of tens of mrad
    assert np.all(error <= band + 1e-3), (error, band)


def test_three_joint_run_directory_and_recording(governed, tmp_path: Path) -> None:
    out = save(governed, tmp_path / "run")
    assert {p.name for p in out.iterdir()} == {
        "metrics.json",
        "trajectory.npz",
        "config.json",
        "recording.rrd",
    }
    rrd = out / "recording.rrd"
    result = run_rerun("rrd", "verify", str(rrd))
    assert result.returncode == 0, result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(governed.metrics))
    config = json.loads((out / "config.json").read_text())
    assert config["joint_names"] == ["j1", "j2", "j3"]
    assert config["torque_limits_nm"] == [150.0, 150.0, 150.0]
    with np.load(out / "trajectory.npz") as npz:
        assert npz["q"].shape == (3000, 3)
        np.testing.assert_array_equal(npz["tau_cmd"], governed.tau_cmd)
    found = check_documented_recording(
        rrd,
        ["j1", "j2", "j3"],
        governor=True,
        fallback_kinds=set(metrics["governor"]["fallbacks"]),
        geom_kinds={"capsules"},
        nsl=True,
    )
    assert found["/joints/j3/q"]["temporal"] == 3000
    _, values = rrd_scalars(rrd, "/torques/j3/commanded")
    np.testing.assert_array_equal(values, governed.tau_cmd[:, 2])


def test_a_geared_motor_gives_the_same_joint_torques(tmp_path: Path) -> None:
    """Torques are joint torques whatever the motor's gear: the paper's arm with gear 50
    motors (ctrlrange scaled to the same joint torque limits) runs as the direct one."""
    text = (Path(load_arm().path)).read_text()
    geared = text.replace('gear="1"', 'gear="50"')
    geared = geared.replace('ctrlrange="-225.2 225.2"', 'ctrlrange="-4.504 4.504"')
    geared = geared.replace('ctrlrange="-36.4 36.4"', 'ctrlrange="-0.728 0.728"')
    assert geared.count('gear="50"') == 1 and "4.504" in geared and "0.728" in geared
    model = tmp_path / "geared_arm.xml"
    model.write_text(geared)
    config = RunConfig("pd-saturated", duration_s=0.5)
    direct = run(config)
    result = run(replace(config, model=str(model)))
    np.testing.assert_array_equal(result.arm.gear, [50.0, 50.0])
    np.testing.assert_allclose(result.arm.torque_limits_nm, [225.2, 36.4], rtol=1e-12)
    # saturated in joint torque: the applied torque is the command clipped at the limits
    limits = result.arm.torque_limits_nm
    np.testing.assert_allclose(
        result.tau_applied, np.clip(result.tau_cmd, -limits, limits), rtol=1e-9, atol=1e-9
    )
    np.testing.assert_allclose(result.tau_applied, direct.tau_applied, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(result.q, direct.q, rtol=0, atol=1e-9)
