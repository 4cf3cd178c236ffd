"""refgov.limits: torque limits as MuJoCo applies them: a joint's actuatorfrcrange
(MuJoCo Menagerie's FR3), forcerange beside it, a geared motor (and the paper's arm on
gear-50 motors), a model with no limit at all (Menagerie's iiwa 14) and the run's
``torque_limit_nm``. The applied torque refgov reports is checked against MuJoCo's own
on the unconverted model file."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from helpers.models import FR3, IIWA, IIWA_LIMITS_NM
from refgov.arm import load_arm
from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run

FR3_LIMITS_NM = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]  # Menagerie's actuatorfrcrange
FAR = (2.0, 1.2, -2.0, -0.5, 2.0, 3.5, 2.0)  # far from home on every joint of the FR3


def _variant(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = FR3.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def _raw_joint_torque(path: Path, result, limited: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's own applied torque on the unconverted model file: at every recorded state,
    the servo's control set so that it asks for the PD torque refgov commanded, then
    ``mj_forward``. Returns (qfrc_actuator, actuator_force * gear) on the arm's joints.

    The servo's ctrlrange is its position range (Menagerie's inheritrange), not a
    torque limit: it is switched off so that the servo can ask for any torque."""
    model = mujoco.MjModel.from_xml_path(str(path))
    model.actuator_ctrllimited[:] = 0
    data = mujoco.MjData(model)
    arm = result.arm
    joints = [model.joint(name).id for name in arm.joint_names]
    acts = [int(np.nonzero(model.actuator_trnid[:, 0] == j)[0][0]) for j in joints]
    dofs = model.jnt_dofadr[joints]
    qpos = model.jnt_qposadr[joints]
    applied = np.empty_like(result.tau_cmd)
    force = np.empty_like(result.tau_cmd)
    for k in range(len(result.t)):
        data.qpos[qpos] = result.q[k]
        data.qvel[dofs] = result.qd[k]
        for a, j, tau in zip(acts, range(arm.n), result.tau_cmd[k], strict=True):
            gain = model.actuator_gainprm[a, 0]
            bias = model.actuator_biasprm[a]
            gear = model.actuator_gear[a, 0]
            # force = gain ctrl + b0 + b1 q + b2 qdot; joint torque = gear force
            want = tau / gear - bias[0] - bias[1] * result.q[k, j] - bias[2] * result.qd[k, j]
            data.ctrl[a] = want / gain
        mujoco.mj_forward(model, data)
        applied[k] = data.qfrc_actuator[dofs]
        force[k] = data.actuator_force[acts] * model.actuator_gear[acts, 0]
    return applied, force


STIFF = {"kp": (2000.0,), "kd": (90.0,)}
"""PD gains that ask for several times every limit on the moves to :data:`FAR`."""


def _saturating_run(path: Path, steps_s: float = 0.2):
    """PD alone, saturated, from home to a far target: the PD asks for more than every
    limit."""
    config = RunConfig(
        "pd-saturated",
        model=str(path),
        keyframe="home",
        target_rad=FAR,
        duration_s=steps_s,
        **STIFF,
    )
    return run(config)


def test_fr3_states_its_limits_as_actuatorfrcrange_and_loads():
    arm = load_arm(FR3)
    np.testing.assert_array_equal(arm.torque_limits_nm, FR3_LIMITS_NM)
    assert arm.torque_limit_sources == ("actuatorfrcrange",) * 7
    # the one clamp left is the motor's ctrlrange: forcerange and actuatorfrcrange are off
    acts = arm.actuator_ids
    assert arm.model.actuator_ctrllimited[acts].all()
    assert not arm.model.actuator_forcelimited[acts].any()
    assert not arm.model.jnt_actfrclimited.any()
    assert "fr3_joint1 +-87 N m (actuatorfrcrange)" in arm.notes[0]


@pytest.mark.parametrize(
    ("forcerange", "expected", "source"),
    [
        (None, FR3_LIMITS_NM, "actuatorfrcrange"),
        (100.0, FR3_LIMITS_NM, "actuatorfrcrange"),  # the variant: 87 applies
        (50.0, [50.0, 50.0, 50.0, 50.0, 12.0, 12.0, 12.0], "forcerange"),
    ],
    ids=["actuatorfrcrange", "forcerange-100", "forcerange-50"],
)
def test_applied_torque_is_the_one_mujoco_applies(tmp_path, forcerange, expected, source):
    path = FR3
    if forcerange is not None:
        path = _variant(
            tmp_path,
            "fr3_forcerange.xml",
            '<position inheritrange="1"/>',
            f'<position inheritrange="1" forcerange="-{forcerange:g} {forcerange:g}"/>',
        )
    result = _saturating_run(path)
    arm = result.arm
    np.testing.assert_array_equal(arm.torque_limits_nm, expected)
    assert arm.torque_limit_sources[0] == source
    assert arm.torque_limit_sources[4] == "actuatorfrcrange"
    m = result.metrics
    np.testing.assert_array_equal(m["torque_limit_nm"], expected)
    # the PD asks for more than every limit, and what is applied is the limit
    assert np.all(np.array(m["peak_commanded_torque_nm"]) > np.array(expected))
    np.testing.assert_allclose(m["peak_applied_torque_nm"], expected, rtol=0, atol=1e-9)
    # MuJoCo on the model file as written, asked for the same torques, applies the same
    applied, force = _raw_joint_torque(path, result)
    np.testing.assert_allclose(result.tau_applied, applied, rtol=0, atol=1e-9)
    if forcerange == 100.0:
        # actuator_force shows the forcerange clamp only; the joint gets 87 N m
        assert np.abs(force[:, 0]).max() == pytest.approx(100.0)
        assert np.abs(applied[:, 0]).max() == pytest.approx(87.0)


