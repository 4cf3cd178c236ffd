"""Any MJCF arm: the shipped 6- and 7-DOF arms, Menagerie-style servo models converted
to torque motors, passive and unlimited joints, RK4 models, and the arms' defaults."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from refgov.arm import load_arm
from refgov.defaults import DEFAULT_MOVE_RAD, PAPER_DEFAULTS, resolve
from refgov.errors import ConfigError, ModelError
from refgov.rundir import save
from refgov.simulation import RunConfig, run

MODELS = Path(__file__).resolve().parents[1] / "models"

# the published torque limits (MuJoCo Menagerie's forcerange) and home poses
PUBLISHED = {
    "ur5e": {
        "joints": 6,
        "torque": [150.0, 150.0, 150.0, 28.0, 28.0, 28.0],
        "home": [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0],
    },
    "panda": {
        "joints": 7,
        "torque": [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
        "home": [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853],
    },
}


def _write(tmp_path: Path, name: str, xml: str) -> Path:
    path = tmp_path / name
    path.write_text(xml)
    return path


# ------------------------------------------------------------- the shipped arms


@pytest.mark.parametrize("name", list(PUBLISHED))
def test_shipped_arm_loads_with_its_published_facts(name):
    arm = load_arm(name)
    facts = PUBLISHED[name]
    assert arm.n == facts["joints"]
    np.testing.assert_array_equal(arm.torque_limits_nm, facts["torque"])
    np.testing.assert_allclose(arm.keyframe_q("home"), facts["home"], rtol=0, atol=0)
    assert arm.joint_limits_enforced.all() and arm.has_joint_limits.all()
    assert arm.notes == ()  # torque motors already: nothing converted
    # vertical with gravity: the shoulder holds a load at home
    data = mujoco.MjData(arm.model)
    data.qpos[arm.qpos_ids] = arm.keyframe_q("home")
    mujoco.mj_forward(arm.model, data)
    assert np.abs(data.qfrc_bias[arm.dof_ids]).max() > 10.0
    # every moving body has positive mass and a positive-definite inertia
    assert np.all(arm.model.body_mass[1:] > 0)
    assert np.all(arm.model.body_inertia[1:] > 0)


@pytest.fixture(scope="module", params=list(PUBLISHED))
def pd_from_home(request):
    """PD alone on a saturated plant, from home to the arm's default target, 2 s."""
    return request.param, run(RunConfig("pd-saturated", model=request.param, duration_s=2.0))


def test_pd_alone_from_home_reaches_the_target(pd_from_home):
    name, result = pd_from_home
    arm = result.arm
    np.testing.assert_allclose(result.q[0], PUBLISHED[name]["home"], rtol=0, atol=0)
    assert all(np.all(np.isfinite(a)) for a in result.arrays().values())
    m = result.metrics
    assert not m["diverged"]
    # critically damped computed-torque PD: no overshoot, settled well within 2 s
    assert max(m["overshoot_deg"]) < 0.5, m["overshoot_deg"]
    assert max(abs(e) for e in m["final_error_rad"]) < 1e-4
    assert all(s is not None and s < 1.0 for s in m["settling_time_s"])
    assert max(m["joint_violation_rad"]) == 0.0
    # the saturated plant never applies more than the limits
    assert np.all(np.abs(result.tau_applied) <= arm.torque_limits_nm + 1e-9)


def test_default_move_asks_pd_for_more_than_the_shoulder_limits(pd_from_home):
    _, result = pd_from_home
    over = np.asarray(result.metrics["torque_violation_nm"])
    assert over[0] > 0 and over[1] > 0, over  # as the models' comments say


