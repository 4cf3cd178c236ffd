"""refgov.pd: the computed-torque PD layer (paper eq. 11) and its closed loop, on the
paper's arm and from home on the shipped 6- and 7-DOF arms."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from helpers.models import PUBLISHED
from helpers.paper import FD, FS, KD, KP, SAMPLE_S, paper_bias, paper_mass
from refgov.errors import ConfigError
from refgov.pd import PDGains, PDLayer, PDMode, computed_torque, friction_torque
from refgov.simulation import RunConfig, run


def test_friction_torque_hand_numbers():
    qd = np.array([2.0, -0.5])
    np.testing.assert_allclose(
        friction_torque(qd, FD, FS), [1.3 * 2 + 1.519, 0.88 * -0.5 - 0.932], rtol=0, atol=1e-15
    )
    # sign(0) = 0: no Coulomb term at rest
    np.testing.assert_array_equal(friction_torque(np.zeros(2), FD, FS), [0.0, 0.0])


def test_computed_torque_identity_mass_zero_bias():
    e = np.array([0.1, -0.2])
    edot = np.array([1.0, 2.0])
    qdd_ref = np.array([0.5, 0.0])
    tau = computed_torque(np.eye(2), np.zeros(2), np.zeros(2), e, edot, qdd_ref, PDGains.paper())
    # qdd_ref + Kp e + Kd edot = [0.5 + 45 + 10, 0 - 12 + 1.4]
    np.testing.assert_allclose(tau, [55.5, -10.6], rtol=0, atol=1e-12)


def test_computed_torque_full_mass_bias_friction():
    mass = np.array([[2.0, 1.0], [1.0, 3.0]])
    bias = np.array([0.3, -0.1])
    friction = np.array([0.05, 0.02])
    e = np.array([0.1, -0.2])
    edot = np.array([1.0, 2.0])
    qdd_ref = np.array([0.5, 0.0])
    tau = computed_torque(mass, bias, friction, e, edot, qdd_ref, PDGains.paper())
    # M [55.5, -10.6] = [111 - 10.6, 55.5 - 31.8] = [100.4, 23.7]; + bias + friction
    np.testing.assert_allclose(tau, [100.75, 23.62], rtol=0, atol=1e-12)


def test_paper_gains():
    gains = PDGains.paper()
    np.testing.assert_array_equal(gains.kp, KP)
    np.testing.assert_array_equal(gains.kd, KD)


@pytest.mark.parametrize(
    ("kp", "kd", "shown"),
    [
        ([-5.0, 60.0], [10.0, 0.7], "-5.0"),
        ([0.0, 60.0], [10.0, 0.7], "0.0"),
        ([float("nan"), 60.0], [10.0, 0.7], "nan"),
        ([450.0, 60.0], [10.0, -0.25], "-0.25"),
        ([450.0, 60.0], [10.0], "[10.0]"),
    ],
)
def test_pd_gains_validation(kp, kd, shown):
    with pytest.raises(ConfigError) as info:
        PDGains(np.array(kp), np.array(kd))
    assert shown in str(info.value)


def test_pd_gains_zero_kd_is_allowed_and_copied():
    kp = np.array([1.0, 2.0])
    gains = PDGains(kp, np.zeros(2))
    kp[0] = -1.0
    assert gains.kp[0] == 1.0


def test_pd_layer_rejects_wrong_gain_count(arm):
    with pytest.raises(ConfigError, match="2 joints"):
        PDLayer(arm, PDGains(np.ones(3), np.ones(3)))


def test_pd_layer_torque_is_eq11_with_paper_model(arm):
    """PDLayer.torque at random states equals eq. (11) built from the paper's M, N, F."""
    model = arm.new_model()
    data = mujoco.MjData(model)
    pd = PDLayer(arm, PDGains.paper())
    rng = np.random.default_rng(11)
    for _ in range(100):
        q, qd = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-5, 5, 2)
        q_ref, qd_ref, qdd_ref = rng.normal(size=(3, 2))
        data.qpos[:], data.qvel[:] = q, qd
        mujoco.mj_forward(model, data)
        pd.set_reference(q_ref, qd_ref, qdd_ref)
        tau = pd.torque(model, data)
        expected = (
            paper_mass(q) @ (qdd_ref + KP * (q_ref - q) + KD * (qd_ref - qd))
            + paper_bias(q, qd)
            + FD * qd
            + FS * np.sign(qd)
        )
        np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(pd.last_torque, tau)