GEARED = """
<mujoco model="geared">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001"/>
  <worldbody>
    <body name="l1">
      <joint name="j1" axis="0 1 0" range="-3 3" actuatorfrcrange="-87 87"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom type="capsule" size="0.03" fromto="0 0 0 0.4 0 0" contype="0" conaffinity="0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="j2" axis="0 1 0" range="-3 3"/>
        <inertial pos="0.15 0 0" mass="1" diaginertia="0.005 0.02 0.02"/>
        <geom type="capsule" size="0.03" fromto="0 0 0 0.3 0 0" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="m1" joint="j1" gear="2" ctrlrange="-60 60"/>
    <motor name="m2" joint="j2" gear="3" ctrlrange="-5 5" forcerange="-4 4"/>
  </actuator>
</mujoco>
"""


def test_a_geared_motor_with_actuatorfrcrange_applies_the_tightest(tmp_path):
    path = tmp_path / "geared.xml"
    path.write_text(GEARED)
    arm = load_arm(path)
    # j1: 2 x 60 = 120 N m by ctrlrange, 87 by actuatorfrcrange; j2: 3 x 4 by forcerange
    np.testing.assert_allclose(arm.torque_limits_nm, [87.0, 12.0], rtol=1e-15)
    assert arm.torque_limit_sources == ("actuatorfrcrange", "forcerange")
    assert any("m1 87 N m (actuatorfrcrange)" in note for note in arm.notes)
    config = RunConfig(
        "pd-saturated", model=str(path), target_rad=(2.5, -2.5), initial_rad=(0, 0), kp=(400,)
    )
    result = run(replace(config, duration_s=0.2), arm)
    applied, _ = _raw_joint_torque(path, result)
    np.testing.assert_allclose(result.tau_applied, applied, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.abs(result.tau_applied).max(axis=0), [87.0, 12.0], atol=1e-9)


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


def test_unsaturated_scenarios_lift_every_clamp():
    result = run(
        RunConfig(
            "pd-unconstrained",
            model=str(FR3),
            keyframe="home",
            target_rad=FAR,
            duration_s=0.05,
            **STIFF,
        )
    )
    np.testing.assert_array_equal(result.tau_applied, result.tau_cmd)
    assert np.abs(result.tau_cmd[:, 0]).max() > 87.0


def test_iiwa_states_no_limit_and_a_run_needs_one():
    arm = load_arm(IIWA)
    assert np.isinf(arm.torque_limits_nm).all()
    assert arm.torque_limit_sources == ("none",) * 7
    config = RunConfig("governor-constrained", model=str(IIWA), keyframe="home", duration_s=0.5)
    with pytest.raises(ConfigError, match=r"joints \['joint1', .*'joint7'\] of iiwa14_capsules"):
        run(config, arm)
    result = run(replace(config, torque_limit_nm=IIWA_LIMITS_NM), arm)
    np.testing.assert_array_equal(result.metrics["torque_limit_nm"], IIWA_LIMITS_NM)
    assert result.arm.torque_limit_sources == ("torque_limit_nm",) * 7
    assert result.config.torque_limit_nm == IIWA_LIMITS_NM
    # one value for every joint
    one = run(replace(config, torque_limit_nm=(150.0,), duration_s=0.1), arm)
    np.testing.assert_array_equal(one.arm.torque_limits_nm, [150.0] * 7)


def test_a_limit_given_twice_gives_the_same_arm():
    from refgov.arm import limited_arm

    arm = load_arm(FR3)
    tight = (50.0,) * 4 + (10.0,) * 3
    once = limited_arm(arm, tight)
    twice = limited_arm(once, tight)
    np.testing.assert_array_equal(once.torque_limits_nm, twice.torque_limits_nm)
    # the model's own limit stays the reference: the same as the model's is allowed
    same = limited_arm(once, tuple(FR3_LIMITS_NM))
    np.testing.assert_array_equal(same.torque_limits_nm, FR3_LIMITS_NM)
    with pytest.raises(ConfigError, match=r"fr3_joint5' is looser than the model's 12 N m"):
        limited_arm(once, (50.0,) * 4 + (12.5,) * 3)


def test_a_tighter_limit_is_what_the_plant_applies():
    result = run(
        RunConfig(
            "pd-saturated",
            model=str(FR3),
            keyframe="home",
            target_rad=FAR,
            duration_s=0.2,
            torque_limit_nm=(50.0, 50.0, 50.0, 50.0, 10.0, 10.0, 10.0),
            **STIFF,
        )
    )
    peak = np.abs(result.tau_applied).max(axis=0)
    np.testing.assert_allclose(peak, [50.0] * 4 + [10.0] * 3, rtol=0, atol=1e-9)