def test_the_arms_defaults():
    panda = load_arm("panda")
    config = resolve(RunConfig("governor-constrained", model="panda"), panda)
    assert config.initial_rad == tuple(panda.keyframe_q("home"))
    np.testing.assert_allclose(config.target_rad, panda.numeric("refgov_target"))
    assert config.kp == (100.0,) * 7 and config.kd == (20.0,) * 7
    assert config.psi == (10.0,) * 7 and config.lam == (1.0,) * 7
    # one value for all joints; resolving twice changes nothing
    one = resolve(RunConfig("pd-saturated", model="panda", kp=(50.0,), keyframe="home"), panda)
    assert one.kp == (50.0,) * 7
    assert resolve(one, panda) == one
    # the paper's arm from a path carries the paper's values in its MJCF
    path = str(MODELS / "two_link_arm.xml")
    paper = resolve(RunConfig("pd-saturated", model=path), load_arm(path))
    for field, value in PAPER_DEFAULTS.items():
        assert getattr(paper, field) == value, field
    assert RunConfig().kp == PAPER_DEFAULTS["kp"]


@given(
    q0=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    lo=st.floats(-3.0, -0.2),
    width=st.floats(0.3, 5.0),
)
@settings(max_examples=40, deadline=None)
def test_generic_default_target_stays_inside_the_range(q0, lo, width):
    arm = load_arm(MODELS / "two_link_arm.xml")
    from refgov.defaults import default_move

    hi = lo + width
    fake = type("A", (), {"joint_limits_rad": np.array([[lo, hi]] * 3)})()
    start = np.clip(np.array(q0), lo, hi)
    target = np.array(default_move(fake, start))  # type: ignore[arg-type]
    assert np.all(target >= lo) and np.all(target <= hi)
    moved = np.abs(target - start)
    # a full move wherever the range allows one in either direction
    roomy = (start + DEFAULT_MOVE_RAD <= hi - 1e-3) | (start - DEFAULT_MOVE_RAD >= lo + 1e-3)
    np.testing.assert_allclose(moved[roomy], DEFAULT_MOVE_RAD, atol=1e-12)
    assert arm.n == 2


def test_start_beyond_an_enforced_limit_is_refused_on_the_limit_allowed():
    with pytest.raises(
        ConfigError, match=r"joint4 = 0 rad is beyond its range \[-3.0718, -0.0698\]"
    ):
        run(RunConfig("pd-saturated", model="panda", initial_rad=(0.0,) * 7, duration_s=0.1))
    on_limit = (0.0, 0.0, 0.0, -0.0698, 0.0, 1.0, 0.0)
    result = run(
        RunConfig(
            "pd-saturated", model="panda", initial_rad=on_limit, target_rad=on_limit, duration_s=0.1
        )
    )
    assert result.q[0, 3] == -0.0698


def test_unknown_keyframe_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"keyframe 'nope' not in model ur5e.xml.*'home'"):
        run(RunConfig("pd-saturated", model="ur5e", keyframe="nope", duration_s=0.1))


# --------------------------------------------------------- Menagerie-style servos

SERVO_ARM = """
<mujoco model="servo_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <default>
    <default class="arm">
      <joint axis="0 1 0" range="-3 3" armature="0.1" damping="{damping}"/>
      <general gaintype="fixed" biastype="affine" ctrlrange="-3 3" gainprm="{kp}"
               biasprm="0 -{kp} -{kv}" forcerange="-{f1} {f1}"/>
      <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
    </default>
  </default>
  <worldbody>
    <body name="l1" childclass="arm">
      <joint name="j1"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom fromto="0 0 0 0.4 0 0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="j2"/>
        <inertial pos="0.15 0 0" mass="1" diaginertia="0.005 0.02 0.02"/>
        <geom fromto="0 0 0 0.3 0 0"/>
        <site name="tip" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
  <keyframe>
    <key name="home" qpos="0.2 -0.4" ctrl="0.2 -0.4"/>
  </keyframe>
</mujoco>
"""

SERVO_ACTUATORS = """
    <general class="arm" name="a1" joint="j1"/>
    <position name="a2" joint="j2" kp="500" kv="20" forcerange="-{f2} {f2}"/>
"""

MOTOR_ACTUATORS = """
    <motor name="a1" joint="j1" ctrlrange="-{f1} {f1}"/>
    <motor name="a2" joint="j2" ctrlrange="-{f2} {f2}"/>
"""