def test_pd_layer_zoh_holds_torque_until_next_reference(arm):
    model = arm.new_model()
    data = mujoco.MjData(model)
    pd = PDLayer(arm, PDGains.paper(), PDMode.ZOH)
    pd.set_reference(np.ones(2), np.zeros(2), np.zeros(2))
    mujoco.mj_forward(model, data)
    first = pd.torque(model, data).copy()
    data.qpos[:] = [0.5, -0.3]
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(pd.torque(model, data), first)
    pd.set_reference(np.ones(2), np.zeros(2), np.zeros(2))
    fresh = pd.torque(model, data)
    assert not np.allclose(fresh, first)
    expected = paper_mass(data.qpos) @ (KP * (1.0 - data.qpos))
    np.testing.assert_allclose(fresh, expected, rtol=0, atol=1e-9)


def test_first_command_of_paper_step(paper_step):
    # At rest (qd = 0: N = 0, F = 0) the first torque is M(q0) Kp (q_d - q0), q0 = 0.
    np.testing.assert_allclose(
        paper_step.tau_cmd[0], paper_mass(np.zeros(2)) @ (KP * 1.0), rtol=0, atol=1e-9
    )


def test_pd_reaches_reachable_target_without_saturation():
    result = run(
        RunConfig(
            "pd-saturated",
            target_rad=(0.3, 0.4),
            duration_s=4.0,
            reference="quintic",
            quintic_time_s=2.0,
        )
    )
    m = result.metrics
    assert m["diverged"] is False
    assert m["torque_violation_nm"] == [0.0, 0.0]
    assert np.all(np.abs(result.tau_cmd) <= result.arm.torque_limits_nm)
    err = np.array(m["final_error_rad"])
    np.testing.assert_allclose(err, np.array([0.3, 0.4]) - result.q[-1], rtol=0, atol=0)
    assert abs(err[0]) < 1e-3
    # Joint 2 sticks once the PD torque M22 kp2 |e2| drops below Coulomb fs2: the
    # stiction band, with M22 = p2 read from MuJoCo at the final state.
    model = result.arm.new_model()
    data = mujoco.MjData(model)
    data.qpos[:] = result.q[-1]
    mujoco.mj_forward(model, data)
    mass = np.zeros((2, 2))
    mujoco.mj_fullM(model, data, mass)
    band2 = model.dof_frictionloss[1] / (mass[1, 1] * KP[1])
    assert abs(err[1]) <= band2 + 1e-6
    # the arm has stopped
    assert np.all(np.abs(result.qd[-1]) < 1e-2)


def test_step_response_is_the_analytic_second_order(paper_step):
    """Joint 1 under the exact computed-torque law: qdd = Kp e - Kd qd, a step at t = 0."""
    k_end = round(0.3 / 0.001)
    t = paper_step.t[:k_end]
    q1 = paper_step.q[:k_end, 0]
    w = np.sqrt(KP[0])
    zeta = KD[0] / (2 * w)
    wd = w * np.sqrt(1 - zeta**2)
    analytic = 1 - np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
    # Error budget (measured 9.8e-3): almost all of it is the semi-implicit Euler
    # discretisation of this 21 rad/s loop at h = 1 ms (the ideal discrete loop below
    # differs from the analytic curve by 1.0e-2); the rest is friction, see below.
    assert np.abs(q1 - analytic).max() <= 1e-2

    # The same ideal loop, discretised as MuJoCo's Euler step does (v += h a; q += h v):
    # what remains is MuJoCo's soft dry-friction constraint vs the law's fs sign(qd)
    # (at k = 0, qd = 0 so the law does not compensate it) and the implicit damping
    # (measured 6.9e-4 rad).
    h = paper_step.arm.timestep_s
    q, v, ideal = 0.0, 0.0, np.empty(k_end)
    for k in range(k_end):
        ideal[k] = q
        v += h * (KP[0] * (1.0 - q) - KD[0] * v)
        q += h * v
    assert np.abs(q1 - ideal).max() <= 1e-3


