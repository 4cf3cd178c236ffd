"""refgov.arm: the MJCF arm against the paper's model (Sec. 3, eqs. 7-9 and Table 1),
any MJCF arm (the shipped 6- and 7-DOF arms, three links under gravity, passive and
unlimited joints), the errors of a model it cannot take, and the varied plants of a
mismatch case (inertia factor, payload).

The paper's numbers are written out literally in ``helpers.paper``: they are the
specification, and the code under test reads its own values from the compiled model.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from helpers.dynamics import mass_matrix
from helpers.models import CONTINUOUS, MOTOR_ACTUATORS, PUBLISHED, SERVO_ARM, write_model
from helpers.paper import FD, FS, P3, Q_LIMITS_DEG, TAU_MAX_NM, paper_bias, paper_mass
from refgov.arm import load_arm
from refgov.errors import ConfigError, ModelError
from refgov.rundir import save
from refgov.simulation import RunConfig, run

NAMES = ("shoulder", "elbow")
N_STATES = 256
SEED = 20240607


def random_states(n=N_STATES, seed=SEED):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, size=(n, 2))
    qd = rng.uniform(-5.0, 5.0, size=(n, 2))
    return q, qd


def forward(model, data, q, qd):
    data.qpos[:] = q
    data.qvel[:] = qd
    data.ctrl[:] = 0.0
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    return mass


def test_paper_bias_helper_is_eq8():
    # Guard the test's own transcription of eq. (8) at one hand-computed state:
    # q2 = pi/2 (sin = 1), qd = (1, 2): N = [-p3*2*1 - p3*3*2, p3*1] = [-8 p3, p3].
    np.testing.assert_allclose(
        paper_bias(np.array([0.0, np.pi / 2]), np.array([1.0, 2.0])), [-8 * P3, P3], atol=1e-15
    )


def test_joint_and_actuator_names(arm):
    model = arm.model
    assert arm.joint_names == NAMES
    assert arm.n == 2
    assert model.nv == 2 and model.nu == 2
    for name, act in zip(NAMES, arm.actuator_ids, strict=True):
        assert model.actuator(int(act)).name == name
        # each motor drives the joint of the same name, with unit gear
        assert int(model.actuator_trnid[act, 0]) == model.joint(name).id
    np.testing.assert_array_equal(arm.gear, [1.0, 1.0])


def test_mass_matrix_equals_paper_formula(arm):
    model = arm.new_model()
    data = mujoco.MjData(model)
    worst = 0.0
    for q, qd in zip(*random_states(), strict=True):
        mass = forward(model, data, q, qd)
        np.testing.assert_allclose(mass, paper_mass(q), rtol=0, atol=1e-9)
        worst = max(worst, float(np.abs(mass - paper_mass(q)).max()))
    assert worst < 1e-9


def test_bias_equals_paper_coriolis_and_no_gravity(arm):
    model = arm.new_model()
    data = mujoco.MjData(model)
    for q, qd in zip(*random_states(), strict=True):
        forward(model, data, q, qd)
        np.testing.assert_allclose(data.qfrc_bias, paper_bias(q, qd), rtol=0, atol=1e-9)


def test_gravity_present_but_does_no_work(arm):
    # The model has gravity on (-z) but both joint axes are vertical: G(q) = 0.
    model = arm.new_model()
    data = mujoco.MjData(model)
    assert np.linalg.norm(model.opt.gravity) > 9.0
    g_dir = model.opt.gravity / np.linalg.norm(model.opt.gravity)
    q_all, _ = random_states(64, seed=SEED + 1)
    for q in q_all:
        forward(model, data, q, np.zeros(2))
        np.testing.assert_allclose(data.qfrc_bias, 0.0, rtol=0, atol=1e-12)
        for name in NAMES:
            axis = data.xaxis[model.joint(name).id]
            assert abs(abs(float(axis @ g_dir)) - 1.0) < 1e-12


def test_friction_constants_equal_paper(arm):
    np.testing.assert_allclose(arm.viscous_nms, FD, rtol=0, atol=1e-12)
    np.testing.assert_allclose(arm.coulomb_nm, FS, rtol=0, atol=1e-12)
    np.testing.assert_allclose(arm.model.dof_damping, FD, rtol=0, atol=1e-12)
    np.testing.assert_allclose(arm.model.dof_frictionloss, FS, rtol=0, atol=1e-12)


def test_torque_limits_equal_paper(arm):
    np.testing.assert_allclose(arm.torque_limits_nm, TAU_MAX_NM, rtol=0, atol=1e-12)
    ctrlrange = arm.model.actuator_ctrlrange[arm.actuator_ids]
    np.testing.assert_allclose(ctrlrange, np.c_[-TAU_MAX_NM, TAU_MAX_NM], rtol=0, atol=1e-12)
    assert np.all(arm.model.actuator_ctrllimited[arm.actuator_ids] == 1)


def test_joint_limits_equal_paper_in_radians(arm):
    np.testing.assert_allclose(arm.joint_limits_rad, np.deg2rad(Q_LIMITS_DEG), rtol=0, atol=1e-12)


def test_joint_limits_declared_but_not_enforced(arm):
    assert arm.joint_limits_enforced.dtype == bool
    assert not arm.joint_limits_enforced.any()
    assert not arm.model.jnt_limited.any()
    # Behaviour: at rest far beyond both upper limits there is no limit constraint, only
    # the two dry-friction rows, and nothing pushes the arm back.
    model = arm.new_model()
    data = mujoco.MjData(model)
    beyond = arm.joint_limits_rad[:, 1] + np.array([0.3, 0.1])
    forward(model, data, beyond, np.zeros(2))
    assert data.nefc == 2
    assert set(data.efc_type.tolist()) == {int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)}
    np.testing.assert_allclose(data.qacc, 0.0, atol=1e-12)
    np.testing.assert_allclose(data.qfrc_constraint, 0.0, atol=1e-12)


def test_damping_only_acceleration(arm):
    """Frictionless copy, zero ctrl: one step's qacc is -M^-1 (fd qd + N)."""
    model = arm.new_model()
    model.dof_frictionloss[:] = 0.0
    assert arm.model.dof_frictionloss[0] == FS[0], "new_model() must be a private copy"
    data = mujoco.MjData(model)
    h = model.opt.timestep
    for q, qd in zip(*random_states(64, seed=SEED + 2), strict=True):
        mass = forward(model, data, q, qd)
        bias = paper_bias(q, qd)
        mujoco.mj_step(model, data)
        expected = -np.linalg.solve(mass, FD * qd + bias)
        np.testing.assert_allclose(data.qacc, expected, rtol=0, atol=1e-9)
        # The Euler integrator treats the damping implicitly: (M + h D) dv = h (-D qd - N).
        dv = np.linalg.solve(mass + h * np.diag(FD), h * (-FD * qd - bias))
        np.testing.assert_allclose(data.qvel, qd + dv, rtol=0, atol=1e-12)


