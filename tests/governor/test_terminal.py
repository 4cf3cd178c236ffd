"""The terminal sets (refgov.governor.terminal), on the paper's arm, the UR5e and the Panda:

* from any state in the terminal set of a reference, holding that reference keeps every
  joint and torque limit: 10 s on the plant (friction and all), random references and
  states;
* the terminal sets' torque bound holds against the PD's own torque at random states of
  the level set.
"""

from __future__ import annotations

import numpy as np

from helpers.governor import joint_ranges
from refgov.governor.simulate import SampleSimulator
from refgov.governor.terminal import SHRINK, error_energy
from refgov.pd import PDGains, PDLayer, PDMode


def _states_in_sets(arm, terminal, rng, count):
    """(reference, state) pairs with the state in the reference's terminal set, from
    all over the range, at several distances from rest."""
    lo, hi = joint_ranges(arm)
    n = arm.n
    out = []
    for _ in range(20000):
        if len(out) == count:
            break
        r = lo + (hi - lo) * (0.02 + 0.96 * rng.random(n))
        scale = rng.choice([0.01, 0.1, 0.3, 1.0])
        x = np.concatenate((r + scale * rng.normal(0, 0.2, n), scale * rng.normal(0, 1.5, n)))
        if terminal.contains(x, r):
            out.append((r, x))
    assert len(out) == count, "the sets hold too few of the drawn states"
    return out


def test_holding_from_any_state_in_a_terminal_set_keeps_every_limit(terminal_setup):
    arm, kp, kd, terminal = terminal_setup
    rng = np.random.default_rng(3)
    sim = SampleSimulator(arm, PDGains(kp, kd), PDMode.PHYSICS, 0.01)
    lim = arm.joint_limits_rad
    for r, x in _states_in_sets(arm, terminal, rng, 12):
        q, qd, tau, _ = sim.simulate(x, r[None, :], 10_000)  # 10 s holding r
        coulomb = arm.coulomb_nm * np.where(np.abs(qd) > 0.01, np.sign(qd), 0.0)
        assert np.all(np.abs(tau + coulomb) <= arm.torque_limits_nm), (r, x)
        with np.errstate(invalid="ignore"):
            assert not np.any(q > lim[:, 1]) and not np.any(q < lim[:, 0]), (r, x)


def test_the_torque_bound_holds_on_the_level_set(terminal_setup):
    """At random states with V_i <= c_i (the errors and speeds anywhere in the set) the
    PD's commanded torque holding r, from MuJoCo's inverse dynamics, is within the bound."""
    arm, kp, kd, terminal = terminal_setup
    rng = np.random.default_rng(4)
    n = arm.n
    pd = PDLayer(arm, PDGains(kp, kd), PDMode.PHYSICS)
    model = arm.new_model()
    import mujoco

    data = mujoco.MjData(model)
    for r, x in _states_in_sets(arm, terminal, rng, 6):
        levels = error_energy(x[:n], x[n:], r, kp) / (1.0 - SHRINK)
        bound = terminal.torque_bound(r, levels)
        pd.set_reference(r, np.zeros(n), np.zeros(n))
        for _ in range(200):  # states of the set: each joint on its own ellipse
            angle = rng.uniform(0, 2 * np.pi, n)
            share = levels * rng.uniform(0.0, 1.0, n)
            e = np.sqrt(2 * share / kp) * np.cos(angle)
            speed = np.sqrt(2 * share) * np.sin(angle)
            data.qpos[arm.qpos_ids] = r - e
            data.qvel[arm.dof_ids] = speed
            mujoco.mj_forward(model, data)
            tau = pd.torque(model, data)
            assert np.all(np.abs(tau) <= bound + 1e-9), (tau, bound)
