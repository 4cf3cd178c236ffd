"""The MJCF arm against the paper's model (Sec. 3, eqs. 7-9 and Table 1).

The paper's numbers are written here literally: they are the specification, and the
code under test reads its own values from the compiled MuJoCo model.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from refgov.arm import load_arm
from refgov.errors import ModelError

# Paper, Sec. 3 "Process model dynamics" and eqs. (8), (9), Table 1.
P1, P2, P3 = 3.473, 0.193, 0.242  # kg m^2
FD = np.array([1.3, 0.88])  # viscous friction, N m s
FS = np.array([1.519, 0.932])  # Coulomb friction, N m
TAU_MAX = np.array([225.2, 36.4])  # N m, symmetric
Q_LIMITS_DEG = np.array([[-25.0, 60.0], [-170.0, 170.0]])
NAMES = ("shoulder", "elbow")

N_STATES = 256
SEED = 20240607


def paper_mass(q):
    c = np.cos(q[1])
    return np.array([[P1 + 2 * P3 * c, P2 + P3 * c], [P2 + P3 * c, P2]])


def paper_bias(q, qd):
    """N(q, qdot) of eq. (8): the Coriolis/centrifugal matrix times qdot."""
    s = np.sin(q[1])
    c_mat = np.array([[-P3 * s * qd[1], -P3 * s * (qd[0] + qd[1])], [P3 * s * qd[0], 0.0]])
    return c_mat @ qd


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
    np.testing.assert_allclose(arm.torque_limits_nm, TAU_MAX, rtol=0, atol=1e-12)
    ctrlrange = arm.model.actuator_ctrlrange[arm.actuator_ids]
    np.testing.assert_allclose(ctrlrange, np.c_[-TAU_MAX, TAU_MAX], rtol=0, atol=1e-12)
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


# ------------------------------------------------------------ the plant of a mismatch case
def _mass_matrix(model: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    return M


@pytest.mark.parametrize("model_name", ["two_link_arm", "ur5e"])
def test_a_plant_with_an_inertia_factor_has_that_factor_on_its_mass_matrix(model_name):
    """Every link's mass and inertia and every joint's armature times s: the joint-space
    mass matrix M(q) is s M(q) at any pose (armature included, it sits on M's diagonal)."""
    from refgov.arm import varied_arm

    arm = load_arm(model_name)
    for s in (0.7, 1.3):
        plant = varied_arm(arm, inertia_scale=s)
        for q in np.random.default_rng(3).uniform(-1.5, 1.5, (5, arm.model.nq)):
            nominal = _mass_matrix(arm.model, q)
            assert np.allclose(_mass_matrix(plant.model, q), s * nominal, rtol=1e-9, atol=1e-12)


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
        expected = _mass_matrix(model, q) + mass * jac.T @ jac
        assert np.allclose(_mass_matrix(plant.model, q), expected, rtol=1e-9, atol=1e-9)


def test_a_payload_on_a_rotated_inertial_frame_is_refused_naming_it():
    from refgov.arm import varied_arm

    with pytest.raises(ModelError, match="inertial frame"):
        varied_arm(load_arm("ur5e"), payload_kg=0.5)
    with pytest.raises(ModelError, match=r"-0\.5 kg"):
        varied_arm(load_arm(), payload_kg=-0.5)
