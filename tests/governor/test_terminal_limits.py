"""refgov.governor.terminal: the level sets where holding a reference keeps every limit.

* the torque bound of a level set holds at states drawn inside it (the PD law on the
  arm's own model), on the paper's arm, the UR5e and the Panda, and on the boundary of
  large sets of the paper's arm;
* a set that holds keeps its error bounds inside the joint limits and its torque bound
  inside the torque limits, up to the edge of what holds; a reference past a limit has
  no set;
* on the plant (friction and all): holding a reference from the edge of its terminal set
  keeps every limit, and so do the chains of references the sets certify without a
  simulation.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from refgov.arm import load_arm
from refgov.config import RunConfig
from refgov.defaults import resolve
from refgov.governor.terminal import SHRINK, TerminalSet, error_energy
from refgov.pd import PDGains, PDLayer
from refgov.plant import Plant, control_callback

ARMS = ["two_link_arm.xml", "ur5e", "panda"]
HOLD_S = 3.0


def _setup(name: str):
    arm = load_arm(name)
    cfg = resolve(RunConfig("governor-constrained", model=name), arm)
    kp, kd = np.array(cfg.kp), np.array(cfg.kd)
    substeps = round(cfg.sample_time_s / arm.timestep_s)
    return arm, kp, kd, substeps


def _reference(arm, rng: np.random.Generator) -> np.ndarray:
    """A reference drawn over the joint ranges (a joint without limits: one turn)."""
    lim = arm.joint_limits_rad
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
    return rng.uniform(lo, hi)


def _state_on_levels(r, levels, kp, rng, inside=1.0):
    """A state with V_i = inside^2 levels_i: each joint on its ellipse at a random phase."""
    phase = rng.uniform(0.0, 2.0 * np.pi, r.size)
    e = inside * np.sqrt(2.0 * levels / kp) * np.cos(phase)
    qd = inside * np.sqrt(2.0 * levels) * np.sin(phase)
    return r - e, qd


def _edge(accept, lo: float = 0.0, hi: float = 1.0, steps: int = 40) -> float:
    """The largest s in [lo, hi] with ``accept(s)`` (bisection; ``accept(lo)`` holds)."""
    if accept(hi):
        return hi
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if accept(mid) else (lo, mid)
    return lo


def _commanded(arm, kp, kd):
    """torque(r, q, qd): the PD law's torque at (q, qd) holding r, on the arm's own model."""
    model = arm.new_model()
    data = mujoco.MjData(model)
    pd = PDLayer(arm, PDGains(kp, kd))
    zero = np.zeros(arm.n)

    def torque(r, q, qd):
        pd.set_reference(r, zero, zero)
        data.qpos[arm.qpos_ids], data.qvel[arm.dof_ids] = q, qd
        mujoco.mj_forward(model, data)
        return pd.torque(model, data)

    return torque


def _on_plant(arm, kp, kd, substeps, refs, q0, qd0, hold_s=HOLD_S):
    """Each reference of ``refs`` held one sample, the last then ``hold_s``, on the MuJoCo
    plant (friction and all) from (q0, qd0): the angles and the commanded torques."""
    plant = Plant(arm, saturate=True, initial_rad=q0)
    plant.data.qvel[arm.dof_ids] = qd0
    mujoco.mj_forward(plant.model, plant.data)
    pd = PDLayer(arm, PDGains(kp, kd))
    zero = np.zeros(arm.n)
    steps = substeps * len(refs) + round(hold_s / arm.timestep_s)
    q, tau = np.empty((steps, arm.n)), np.empty((steps, arm.n))
    with control_callback(plant.pd_callback(pd)):
        for k in range(steps):
            if k % substeps == 0 and k // substeps < len(refs):
                pd.set_reference(refs[k // substeps], zero, zero)
            q[k] = plant.data.qpos[arm.qpos_ids]
            plant.step()
            tau[k] = pd.last_torque
    return q, tau


def _assert_limits(arm, q, tau, what) -> None:
    lim = arm.joint_limits_rad
    over_q = np.maximum(lim[:, 0] - q.min(axis=0), q.max(axis=0) - lim[:, 1])
    assert np.all(over_q <= 0.0), f"{what}: {over_q} rad past a joint limit"
    over_tau = np.abs(tau).max(axis=0) - arm.torque_limits_nm
    assert np.all(over_tau <= 0.0), f"{what}: {over_tau} N m over a torque limit"


@pytest.mark.parametrize("name", ARMS)
def test_the_torque_bound_holds_inside_the_set(name):
    """|tau| under the PD law at states of {V_i <= c_i} stays within torque_bound(r, c),
    from sets at rest scale (the dead band's speeds, where the Coulomb term counts) to
    sets far larger than a joint limit allows (where the mass matrix's change and the
    Coriolis torques count); most states on the set's boundary."""
    arm, kp, kd, _ = _setup(name)
    sets = TerminalSet(arm, kp, kd)
    torque = _commanded(arm, kp, kd)
    rng = np.random.default_rng(1)
    for _ in range(40):
        r = _reference(arm, rng)
        scale = rng.choice([1e-3, 1.0, 5.0, 50.0])
        levels = 0.5 * rng.uniform(0.02, 2.0, arm.n) ** 2 * scale
        bound = sets.torque_bound(r, levels)
        for k in range(40):
            inside = 1.0 if k % 4 else rng.random()
            q, qd = _state_on_levels(r, levels, kp, rng, inside=inside)
            tau = torque(r, q, qd)
            assert np.all(np.abs(tau) <= bound), (r, levels, np.abs(tau) - bound)


def test_the_torque_bound_holds_on_the_boundary_of_large_sets():
    """The same on the paper's arm for sets a hundred times larger than a joint limit
    allows (errors past a radian, where M(q) changes most along the elbow), 300 states
    on each set's boundary."""
    arm, kp, kd, _ = _setup("two_link_arm.xml")
    sets = TerminalSet(arm, kp, kd)
    torque = _commanded(arm, kp, kd)
    rng = np.random.default_rng(2)
    for i in range(12):
        r = _reference(arm, rng)
        levels = 0.5 * rng.uniform(0.5, 2.0, arm.n) ** 2 * (50.0 if i % 2 else 200.0)
        bound = sets.torque_bound(r, levels)
        for _ in range(300):
            q, qd = _state_on_levels(r, levels, kp, rng)
            tau = torque(r, q, qd)
            assert np.all(np.abs(tau) <= bound), (r, levels, np.abs(tau) - bound)


@pytest.mark.parametrize("name", ARMS)
def test_a_set_that_holds_keeps_the_limits_to_its_edge(name):
    """At the edge of what ``holds`` accepts (the largest energy along a random
    direction), the set {V_i <= energy_i / (1 - SHRINK)} keeps each joint's error bound
    inside its limits and its torque bound inside the torque limits; references drawn
    past a limit have no set."""
    arm, kp, kd, _ = _setup(name)
    sets = TerminalSet(arm, kp, kd)
    rng = np.random.default_rng(5)
    lim = arm.joint_limits_rad
    accepted = 0
    for _ in range(25):
        r = _reference(arm, rng)
        direction = 0.5 * rng.uniform(0.0, 3.0, arm.n) ** 2
        if not sets.holds(r, 0.0 * direction):
            continue
        s = _edge(lambda s, r=r, d=direction: sets.holds(r, s * d), hi=1e3)
        energy = s * direction
        assert sets.holds(r, energy)
        accepted += 1
        levels = energy / (1.0 - SHRINK)
        reach = np.sqrt(2.0 * levels / kp)
        assert np.all(r - reach >= lim[:, 0]) and np.all(r + reach <= lim[:, 1]), (r, reach)
        assert np.all(sets.torque_bound(r, levels) <= arm.torque_limits_nm)
    assert accepted >= 10
    finite = np.isfinite(lim).all(axis=1)
    for j in np.flatnonzero(finite)[:3]:
        beyond = 0.5 * (lim[:, 0] + lim[:, 1])
        beyond[j] = lim[j, 1] + 1e-3
        assert not sets.holds(beyond, np.zeros(arm.n))
        assert not sets.contains(np.concatenate([beyond, np.zeros(arm.n)]), beyond)


@pytest.mark.parametrize("name", ["two_link_arm.xml", "ur5e"])
def test_holding_from_the_edge_of_the_terminal_set_keeps_every_limit_on_the_plant(name):
    """States at the edge of ``contains`` (a random direction of error and speed, scaled
    up until the set no longer holds it), held on the plant for 3 s: every limit holds
    at every physics step."""
    arm, kp, kd, substeps = _setup(name)
    sets = TerminalSet(arm, kp, kd)
    rng = np.random.default_rng(3)
    tried = 0
    while tried < 6:
        r = _reference(arm, rng)
        if not sets.holds(r, np.zeros(arm.n)):
            continue
        e_dir, qd_dir = rng.normal(size=arm.n), rng.normal(size=arm.n)

        def state(s, r=r, e_dir=e_dir, qd_dir=qd_dir):
            return np.concatenate([r - s * e_dir, s * qd_dir])

        s = _edge(lambda s, r=r, state=state: sets.contains(state(s), r), hi=10.0)
        x = state(s)
        assert sets.contains(x, r)
        q, tau = _on_plant(arm, kp, kd, substeps, [r], x[: arm.n], x[arm.n :])
        _assert_limits(arm, q, tau, f"holding {r} from {x}")
        tried += 1


@pytest.mark.parametrize("name", ["two_link_arm.xml", "ur5e"])
def test_a_chain_the_sets_certify_keeps_every_limit_on_the_plant(name):
    """From rest at r_0, references stepping toward a random goal (steps of random size,
    some far too large): whenever ``chain`` certifies them (each held one sample, the last
    for ever), the plant keeps every limit along them; both outcomes occur."""
    arm, kp, kd, substeps = _setup(name)
    sets = TerminalSet(arm, kp, kd)
    rng = np.random.default_rng(9)
    outcomes = {True: 0, False: 0}
    for _ in range(16):
        r0 = _reference(arm, rng)
        if not sets.holds(r0, np.zeros(arm.n)):
            continue
        goal = _reference(arm, rng)
        share = rng.choice([1e-3, 1e-2, 0.1, 0.5])
        refs = r0 + np.outer(share * np.arange(4), goal - r0)
        x = np.concatenate([r0, np.zeros(arm.n)])
        certified = sets.chain(x, refs)
        outcomes[certified] += 1
        if certified:
            q, tau = _on_plant(arm, kp, kd, substeps, refs, r0, np.zeros(arm.n))
            _assert_limits(arm, q, tau, f"the chain {refs.tolist()}")
    assert outcomes[True] and outcomes[False], outcomes


def test_the_energy_is_the_error_dynamics_energy():
    """V_i = (qd_i^2 + Kp_i e_i^2) / 2, per joint and over a batch of states."""
    kp = np.array([450.0, 60.0])
    q, qd, r = np.array([0.1, -0.2]), np.array([0.3, -0.4]), np.array([0.5, 0.0])
    expected = 0.5 * (qd**2 + kp * (r - q) ** 2)
    np.testing.assert_allclose(error_energy(q, qd, r, kp), expected, rtol=1e-15)
    batch = error_energy(np.stack([q, r]), np.stack([qd, 0 * qd]), r, kp)
    np.testing.assert_allclose(batch, np.stack([expected, np.zeros(2)]), rtol=1e-15)
