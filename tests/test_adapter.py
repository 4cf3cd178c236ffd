"""refgov.adapter: Menagerie-style servo actuators converted to torque motors (through
MjSpec). The converted arm runs exactly like the same arm with motors; an actuator's
damping and armature move onto its joint; a servo without a torque limit loads, and a
run on it needs one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.models import MOTOR_ACTUATORS, SERVO_ACTUATORS, SERVO_ARM, write_model
from refgov.arm import load_arm
from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run


def _servo_arm(tmp_path: Path, actuators: str, f1=150.0, f2=28.0, kp=2000, damping=0.0) -> Path:
    acts = actuators.format(f1=f1, f2=f2)
    xml = SERVO_ARM.format(actuators=acts, f1=f1, kp=kp, kv=kp // 5, damping=damping)
    name = "servo" if "general" in actuators else "motor"
    return write_model(tmp_path, f"{name}_{f1}_{f2}_{kp}.xml", xml)


@given(
    f1=st.floats(20.0, 300.0),
    f2=st.floats(5.0, 60.0),
    kp=st.integers(100, 5000),
)
@settings(max_examples=8, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_servo_arm_runs_exactly_like_the_same_arm_with_motors(tmp_path, f1, f2, kp):
    servo = load_arm(_servo_arm(tmp_path, SERVO_ACTUATORS, f1, f2, kp))
    motor = load_arm(_servo_arm(tmp_path, MOTOR_ACTUATORS, f1, f2, kp))
    np.testing.assert_allclose(servo.torque_limits_nm, [f1, f2], rtol=1e-12)
    assert len(servo.notes) == 1 and "a1" in servo.notes[0] and "a2" in servo.notes[0]
    assert "forcerange" in servo.notes[0]
    for a in servo.actuator_ids:
        assert servo.model.actuator_biastype[a] == 0 and servo.model.actuator_gainprm[a, 0] == 1
    np.testing.assert_array_equal(servo.model.key("home").ctrl, [0.0, 0.0])
    config = RunConfig("pd-saturated", keyframe="home", target_rad=(1.0, 0.5), duration_s=0.3)
    a = run(config, servo)
    b = run(config, motor)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau_applied, b.tau_applied)


def test_servo_without_a_torque_limit_loads_and_a_run_needs_one(tmp_path):
    acts = (
        '<position name="lift" joint="j1" kp="100"/><motor name="a2" joint="j2" ctrlrange="-5 5"/>'
    )
    path = write_model(
        tmp_path, "bare.xml", SERVO_ARM.format(actuators=acts, f1=1, kp=1, kv=1, damping=0)
    )
    arm = load_arm(path)
    np.testing.assert_array_equal(arm.torque_limits_nm, [np.inf, 5.0])
    assert arm.torque_limit_sources == ("none", "ctrlrange")
    assert "lift no torque limit" in arm.notes[0]
    config = RunConfig("pd-saturated", keyframe="home", target_rad=(0.5, 0.0), duration_s=0.1)
    with pytest.raises(ConfigError, match=r"joints \['j1'\] of bare.xml have no torque limit"):
        run(config, arm)
    limited = run(replace_torque(config, (9.0, 5.0)), arm)
    np.testing.assert_array_equal(limited.metrics["torque_limit_nm"], [9.0, 5.0])
    assert np.abs(limited.tau_applied[:, 0]).max() == pytest.approx(9.0, abs=1e-12)


def replace_torque(config: RunConfig, limit: tuple[float, ...]) -> RunConfig:
    from dataclasses import replace

    return replace(config, torque_limit_nm=limit)


def test_actuator_damping_moves_onto_its_joint(tmp_path):
    acts = (
        '<position name="a1" joint="j1" kp="100" forcerange="-9 9" damping="2" armature="0.3"/>'
        '<motor name="a2" joint="j2" ctrlrange="-5 5"/>'
    )
    path = write_model(
        tmp_path, "damped.xml", SERVO_ARM.format(actuators=acts, f1=1, kp=1, kv=1, damping=0.5)
    )
    arm = load_arm(path)
    np.testing.assert_allclose(arm.viscous_nms, [2.5, 0.5])
    np.testing.assert_allclose(arm.model.dof_armature, [0.4, 0.1])
    assert not arm.model.actuator_damping.any() and not arm.model.actuator_armature.any()