def test_damping_only_energy_decays_by_the_dissipated_power(arm):
    """Kinetic energy 1/2 qd' M qd falls every step, by sum of h qd' D qd (1 s)."""
    model = arm.new_model()
    model.dof_frictionloss[:] = 0.0
    data = mujoco.MjData(model)
    h = model.opt.timestep

    def energy():
        return 0.5 * data.qvel @ paper_mass(data.qpos) @ data.qvel

    for q, qd in zip(*random_states(3, seed=SEED + 3), strict=True):
        forward(model, data, q, qd)
        e0 = energy()
        prev, dissipated = e0, 0.0
        for _ in range(1000):
            v0 = data.qvel.copy()
            mujoco.mj_step(model, data)
            e = energy()
            assert e < prev
            prev = e
            dissipated += h * float(np.sum(FD * v0 * data.qvel))
        assert prev < 0.8 * e0
        # Energy balance: the loss is the damping's work. The residual is the Euler
        # step's energy error, of order h * |qd|max * E0 = 5e-3 E0 for |qd| <= 5 rad/s
        # (measured <= 2.6e-3 E0 over 40 random states).
        assert abs((e0 - prev) - dissipated) <= h * 5.0 * e0


def test_load_arm_missing_path_raises_model_error(tmp_path):
    missing = tmp_path / "no_such_dir" / "no_such_arm.xml"
    with pytest.raises(ModelError) as info:
        load_arm(missing)
    assert str(missing) in str(info.value)


def test_load_arm_missing_path_with_packaged_name_raises(tmp_path):
    missing = tmp_path / "no_such_dir" / "two_link_arm.xml"
    with pytest.raises(ModelError):
        load_arm(missing)


