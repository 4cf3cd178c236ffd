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


def test_the_widened_chain_check_implies_every_references_own(terminal_setup):
    """``chain`` first judges all references at r_0 with the errors widened by
    |r_k - r_0|: whenever that passes, each reference's own set (its levels through the
    switches) keeps every limit too; a plan of nearly equal references (an arm at rest)
    passes it with one model evaluation, a far-reaching one does not."""
    arm, kp, _, terminal = terminal_setup
    rng = np.random.default_rng(5)
    n = arm.n
    lo, hi = joint_ranges(arm)
    half_kp = np.sqrt(0.5 * kp)
    passed = failed = 0
    for _ in range(60):
        r0 = lo + (hi - lo) * (0.1 + 0.8 * rng.random(n))
        spread = rng.choice([1e-9, 1e-4, 1e-2, 0.3])
        refs = r0 + spread * rng.normal(size=(8, n))
        x = np.concatenate((r0 + rng.choice([0.0, 1e-3]) * rng.normal(size=n), np.zeros(n)))
        energy = error_energy(x[:n], x[n:], refs[0], kp)
        levels = [energy]
        for k in range(1, len(refs)):
            energy = (np.sqrt(energy) + half_kp * np.abs(refs[k] - refs[k - 1])) ** 2
            levels.append(energy)
        if terminal._widened(refs, np.array(levels)):
            passed += 1
            assert all(terminal.holds(r, c) for r, c in zip(refs, levels, strict=True))
        else:
            failed += 1
    assert passed and failed, (passed, failed)
    # toward a joint limit: r_1 is 0.7 d closer to it than r_0 (d from r_0 to the limit),
    # its set's error bound is the jump itself, so r_1's set crosses the limit
    d = 0.05
    r0 = 0.5 * (lo + hi)
    r0[0] = arm.joint_limits_rad[0, 1] - d
    refs = np.array([r0, r0 + 0.7 * d * np.eye(n)[0]])
    rest = np.concatenate((r0, np.zeros(n)))
    assert not terminal.holds(refs[1], 0.5 * kp * (refs[1] - r0) ** 2 * (1.0 - SHRINK))
    assert not terminal.chain(rest, refs)
    calls = []
    real = terminal.mass_gravity
    terminal.mass_gravity = lambda q: calls.append(1) or real(q)
    try:
        r0 = 0.5 * (lo + hi)
        refs = r0 + 1e-9 * rng.normal(size=(60, n))
        assert terminal.chain(np.concatenate((r0, np.zeros(n))), refs)
        assert len(calls) <= 1, len(calls)
    finally:
        del terminal.mass_gravity
