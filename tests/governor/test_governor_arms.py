"""The constrained governor on other arms.

* The shipped 6- and 7-DOF arms (vertical, gravity): from ``home``, over random targets
  inside their ranges and over moves that drive the shoulder joints into their torque
  limits, the commanded torque never passes a limit (1e-6 N m), no joint passes its
  limit, and the arm settles within 1 deg of the admissible target.
* Arms as users bring them (MuJoCo Menagerie's FR3, torque limits as joint
  actuatorfrcrange, Coulomb friction; Menagerie's iiwa 14 with KUKA's data sheet torques
  given as ``torque_limit_nm``): on random motions (seeded; starts anywhere inside the
  ranges, targets up to 0.2 rad beyond them) the commanded torque never passes its
  limit and no joint passes its range, also on the motions that once broke this (the
  applied plan is certified on the arm's own model since).
* Nothing hard-codes two joints: a 3-link arm in a vertical plane (gravity acts) runs
  through the PD layer, the governor, the metrics and the recording.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from helpers.checks import (
    JOINT_ROUNDING_RAD,
    TORQUE_ROUNDING_NM,
    assert_nominal_governor_run,
    joint_violation_rad,
    torque_excess_nm,
)
from helpers.models import FR3, IIWA, IIWA_LIMITS_NM
from helpers.motions import home_targets
from helpers.rrd import check_documented_recording, rrd_scalars, run_rerun
from refgov.arm import load_arm
from refgov.rundir import save
from refgov.simulation import RunConfig, run

# ------------------------------------------------------ the shipped 6- and 7-DOF arms


# Moves from home whose PD-alone torque is 1.3 to 8 times a shoulder limit (measured);
# under the governor a shoulder joint rides its limit (peak >= 99.8 % of it).
HARD_MOVES = {
    "ur5e-pan-and-lift": ("ur5e", (2.0, -3.0, 0.5, -1.571, -1.571, 0.0)),
    "ur5e-pan-back-elbow": ("ur5e", (-3.0, -0.3, -2.5, -1.571, -1.571, 0.0)),
    "ur5e-elbow-fold": ("ur5e", (0.0, -1.571, -2.8, -1.571, -1.571, 0.0)),
    "panda-reach-out": ("panda", (2.5, 1.5, 0.0, -1.0, 0.0, 1.571, -0.785)),
    "panda-wind-back": ("panda", (-2.5, -1.5, 2.0, -2.5, 0.0, 3.0, -0.785)),
    "panda-lean-forward": ("panda", (0.0, 1.7, 0.0, -0.3, 0.0, 1.571, -0.785)),
}


ARMS = {name: load_arm(name) for name in ("ur5e", "panda")}


@pytest.mark.slow
@pytest.mark.parametrize("move", list(HARD_MOVES))
def test_moves_into_the_shoulder_torque_limits(move):
    model, target = HARD_MOVES[move]
    arm = ARMS[model]
    config = RunConfig(
        "governor-constrained", model=model, keyframe="home", target_rad=target, duration_s=4.0
    )
    result = run(config, arm)
    assert_nominal_governor_run(result)
    peak = np.abs(result.tau_cmd).max(axis=0) / arm.torque_limits_nm
    assert peak[:2].max() >= 0.998, peak  # a shoulder joint rides its limit (0.1 % margin)
    pd = run(RunConfig("pd-saturated", model=model, keyframe="home", target_rad=target), arm)
    assert max(pd.metrics["torque_violation_nm"]) > 10.0  # PD alone breaks it


@pytest.mark.slow
@pytest.mark.parametrize("model", list(ARMS))
def test_random_targets_from_home(model):
    @settings(
        max_examples=10,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(home_targets(ARMS[model]))
    def check(target):
        config = RunConfig(
            "governor-constrained", model=model, keyframe="home", target_rad=target, duration_s=4.0
        )
        assert_nominal_governor_run(run(config, ARMS[model]))

    check()


# ----------------------------------------------------------- arms as users bring them


MENAGERIE = {
    "fr3": (FR3, None),
    "iiwa14": (IIWA, IIWA_LIMITS_NM),
}


def _excess(result) -> tuple[float, float]:
    """(worst torque over its limit N m, worst joint past its range rad) of a run, from
    its trajectory."""
    return float(torque_excess_nm(result).max()), float(joint_violation_rad(result).max())


def _menagerie_run(name: str, initial, target, duration_s: float):
    path, torque_limit = MENAGERIE[name]
    config = RunConfig(
        "governor-constrained",
        model=str(path),
        initial_rad=tuple(float(v) for v in initial),
        target_rad=tuple(float(v) for v in target),
        duration_s=duration_s,
        torque_limit_nm=torque_limit,
    )
    return run(config)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(MENAGERIE))
def test_random_motions_keep_the_limits(name):
    arm = load_arm(MENAGERIE[name][0])
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(0)
    failures = []
    for _ in range(5):
        initial = rng.uniform(lo + 0.01, hi - 0.01)
        target = rng.uniform(lo - 0.2, hi + 0.2)
        torque, joint = _excess(_menagerie_run(name, initial, target, duration_s=1.0))
        if torque > TORQUE_ROUNDING_NM or joint > JOINT_ROUNDING_RAD:
            failures.append((initial.round(4).tolist(), target.round(4).tolist(), torque, joint))
    assert failures == []


# Found by the same draws at seed 1 (20 motions of 1.5 s per arm), before the plans were
# certified: the commanded torque passed a limit mid-motion with no fallback and no warning.
SILENT_EXCESS = {
    "fr3-joint2": (
        "fr3",
        (-0.6538, 0.7992, 0.8896, -1.7943, 2.0544, 3.053, 1.8653),
        (-0.9314, 0.1733, -1.8834, 0.0355, -1.544, 1.4676, -2.7452),
        "5.19 N m over fr3_joint2's 87 N m at t = 0.084 s",
    ),
    "iiwa14-joint3": (
        "iiwa14",
        (-2.0069, 1.959, 0.095, -1.6014, 0.7303, 1.1534, 0.688),
        (2.6432, -2.1127, 0.1811, -0.1866, -2.7721, 0.6485, 2.2952),
        "2.71 N m over joint3's 176 N m at t = 0.34 s",
    ),
}


@pytest.mark.parametrize("case", list(SILENT_EXCESS))
def test_motions_that_once_passed_a_torque_limit_keep_it(case):
    name, initial, target, _ = SILENT_EXCESS[case]
    result = _menagerie_run(name, initial, target, duration_s=0.5)
    assert result.metrics["governor"]["uncertified_steps"] == 0
    torque, joint = _excess(result)
    assert torque <= TORQUE_ROUNDING_NM and joint <= JOINT_ROUNDING_RAD, (torque, joint)


# The same draws at seed 1 on the FR3 (Coulomb friction on every joint): motions 12 and 19,
# whose hard QP fails and whose plans the certification rejects at some steps, so they
# run on the softened fallback and the certified plan.
FALLBACK_MOTIONS = {
    "fr3-12": (
        (-1.6336, 1.7319, 1.4934, -1.9994, 0.7915, 2.0603, -0.7124),
        (0.0224, -1.9174, -0.0399, -0.0452, -1.29, 3.616, -0.368),
    ),
    "fr3-19": (
        (-2.2253, 1.6431, 1.4648, -2.0624, -2.0572, 2.083, -0.9667),
        (2.2045, -0.3223, -2.5919, -0.1926, 0.7355, 0.8548, -2.488),
    ),
}


@pytest.mark.parametrize("case", list(FALLBACK_MOTIONS))
def test_fallbacks_on_a_friction_arm_keep_the_limits(case):
    initial, target = FALLBACK_MOTIONS[case]
    result = _menagerie_run("fr3", initial, target, duration_s=1.5)
    gov = result.metrics["governor"]
    assert gov["fallbacks"] and gov["certified_fallback_steps"] > 0  # the case it covers
    torque, joint = _excess(result)
    assert torque <= TORQUE_ROUNDING_NM and joint <= JOINT_ROUNDING_RAD, (torque, joint)


def test_the_certifier_steps_the_servo_converted_friction_arm_as_the_plant_does():
    """The certification's simulated state one sample on is the state the plant then
    measures, to the certificate's tolerance (1e-9), at every step a simulated
    certificate covers: the converted servos, the folded actuatorfrcrange, the
    friction and the control law act the same in both."""
    from refgov.governor.certify import MATCH_TOL
    from refgov.supervisors import build_governor

    checked = []

    def factory(config, arm, reference):
        gov = build_governor(config, arm, reference)
        update = gov.update

        def watched(t_s, q, qd, *args, **kwargs):
            previous = gov.certified.certificate
            if previous is not None and previous.states is not None and previous.terminal > 0:
                x = np.concatenate((q, qd))
                checked.append(float(np.abs(previous.states[0, 1] - x).max()))
            return update(t_s, q, qd, *args, **kwargs)

        gov.update = watched
        return gov

    initial, target = FALLBACK_MOTIONS["fr3-12"]
    config = RunConfig(
        "governor-constrained",
        model=str(FR3),
        initial_rad=initial,
        target_rad=target,
        duration_s=0.6,
    )
    run(config, supervisor=factory)
    assert len(checked) > 5
    assert max(checked) <= MATCH_TOL


# ---------------------------------------------------------- three links under gravity


THREE_LINK_KP = np.array([200.0, 200.0, 200.0])


def _config(model: Path, scenario: str) -> RunConfig:
    return RunConfig(
        scenario,
        model=str(model),
        target_rad=(0.5, -0.5, 0.8),
        initial_rad=(0.0, 0.0, 0.0),
        kp=tuple(THREE_LINK_KP),
        kd=(20.0, 20.0, 20.0),
        psi=(10.0, 10.0, 10.0),
        lam=(0.01, 0.01, 0.01),
        duration_s=3.0,
    )


@pytest.fixture(scope="module")
def governed(three_link_model: Path):
    return run(_config(three_link_model, "governor-constrained"))


def test_pd_and_governor_run_on_three_joints(three_link_model: Path, governed) -> None:
    pd = run(_config(three_link_model, "pd-unconstrained"))
    goal = np.array([0.5, -0.5, 0.8])
    for result in (pd, governed):
        assert result.q.shape == (3000, 3)
        assert all(np.all(np.isfinite(a)) for a in result.arrays().values())
        m = result.metrics
        # per joint, in joint order, the values of the arrays
        np.testing.assert_array_equal(
            m["peak_commanded_torque_nm"], np.abs(result.tau_cmd).max(axis=0)
        )
        np.testing.assert_array_equal(m["final_error_rad"], goal - result.q[-1])
        np.testing.assert_allclose(
            m["iae_rad_s"], np.abs(result.target - result.q).sum(axis=0) * 1e-3, rtol=1e-9
        )
        np.testing.assert_allclose(
            m["overshoot_deg"], np.degrees(np.maximum(_past_goal(result.q, goal), 0.0))
        )
    assert governed.metrics["governor"]["steps"] == 60
    # The PD's first command, at rest: M(q0) Kp (goal - q0) + G(q0). Gravity is the whole
    # bias at rest; a PD that dropped it, or mixed the joints up, would differ.
    arm = pd.arm
    data = mujoco.MjData(arm.model)
    mujoco.mj_forward(arm.model, data)
    mass = np.zeros((3, 3))
    mujoco.mj_fullM(arm.model, data, mass)
    expected = mass @ (THREE_LINK_KP * goal) + data.qfrc_bias
    np.testing.assert_allclose(pd.tau_cmd[0], expected, rtol=0, atol=1e-9)
    # the PD alone is handed the goal itself; the governor moves its reference there
    np.testing.assert_array_equal(pd.q_ref, np.tile(goal, (3000, 1)))
    assert np.abs(governed.q_ref[0] - goal).max() > 0.1
    np.testing.assert_allclose(governed.q_ref[-1], goal, rtol=0, atol=0.02)


def _past_goal(q: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Largest excursion past the goal in the direction of travel from 0."""
    direction = np.sign(goal)
    return ((q - goal) * direction).max(axis=0)