def test_load_arm_bad_xml_raises_model_error(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><joint type='hinge'/></body></worldbody>")
    with pytest.raises(ModelError) as info:
        load_arm(bad)
    assert str(bad) in str(info.value)


def test_load_arm_joint_without_motor_raises_model_error(tmp_path):
    xml = tmp_path / "no_motor.xml"
    xml.write_text(
        "<mujoco><worldbody><body><joint name='j' type='hinge'/>"
        "<geom size='0.1' mass='1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ModelError, match="'j'"):
        load_arm(xml)


def test_load_arm_refuses_while_a_callback_is_installed():
    def dummy(model, data):
        pass

    mujoco.set_mjcb_control(dummy)
    try:
        with pytest.raises(ModelError, match="callback"):
            load_arm()
        assert mujoco.get_mjcb_control() is dummy
    finally:
        mujoco.set_mjcb_control(None)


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


def test_unknown_keyframe_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"keyframe 'nope' not in model ur5e.xml.*'home'"):
        run(RunConfig("pd-saturated", model="ur5e", keyframe="nope", duration_s=0.1))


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
        load_arm(write_model(tmp_path, "tendon.xml", tendon))
    bare = SERVO_ARM.format(actuators="", f1=1, kp=1, kv=1, damping=0).replace(
        ' ctrl="0.2 -0.4"', ""
    )
    with pytest.raises(ModelError, match=r"no actuated joints .*\['j1', 'j2'\]"):
        load_arm(write_model(tmp_path, "bare.xml", bare))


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
    arm = load_arm(write_model(tmp_path, "marker.xml", xml))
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
        load_arm(write_model(tmp_path, "floppy.xml", xml))


@pytest.fixture
def continuous(tmp_path) -> Path:
    return write_model(tmp_path, "continuous.xml", CONTINUOUS.format(integrator="Euler"))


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

    return replace(config, duration_s=seconds)


def _no_constant(name: str) -> None:
    raise ValueError(f"non-JSON constant {name} in the file")


def test_the_model_is_read_by_name_with_three_joints(three_link_model: Path) -> None:
    arm = load_arm(three_link_model)
    assert arm.joint_names == ("j1", "j2", "j3")
    np.testing.assert_array_equal(arm.torque_limits_nm, [150.0, 150.0, 150.0])
    # gravity enters qfrc_bias at rest: the PD's N(q, qdot) carries G(q) here
    data = mujoco.MjData(arm.model)
    mujoco.mj_forward(arm.model, data)
    assert np.abs(data.qfrc_bias).max() > 1.0


@pytest.mark.parametrize("model_name", ["two_link_arm", "ur5e"])
def test_a_plant_with_an_inertia_factor_has_that_factor_on_its_mass_matrix(model_name):
    """Every link's mass and inertia and every joint's armature times s: the joint-space
    mass matrix M(q) is s M(q) at any pose (armature included, it sits on M's diagonal)."""
    from refgov.arm import varied_arm

    arm = load_arm(model_name)
    for s in (0.7, 1.3):
        plant = varied_arm(arm, inertia_scale=s)
        for q in np.random.default_rng(3).uniform(-1.5, 1.5, (5, arm.model.nq)):
            nominal = mass_matrix(arm.model, q)
            assert np.allclose(mass_matrix(plant.model, q), s * nominal, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("model_name", ["two_link_arm"])
def test_a_payload_is_a_point_mass_at_the_tool_tip(model_name):
    """A payload m at the last body's site adds m J^T J to M(q), J the site's
    translational Jacobian: a point mass there, nothing else (the arms whose last body's
    inertial frame is rotated are refused, below)."""
    from refgov.arm import varied_arm

    arm = load_arm(model_name)
    mass = 0.8
    plant = varied_arm(arm, payload_kg=mass)
    model = arm.model
    last = int(model.jnt_bodyid[model.joint(arm.joint_names[-1]).id])
    site = next(k for k in range(model.nsite) if int(model.site_bodyid[k]) == last)
    for q in np.random.default_rng(4).uniform(-1.5, 1.5, (5, model.nq)):
        data = mujoco.MjData(model)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        jac = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jac, None, site)
        expected = mass_matrix(model, q) + mass * jac.T @ jac
        assert np.allclose(mass_matrix(plant.model, q), expected, rtol=1e-9, atol=1e-9)


def test_a_payload_on_a_rotated_inertial_frame_is_refused_naming_it():
    from refgov.arm import varied_arm

    with pytest.raises(ModelError, match="inertial frame"):
        varied_arm(load_arm("ur5e"), payload_kg=0.5)
    with pytest.raises(ModelError, match=r"-0\.5 kg"):
        varied_arm(load_arm(), payload_kg=-0.5)