def _servo_arm(tmp_path: Path, actuators: str, f1=150.0, f2=28.0, kp=2000, damping=0.0) -> Path:
    acts = actuators.format(f1=f1, f2=f2)
    xml = SERVO_ARM.format(actuators=acts, f1=f1, kp=kp, kv=kp // 5, damping=damping)
    name = "servo" if "general" in actuators else "motor"
    return _write(tmp_path, f"{name}_{f1}_{f2}_{kp}.xml", xml)


@given(
    f1=st.floats(20.0, 300.0),
    f2=st.floats(5.0, 60.0),
    kp=st.integers(100, 5000),
)
@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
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
    path = _write(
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
    path = _write(
        tmp_path, "damped.xml", SERVO_ARM.format(actuators=acts, f1=1, kp=1, kv=1, damping=0.5)
    )
    arm = load_arm(path)
    np.testing.assert_allclose(arm.viscous_nms, [2.5, 0.5])
    np.testing.assert_allclose(arm.model.dof_armature, [0.4, 0.1])
    assert not arm.model.actuator_damping.any() and not arm.model.actuator_armature.any()


def test_tendon_actuator_and_no_actuated_joint_are_refused(tmp_path):
    tendon = (
        SERVO_ARM.format(
            actuators='<motor name="pull" tendon="t" ctrlrange="-1 1"/>',
            f1=1,
            kp=1,
            kv=1,
            damping=0,
        )
        .replace(
            "  <actuator>",
            '  <tendon><fixed name="t"><joint joint="j1" coef="1"/></fixed></tendon>\n  <actuator>',
        )
        .replace(' ctrl="0.2 -0.4"', ' ctrl="0"')
    )
    with pytest.raises(ModelError, match=r"actuator 'pull' .* drives a tendon"):
        load_arm(_write(tmp_path, "tendon.xml", tendon))
    bare = SERVO_ARM.format(actuators="", f1=1, kp=1, kv=1, damping=0).replace(
        ' ctrl="0.2 -0.4"', ""
    )
    with pytest.raises(ModelError, match=r"no actuated joints .*\['j1', 'j2'\]"):
        load_arm(_write(tmp_path, "bare.xml", bare))


# ----------------------------------------------------------- passive joints

MARKER = """
    <body name="target" pos="0.5 0.3 0.4">
      <joint name="target_x" type="slide" axis="1 0 0"/>
      <joint name="target_y" type="slide" axis="0 1 0"/>
      <geom type="sphere" size="0.02" contype="0" conaffinity="0" mass="0.1"/>
    </body>
"""


FREE_MARKER = """
    <body name="ball" pos="0.5 0.3 0.4">
      <freejoint name="ball"/>
      <geom type="sphere" size="0.02" contype="0" conaffinity="0" mass="0.1"/>
    </body>
"""


@pytest.mark.parametrize(
    ("marker", "qpos", "passive"),
    [
        (MARKER, "0 0", ("target_x", "target_y")),
        (FREE_MARKER, "0.5 0.3 0.4 1 0 0 0", ("ball",)),  # falls under gravity, untouched
    ],
    ids=["slides", "free-joint"],
)
def test_an_unattached_marker_is_simulated_as_passive(tmp_path, marker, qpos, passive):
    xml = SERVO_ARM.format(
        actuators=MOTOR_ACTUATORS.format(f1=50, f2=20), f1=1, kp=1, kv=1, damping=0
    )
    xml = xml.replace("  </worldbody>", marker + "  </worldbody>").replace(
        'qpos="0.2 -0.4"', f'qpos="0.2 -0.4 {qpos}"'
    )
    arm = load_arm(_write(tmp_path, "marker.xml", xml))
    assert arm.joint_names == ("j1", "j2")
    assert arm.passive_joint_names == passive
    assert any("passive" in note and passive[0] in note for note in arm.notes)
    config = RunConfig(
        "governor-constrained", keyframe="home", target_rad=(0.8, 0.3), duration_s=1.0
    )
    result = run(config, arm)
    assert abs(result.metrics["final_error_rad"][0]) < 1e-3
    assert result.metrics["governor"]["fallbacks"] == {}


def test_a_passive_joint_on_the_arm_is_refused_by_name(tmp_path):
    acts = '<motor name="a1" joint="j1" ctrlrange="-5 5"/>'
    xml = SERVO_ARM.format(actuators=acts, f1=1, kp=1, kv=1, damping=0).replace(
        ' ctrl="0.2 -0.4"', ""
    )
    with pytest.raises(ModelError, match=r"joints \['j2'\] have no actuator but move with the arm"):
        load_arm(_write(tmp_path, "floppy.xml", xml))


# ----------------------------------------------------------- unlimited joints

CONTINUOUS = """
<mujoco model="continuous">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="{integrator}" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0.5"/>
    <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
    <motor ctrllimited="true" ctrlrange="-60 60"/>
  </default>
  <worldbody>
    <body name="l1">
      <joint name="turn" limited="false"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom fromto="0 0 0 0.4 0 0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="bend" range="-2.5 2.5"/>
        <inertial pos="0.15 0 0" mass="1" diaginertia="0.005 0.02 0.02"/>
        <geom fromto="0 0 0 0.3 0 0"/>
        <site name="tip" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="turn" joint="turn"/>
    <motor name="bend" joint="bend"/>
  </actuator>
</mujoco>
"""


@pytest.fixture
def continuous(tmp_path) -> Path:
    return _write(tmp_path, "continuous.xml", CONTINUOUS.format(integrator="Euler"))


def test_unlimited_joint_has_no_joint_rows_and_no_violation(continuous, tmp_path):
    arm = load_arm(continuous)
    np.testing.assert_array_equal(arm.joint_limits_rad[0], [-np.inf, np.inf])
    assert list(arm.has_joint_limits) == [False, True]
    # a move of several turns: nothing bounds the continuous joint
    config = RunConfig(
        "governor-constrained", model=str(continuous), target_rad=(7.0, 1.0), initial_rad=(0.0, 0.0)
    )
    result = run(replace_duration(config, 3.0), arm)
    gov = result.supervisor
    joint = next(b for b in gov.bounds if b.name == "joint")
    assert joint.lo[0] == -np.inf and joint.hi[0] == np.inf
    assert result.q[:, 0].max() > 6.5  # it went past 2 pi
    m = result.metrics
    assert m["joint_limits_rad"][0] == [None, None]
    assert m["joint_violation_rad"][0] == 0.0
    assert max(m["torque_violation_nm"]) == 0.0
    out = save(result, tmp_path / "run", recording=False)
    strict = json.loads((out / "metrics.json").read_text(), parse_constant=_no_constant)
    assert strict["admissible_target_rad"][0] == 7.0
    json.loads((out / "config.json").read_text(), parse_constant=_no_constant)


def replace_duration(config: RunConfig, seconds: float) -> RunConfig:
    from dataclasses import replace

    return replace(config, duration_s=seconds)


def _no_constant(name: str) -> None:
    raise ValueError(f"non-JSON constant {name} in the file")


# ----------------------------------------------------------------- RK4 models


def test_rk4_model_runs_pd_with_the_torque_held_over_each_step(tmp_path):
    rk4 = load_arm(_write(tmp_path, "rk4.xml", CONTINUOUS.format(integrator="RK4")))
    euler = load_arm(_write(tmp_path, "euler.xml", CONTINUOUS.format(integrator="Euler")))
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


def test_rk4_governor_run_is_refused_with_one_line(tmp_path):
    path = _write(tmp_path, "rk4.xml", CONTINUOUS.format(integrator="RK4"))
    with pytest.raises(
        ConfigError, match=r"integrator RK4 of rk4.xml.*Euler, implicit, implicitfast"
    ):
        run(
            RunConfig(
                "governor-constrained", model=str(path), target_rad=(1, 1), initial_rad=(0, 0)
            )
        )