def test_governor_keeps_the_torque_limits_against_gravity(governed) -> None:
    limit = governed.arm.torque_limits_nm
    assert np.all(np.abs(governed.tau_cmd).max(axis=0) <= limit)
    assert governed.metrics["joint_violation_rad"] == [0.0, 0.0, 0.0]


def test_governor_settles_within_the_pd_dead_band(governed) -> None:
    arm = governed.arm
    data = mujoco.MjData(arm.model)
    data.qpos[:] = governed.q[-1]
    mujoco.mj_forward(arm.model, data)
    mass = np.zeros((3, 3))
    mujoco.mj_fullM(arm.model, data, mass)
    band = np.abs(np.linalg.inv(mass) / THREE_LINK_KP[:, None]) @ arm.coulomb_nm
    error = np.abs(np.asarray(governed.metrics["final_error_rad"]))
    # measured 0.4 / 1.0 / 2.5 mrad against bands of tens of mrad
    assert np.all(error <= band + 1e-3), (error, band)


def test_three_joint_run_directory_and_recording(governed, tmp_path: Path) -> None:
    out = save(governed, tmp_path / "run")
    assert {p.name for p in out.iterdir()} == {
        "metrics.json",
        "trajectory.npz",
        "config.json",
        "recording.rrd",
    }
    rrd = out / "recording.rrd"
    result = run_rerun("rrd", "verify", str(rrd))
    assert result.returncode == 0, result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(governed.metrics))
    config = json.loads((out / "config.json").read_text())
    assert config["joint_names"] == ["j1", "j2", "j3"]
    assert config["torque_limits_nm"] == [150.0, 150.0, 150.0]
    with np.load(out / "trajectory.npz") as npz:
        assert npz["q"].shape == (3000, 3)
        np.testing.assert_array_equal(npz["tau_cmd"], governed.tau_cmd)
    found = check_documented_recording(
        rrd,
        ["j1", "j2", "j3"],
        governor=True,
        fallback_kinds=set(metrics["governor"]["fallbacks"]),
        geom_kinds={"capsules"},
        nsl=True,
    )
    assert found["/joints/j3/q"]["temporal"] == 3000
    _, values = rrd_scalars(rrd, "/torques/j3/commanded")
    np.testing.assert_array_equal(values, governed.tau_cmd[:, 2])
