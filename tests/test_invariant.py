"""refgov.invariant and refgov.model_bounds: the held PD loop's invariant sets.

* the model terms: N(q, qd) = g(q) + qd^T C(q) qd and M(q) as MuJoCo computes them;
* the bounds over a box hold against dense independent sampling, and the torque bound of
  a set holds for states sampled on its boundary (paper arm, UR5e, Panda);
* the levels are the largest of their form (a torque row or every joint cap binds);
* holding the reference on the MuJoCo plant from states on a set's boundary, for 10 s:
  every limit holds at every physics step; on the frictionless arms the set is
  invariant (V_i <= c_i), on the paper's arm the state leaves it by less than the
  friction allowance;
* bad input raises project errors.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from refgov.arm import arm_from_model, load_arm
from refgov.defaults import resolve
from refgov.errors import ConfigError, ModelError
from refgov.invariant import (
    HoldSet,
    error_energy,
    error_radius,
    friction_allowance,
    radius_level,
)
from refgov.model_bounds import ModelBounds, TermEvaluator
from refgov.pd import PDGains, PDLayer
from refgov.plant import Plant, control_callback
from refgov.simulation import RunConfig

ARMS = ["two_link_arm.xml", "ur5e", "panda"]


def _setup(name: str) -> tuple:
    arm = load_arm(name)
    cfg = resolve(RunConfig("erg", model=name), arm)
    kp, kd = np.array(cfg.kp), np.array(cfg.kd)
    return arm, kp, kd


def _references(sets: HoldSet, rng: np.random.Generator, count: int) -> list:
    """``count`` admissible references drawn uniformly from the joint ranges."""
    out = []
    while len(out) < count:
        hold = sets.hold(rng.uniform(sets.lo, sets.hi))
        if hold.admissible:
            out.append(hold)
    return out


def _boundary_state(hold, kp, rng) -> tuple[np.ndarray, np.ndarray]:
    """A state on the set's boundary: every joint on its ellipse (e, qd / sqrt(Kp))."""
    phase = rng.uniform(0.0, 2.0 * np.pi, hold.reference.size)
    e = hold.radius_rad * np.cos(phase)
    qd = np.sqrt(kp) * hold.radius_rad * np.sin(phase)
    return hold.reference - e, qd


@pytest.mark.parametrize("name", ARMS)
def test_terms_are_mujocos(name):
    arm = load_arm(name)
    terms = TermEvaluator(arm)
    model = arm.new_model()
    data = mujoco.MjData(model)
    full = np.zeros((model.nv, model.nv))
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = rng.uniform(-2.0, 2.0, arm.n)
        qd = rng.uniform(-4.0, 4.0, arm.n)
        data.qpos[arm.qpos_ids], data.qvel[arm.dof_ids] = q, qd
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, full)
        mass, gravity = terms.mass_gravity(q)
        np.testing.assert_allclose(mass, full[np.ix_(arm.dof_ids, arm.dof_ids)], atol=1e-12)
        np.testing.assert_allclose(terms.bias(q, qd), data.qfrc_bias[arm.dof_ids], atol=1e-10)
        quad = np.einsum("ijk,j,k->i", terms.coriolis(q), qd, qd)
        np.testing.assert_allclose(gravity + quad, data.qfrc_bias[arm.dof_ids], atol=1e-9)


@pytest.mark.parametrize("name", ARMS)
def test_bounds_hold_over_boxes_against_dense_sampling(name):
    arm, kp, kd = _setup(name)
    sets = HoldSet(arm, kp, kd)
    terms = TermEvaluator(arm)
    bounds = sets.bounds
    rng = np.random.default_rng(11)  # not the estimate's seed
    worst = 0.0
    for hold in _references(sets, rng, 12):
        r, half = hold.reference, hold.radius_rad
        mass0, gravity0 = terms.mass_gravity(r)
        mass_hi = bounds.mass_bound(mass0, half)
        gravity_hi = bounds.gravity_bound(gravity0, half)
        corners = rng.choice([-1.0, 1.0], size=(40, arm.n))
        inside = rng.uniform(-1.0, 1.0, size=(160, arm.n))
        for unit in np.vstack([corners, inside]):
            q = r + unit * half
            speed = np.sqrt(kp) * half * rng.choice([-1.0, 1.0], arm.n)
            mass, gravity = terms.mass_gravity(q)
            assert np.all(np.abs(mass) <= mass_hi + 1e-12)
            assert np.all(np.abs(gravity) <= gravity_hi + 1e-9)
            quad = terms.bias(q, speed) - gravity
            assert np.all(np.abs(quad) <= bounds.coriolis_bound(np.abs(speed)) + 1e-9)
        # the commanded torque of states on the set's boundary stays in the budget
        for _ in range(60):
            q, qd = _boundary_state(hold, kp, rng)
            mass, _ = terms.mass_gravity(q)
            tau = (
                mass @ (kp * (r - q) - kd * qd)
                + terms.bias(q, qd)
                + arm.viscous_nms * qd
                + arm.coulomb_nm * np.sign(qd)
            )
            worst = max(worst, float(np.max(np.abs(tau) / sets.budget_nm)))
    assert 0.3 < worst <= 1.0  # in the budget, and the sets are not trivially small


