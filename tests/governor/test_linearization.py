"""The closed-loop linearisation with MuJoCo (refgov.governor.linearization): its scratch
model (no friction, no joint-limit constraint, the constraint stages it has nothing for
switched off) and the linearisation against finite differences, ``mj_step`` and the
ideal computed-torque loop."""

from __future__ import annotations

import mujoco
import numpy as np

from helpers.dynamics import arm_mass
from helpers.governor import random_states
from helpers.paper import KD, KP
from refgov.arm import arm_from_model
from refgov.governor.linearization import Linearizer
from refgov.simulation import RunConfig, run


def _ideal_loop(h: float, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Computed-torque loop qd+ = qd + K (kp (r - q) - kd qd), q+ = q + h qd+.

    K = h I is the ideal Euler step; K = h (M + h D)^-1 M is MuJoCo's Euler step with its
    implicit joint damping D (MuJoCo's default ``eulerdamp``).
    """
    n = KP.size
    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, n))
    A[n:, :n] = -K * KP[None, :]
    A[n:, n:] = np.eye(n) - K * KD[None, :]
    A[:n, :n] = np.eye(n) + h * A[n:, :n]
    A[:n, n:] = h * A[n:, n:]
    B[n:] = K * KP[None, :]
    B[:n] = h * B[n:]
    return A, B


def test_skipped_constraint_stages_change_nothing(arm, linearizer):
    """The scratch model switches off collision and constraint stages it has nothing for;
    the linearisation is then the one of the same model with the stages on."""
    dsbl = mujoco.mjtDisableBit
    skipped = int(dsbl.mjDSBL_CONTACT | dsbl.mjDSBL_CONSTRAINT)
    assert linearizer.model.opt.disableflags & skipped == skipped
    assert arm.model.opt.disableflags & skipped == 0  # the plant keeps them
    full = Linearizer(arm, KP, KD)
    full.model.opt.disableflags &= ~skipped
    for x, r in random_states(arm, seed=31, count=8):
        fast, slow = linearizer.linearize(x, r), full.linearize(x, r)
        np.testing.assert_allclose(fast.closed, slow.closed, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast.torque, slow.torque, rtol=0, atol=1e-9)


def test_scratch_model_drops_joint_limits_keeps_other_constraints(arm):
    """The prediction model has no joint-limit constraint (the rows keep the arm inside
    its range, where that force is zero): with limits only, the stages are skipped; an
    equality constraint keeps them on."""
    model = arm.new_model()
    model.jnt_limited[:] = 1
    limited = arm_from_model(model)
    dsbl = mujoco.mjtDisableBit
    lin = Linearizer(limited, KP, KD)
    assert not lin.model.jnt_limited.any()
    assert limited.model.jnt_limited.all()  # the arm (the plant's model) keeps them
    assert lin.model.opt.disableflags & int(dsbl.mjDSBL_CONSTRAINT)
    spec = mujoco.MjSpec.from_file(str(arm.path))
    spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1="shoulder", name2="elbow", active=False)
    coupled = arm_from_model(spec.compile(), arm.path)
    assert Linearizer(coupled, KP, KD).model.opt.disableflags & int(dsbl.mjDSBL_CONSTRAINT) == 0


def test_prediction_on_a_limit_is_finite_and_the_arm_moves():
    """The Panda started on its joint-4 limit: MuJoCo's limit force is active there, and
    in the prediction model it overflowed the horizon (every step held the reference)."""
    result = run(
        RunConfig(
            "governor-constrained",
            model="panda",
            initial_rad=(0, 0, 0, -0.0698, 0, 0, 0),
            duration_s=2.0,
        )
    )
    gov = result.metrics["governor"]
    assert gov["fallbacks"] == {}
    assert max(result.metrics["torque_violation_nm"]) == 0.0
    assert np.abs(result.metrics["final_admissible_error_rad"]).max() < 1e-3


def test_scratch_model_has_no_friction_and_arm_keeps_it(arm, linearizer, runs):
    paper_fs = [1.519, 0.932]  # the model file's frictionloss (paper's Coulomb levels)
    assert linearizer.model is not arm.model
    np.testing.assert_array_equal(linearizer.model.dof_frictionloss, 0.0)
    np.testing.assert_array_equal(arm.model.dof_frictionloss[arm.dof_ids], paper_fs)
    assert np.all(arm.model.actuator_ctrllimited[arm.actuator_ids])
    linearizer.linearize(np.array([0.3, -0.2, 0.5, -1.0]), np.array([0.4, 0.1]))
    np.testing.assert_array_equal(arm.model.dof_frictionloss[arm.dof_ids], paper_fs)
    # a governor run leaves its arm (the plant's and the PD's model) untouched too
    result = runs("governor-constrained")
    np.testing.assert_array_equal(result.arm.model.dof_frictionloss[arm.dof_ids], paper_fs)
    np.testing.assert_array_equal(result.arm.coulomb_nm, paper_fs)
    gov_model = result.supervisor.linearizer.model
    assert gov_model is not result.arm.model
    np.testing.assert_array_equal(gov_model.dof_frictionloss, 0.0)


def test_torque_jacobians_match_finite_differences(arm, linearizer):
    eps = 1e-6
    for x, r in random_states(arm, seed=11, count=12):
        lin = linearizer.linearize(x, r)
        mass = arm_mass(arm, x[:2])
        # T_r = M(q) Kp: column c of M scaled by kp_c. mjd_inverseFD differences the
        # (qacc-linear) inverse dynamics with step 1e-6, so only rounding enters: about
        # 2e-16 |tau| / 1e-6; measured <= 2.2e-8 relative. Bound 1e-6 relative.
        assert np.abs(lin.T_r - mass * KP[None, :]).max() <= 1e-6 * np.abs(mass * KP).max()
        # T_x against central differences of the torque map, column by column.
        # mjd_inverseFD uses forward differences (truncation ~ eps |d2 tau / dx2|);
        # measured <= 2.3e-6 relative here, 1.6e-5 at other seeded states (the q2
        # column, where M(q) curves). Bound 1e-4 relative.
        fd = np.empty((2, 4))
        for c in range(4):
            e = np.zeros(4)
            e[c] = eps
            fd[:, c] = (linearizer.torque(x + e, r) - linearizer.torque(x - e, r)) / (2 * eps)
        rel = np.abs(lin.T_x - fd).max(axis=0) / np.abs(fd).max(axis=0)
        assert np.all(rel <= 1e-4), rel
        # the affine torque model is exact at the linearisation point
        tau = lin.T_x @ x + lin.T_r @ r + lin.t_c
        np.testing.assert_allclose(tau, linearizer.torque(x, r), rtol=1e-12, atol=1e-9)


def test_one_step_model_matches_mj_step(arm, linearizer):
    model = linearizer.model  # frictionless, unsaturated: what the model claims to be
    data = mujoco.MjData(model)
    rng = np.random.default_rng(5)

    def step(x, r):
        data.qpos[arm.qpos_ids] = x[:2]
        data.qvel[arm.dof_ids] = x[2:]
        data.ctrl[arm.actuator_ids] = linearizer.torque(x, r) / arm.gear
        data.time = 0.0
        mujoco.mj_step(model, data)
        return np.concatenate([data.qpos[arm.qpos_ids], data.qvel[arm.dof_ids]])

    for x, r in random_states(arm, seed=7, count=10):
        lin = linearizer.linearize(x, r)
        # exact at the linearisation point (c_h is defined by it)
        assert np.abs(step(x, r) - (lin.A_h @ x + lin.B_h @ r + lin.c_h)).max() <= 1e-12
        dx, dr = rng.normal(size=4), rng.normal(size=2)
        for s in (1e-1, 1e-2, 1e-3, 1e-4):
            xs, rs = x + s * dx, r + s * dr
            error = np.abs(step(xs, rs) - (lin.A_h @ xs + lin.B_h @ rs + lin.c_h)).max()
            # error <= a s + b s^2. First order: a = 1e-5, the accuracy of the forward-
            # difference Jacobians (step 1e-6); measured a <= 1.4e-6 over 100 states. A
            # Jacobian wrong by more than 1e-5 fails at small s. Second order: the step's
            # curvature (h^2 times derivatives of M^-1(q) and the bias); measured
            # b <= 9.7e-4 over 100 states (4.1e-4 on these); bound 5e-3.
            assert error <= 1e-5 * s + 5e-3 * s**2, (s, error)


def test_closed_loop_is_ideal_computed_torque_with_explicit_euler(arm):
    # With MuJoCo's implicit Euler damping switched off, the closed loop is exactly the
    # ideal computed-torque loop, up to the forward differences (step 1e-6) of
    # mjd_transitionFD / mjd_inverseFD. Measured deviation <= 3.2e-7 here (4.7e-7 at
    # other seeded states); bound 1e-6.
    model = arm.new_model()
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    explicit = arm_from_model(model, arm.path)
    lin_er = Linearizer(explicit, KP, KD)
    A, B = _ideal_loop(arm.timestep_s, arm.timestep_s * np.eye(2))
    for x, r in random_states(arm, seed=3, count=10):
        for xx, rr in ((x, r), (np.concatenate([x[:2], [0.0, 0.0]]), x[:2])):
            lin = lin_er.linearize(xx, rr)
            assert np.abs(lin.A_h - A).max() <= 1e-6
            assert np.abs(lin.B_h - B).max() <= 1e-6


def test_closed_loop_is_computed_torque_with_mujoco_damping(arm, linearizer):
    # The paper's model (default eulerdamp): MuJoCo integrates joint damping implicitly,
    # so the ideal step becomes qd+ = qd + h (M + h D)^-1 M a. The naive h a differs by
    # ~4e-4 here (h D / M = 0.46 % on joint 2); the damped ideal matches to <= 5.1e-7
    # (B_h at any state; A_h at rest with r = q, away from the d M / d q terms). Bound 1e-6.
    h = arm.timestep_s
    D = np.diag(arm.viscous_nms)
    for x, r in random_states(arm, seed=4, count=10):
        mass = arm_mass(arm, x[:2])
        A, B = _ideal_loop(h, h * np.linalg.solve(mass + h * D, mass))
        assert np.abs(linearizer.linearize(x, r).B_h - B).max() <= 1e-6
        rest = linearizer.linearize(np.concatenate([x[:2], [0.0, 0.0]]), x[:2])
        assert np.abs(rest.A_h - A).max() <= 1e-6
        assert np.abs(rest.B_h - B).max() <= 1e-6
        # ... and the implicit damping is really there (measured 4.4e-4 from h I)
        naive_A, _ = _ideal_loop(h, h * np.eye(2))
        assert np.abs(rest.A_h - naive_A).max() > 1e-5