def test_zoh_mode_diverges_physics_mode_does_not():
    zoh = run(RunConfig("pd-unconstrained", pd_mode="zoh", duration_s=3.0))
    assert zoh.metrics["diverged"] is True
    assert zoh.metrics["diverged_at_s"] is not None
    assert 0.0 < zoh.metrics["diverged_at_s"] < 3.0
    assert len(zoh.t) < 3000
    # before MuJoCo gave up, the torque was held over each Ts = 50 physics steps
    n_sub = round(SAMPLE_S / 0.001)
    held = zoh.tau_cmd[(np.arange(len(zoh.t)) // n_sub) * n_sub]
    np.testing.assert_array_equal(zoh.tau_cmd, held)
    physics = run(RunConfig("pd-unconstrained", pd_mode="physics", duration_s=3.0))
    assert physics.metrics["diverged"] is False
    assert len(physics.t) == 3000
    assert np.all(np.isfinite(physics.q))


def _double_integrator_zoh(kp, kd, period):
    phi = np.array([[1.0, period], [0.0, 1.0]])
    gamma = np.array([[period**2 / 2], [period]])
    return phi - gamma @ np.array([[kp, kd]])


def test_paper_arithmetic_zoh_double_integrator_spectral_radius():
    """The paper's arithmetic only (no refgov code): the README's 1.031 / 1.020 are the
    discrete eigenvalue magnitudes of the ideal double integrator qdd = u under the PD
    law with u held over Ts. The project's own loop is checked in the next test."""
    rho = [
        max(abs(np.linalg.eigvals(_double_integrator_zoh(kp, kd, SAMPLE_S))))
        for kp, kd in zip(KP, KD, strict=True)
    ]
    assert rho[0] == pytest.approx(1.031, abs=1e-3)
    assert rho[1] == pytest.approx(1.020, abs=1e-3)
    assert min(rho) > 1.0


def _sample_map(arm, mode: PDMode, steps: int, r: np.ndarray) -> np.ndarray:
    """Jacobian of x = [q; qdot] -> x after ``steps`` physics steps of refgov's PDLayer
    on the MuJoCo arm (reference r set at the start, as the layer above sets it), about
    rest at q = r. Dry friction is removed: MuJoCo's soft frictionloss holds the arm at
    rest, which no Jacobian describes."""
    model = arm.new_model()
    model.dof_frictionloss[:] = 0.0
    data = mujoco.MjData(model)
    pd = PDLayer(arm, PDGains.paper(), mode)

    def advance(x):
        data.qpos[:], data.qvel[:] = x[:2], x[2:]
        pd.set_reference(r, np.zeros(2), np.zeros(2))
        for _ in range(steps):
            mujoco.mj_forward(model, data)
            data.ctrl[:] = pd.torque(model, data)
            mujoco.mj_step(model, data)
        return np.concatenate([data.qpos, data.qvel])

    x0 = np.concatenate([r, np.zeros(2)])
    eps = 1e-6
    columns = []
    for c in range(4):
        e = np.zeros(4)
        e[c] = eps
        columns.append((advance(x0 + e) - advance(x0 - e)) / (2 * eps))
    return np.array(columns).T


def _joint_radius(jac: np.ndarray, j: int) -> float:
    block = jac[np.ix_([j, j + 2], [j, j + 2])]
    return float(max(abs(np.linalg.eigvals(block))))


def test_zoh_pd_loop_is_unstable_physics_rate_loop_is_stable(arm):
    """refgov's PD layer on the MuJoCo arm, over one Ts: holding the torque (``zoh``)
    gives spectral radius > 1 on each joint, the PD at every physics step < 1."""
    n_sub = round(SAMPLE_S / arm.timestep_s)
    r = np.array([0.3, 0.5])
    zoh = _sample_map(arm, PDMode.ZOH, n_sub, r)
    physics = _sample_map(arm, PDMode.PHYSICS, n_sub, r)
    # the whole coupled map, and each joint's own block
    assert max(abs(np.linalg.eigvals(zoh))) > 1.005
    assert max(abs(np.linalg.eigvals(physics))) < 0.99
    rho_zoh = [_joint_radius(zoh, j) for j in range(2)]
    rho_physics = [_joint_radius(physics, j) for j in range(2)]
    # measured 1.0241 / 1.0150: below the ideal double integrator's 1.031 / 1.020,
    # since the arm's viscous friction, compensated only at the sample, damps the hold
    ideal = [1.031, 1.020]
    for j in range(2):
        assert 1.005 < rho_zoh[j] < ideal[j], rho_zoh
        # measured 0.778 / 0.983 per Ts (0.995 / 0.9997 per physics step)
        assert rho_physics[j] < 0.99, rho_physics
    # one physics step: the semi-implicit Euler step of the PD law, stable on its own
    one = _sample_map(arm, PDMode.PHYSICS, 1, r)
    h = arm.timestep_s
    for j, (kp, kd) in enumerate(zip(KP, KD, strict=True)):
        step_v = np.array([[1.0, 0.0], [-h * kp, 1.0 - h * kd]])
        step_q = np.array([[1.0, h], [0.0, 1.0]])
        ideal_rho = max(abs(np.linalg.eigvals(step_q @ step_v)))
        assert _joint_radius(one, j) < 1.0
        assert _joint_radius(one, j) == pytest.approx(ideal_rho, abs=1e-3)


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