@pytest.mark.parametrize("name", ARMS)
def test_levels_are_the_largest_of_their_form(name):
    arm, kp, kd = _setup(name)
    sets = HoldSet(arm, kp, kd)
    terms = TermEvaluator(arm)
    for hold in _references(sets, np.random.default_rng(2), 8):
        r, radius = hold.reference, hold.radius_rad
        # radius 0: the static torque of holding r, its Coulomb compensation fully on
        static = np.abs(terms.mass_gravity(r)[1]) + arm.coulomb_nm
        np.testing.assert_allclose(sets.torque_bound(r, np.zeros(arm.n)), static, atol=1e-12)
        room = sets.limit_distance(r)
        capped = np.isclose(radius, room, rtol=0, atol=1e-12)
        tau = sets.torque_bound(r, radius)
        assert np.all(tau <= sets.budget_nm * (1 + 1e-12))
        np.testing.assert_allclose(hold.levels, radius_level(radius, kp))
        if capped.all():
            continue
        # the free joints share one radius; a little more breaks a torque row
        assert np.ptp(radius[~capped]) < 1e-12
        more = np.where(capped, radius, radius * (1 + 1e-6))
        assert np.any(sets.torque_bound(r, more) > sets.budget_nm)


def _hold_on_plant(arm, kp, kd, r, q0, qd0, seconds):
    """Hold r on the saturated MuJoCo plant from (q0, qd0); returns (q, qd, tau_cmd)."""
    plant = Plant(arm, saturate=True, initial_rad=q0)
    plant.data.qvel[arm.dof_ids] = qd0
    mujoco.mj_forward(plant.model, plant.data)
    pd = PDLayer(arm, PDGains(kp, kd))
    pd.set_reference(r, np.zeros(arm.n), np.zeros(arm.n))
    steps = round(seconds / arm.timestep_s)
    q, qd, tau = (np.empty((steps, arm.n)) for _ in range(3))
    with control_callback(plant.pd_callback(pd)):
        for k in range(steps):
            q[k], qd[k] = plant.data.qpos[arm.qpos_ids], plant.data.qvel[arm.dof_ids]
            plant.step()
            tau[k] = pd.last_torque
    return q, qd, tau


@pytest.mark.parametrize("name", ARMS)
def test_holding_the_reference_keeps_every_limit_on_the_plant(name):
    arm, kp, kd = _setup(name)
    room = friction_allowance(arm, kp)
    sets = HoldSet(arm, kp, kd, allowance_rad=room)
    rng = np.random.default_rng(7)
    lim = arm.joint_limits_rad
    for hold in _references(sets, rng, 3):
        q0, qd0 = _boundary_state(hold, kp, rng)
        assert sets.margin(q0, qd0, hold.reference) == pytest.approx(0.0, abs=1e-12)
        q, qd, tau = _hold_on_plant(arm, kp, kd, hold.reference, q0, qd0, 10.0)
        assert np.all(np.abs(tau) <= arm.torque_limits_nm), np.abs(tau).max(axis=0)
        assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])
        radius = error_radius(q, qd, hold.reference, kp)
        if np.any(arm.coulomb_nm > 0):
            assert np.all(radius <= hold.radius_rad + room)
        else:  # frictionless: invariant up to the physics step's own error
            energy = error_energy(q, qd, hold.reference, kp)
            assert np.all(energy <= hold.levels * (1 + 1e-3) + 1e-12)
            assert energy[-1].sum() < 1e-3 * hold.levels.sum()  # and it decays


def test_margin_contains_and_admissibility():
    arm, kp, kd = _setup("two_link_arm.xml")
    sets = HoldSet(arm, kp, kd)
    r = np.array([0.3, 1.0])
    hold = sets.hold(r)
    assert hold.admissible
    assert sets.margin(r, np.zeros(2), r) == pytest.approx(hold.radius_rad.min())
    assert sets.contains(r, np.zeros(2), r)
    fast = np.sqrt(kp) * hold.radius_rad * 1.01
    assert not sets.contains(r, fast, r)
    beyond = np.array([arm.joint_limits_rad[0, 1] + 0.01, 0.0])
    assert not sets.hold(beyond).admissible
    assert sets.margin(beyond, np.zeros(2), beyond) == -np.inf
    # the friction allowance shrinks the sets; none on a frictionless arm
    room = friction_allowance(arm, kp)
    assert np.all(room > 0)
    smaller = HoldSet(arm, kp, kd, allowance_rad=room).hold(r)
    assert np.all(smaller.radius_rad < hold.radius_rad)
    ur5e, kp6, _ = _setup("ur5e")
    assert np.all(friction_allowance(ur5e, kp6) == 0)


SLIDE = """
<mujoco>
  <worldbody>
    <body>
      <joint name="s" type="slide" axis="1 0 0" limited="false"/>
      <geom type="box" size="0.1 0.1 0.1" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="s" ctrlrange="-10 10"/></actuator>
</mujoco>
"""


def test_bad_input_raises_project_errors():
    arm, kp, kd = _setup("two_link_arm.xml")
    with pytest.raises(ConfigError, match="expected 2 gains"):
        HoldSet(arm, kp[:1], kd)
    with pytest.raises(ConfigError, match="kp > 0"):
        HoldSet(arm, np.array([450.0, -1.0]), kd)
    with pytest.raises(ConfigError, match="allowance_rad"):
        HoldSet(arm, kp, kd, allowance_rad=np.array([0.0, -1e-3]))
    with pytest.raises(ConfigError, match="shape"):
        HoldSet(arm, kp, kd, shape=np.array([1.0, 0.0]))
    with pytest.raises(ModelError, match="samples"):
        ModelBounds.estimate(arm, samples=0)
    slide = arm_from_model(mujoco.MjModel.from_xml_string(SLIDE))
    with pytest.raises(ModelError, match="slide joint 's' has no range"):
        ModelBounds.estimate(slide, samples=1)
