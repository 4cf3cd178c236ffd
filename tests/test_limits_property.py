"""The constrained governor on arms as users bring them (MuJoCo Menagerie's FR3, torque
limits as joint actuatorfrcrange, Coulomb friction; Menagerie's iiwa 14 with KUKA's data
sheet torques given as ``torque_limit_nm``): on random motions (seeded; starts anywhere
inside the ranges, targets up to 0.2 rad beyond them) the commanded torque never passes
its limit and no joint passes its range; the motions that once broke this are kept below
as tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from refgov.arm import load_arm
from refgov.simulation import RunConfig, run

MODELS = Path(__file__).resolve().parent / "models"
TORQUE_TOL_NM = 1e-6
JOINT_TOL_RAD = 1e-6
IIWA_LIMITS_NM = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)  # KUKA's data sheet

ARMS = {
    "fr3": (MODELS / "fr3_capsules.xml", None),
    "iiwa14": (MODELS / "iiwa14_capsules.xml", IIWA_LIMITS_NM),
}


def _excess(result) -> tuple[float, float]:
    """(worst torque over its limit N m, worst joint past its range rad) of a run, from
    its trajectory."""
    limits = result.arm.torque_limits_nm
    torque = float((np.abs(result.tau_cmd) - limits).max())
    lim = result.arm.joint_limits_rad
    joint = float(np.maximum(result.q - lim[:, 1], lim[:, 0] - result.q).max())
    return torque, joint


def _run(name: str, initial, target, duration_s: float):
    path, torque_limit = ARMS[name]
    config = RunConfig(
        "governor-constrained",
        model=str(path),
        initial_rad=tuple(float(v) for v in initial),
        target_rad=tuple(float(v) for v in target),
        duration_s=duration_s,
        torque_limit_nm=torque_limit,
    )
    return run(config)


@pytest.mark.parametrize("name", list(ARMS))
def test_random_motions_keep_the_limits(name):
    arm = load_arm(ARMS[name][0])
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(0)
    failures = []
    for _ in range(5):
        initial = rng.uniform(lo + 0.01, hi - 0.01)
        target = rng.uniform(lo - 0.2, hi + 0.2)
        torque, joint = _excess(_run(name, initial, target, duration_s=1.0))
        if torque > TORQUE_TOL_NM or joint > JOINT_TOL_RAD:
            failures.append((initial.round(4).tolist(), target.round(4).tolist(), torque, joint))
    assert failures == []


# Found by the same draws at seed 1 (20 motions of 1.5 s per arm) before the certified
# plan (issue 18): the commanded torque passed a limit mid-motion with no fallback and no
# warning from the governor (5.19 N m over fr3_joint2's 87 N m at t = 0.084 s; 2.71 N m
# over iiwa joint3's 176 N m at t = 0.34 s). The plan applied is now certified on the
# arm's own model, physics step by physics step.
SILENT_EXCESS = {
    "fr3-joint2": (
        "fr3",
        (-0.6538, 0.7992, 0.8896, -1.7943, 2.0544, 3.053, 1.8653),
        (-0.9314, 0.1733, -1.8834, 0.0355, -1.544, 1.4676, -2.7452),
    ),
    "iiwa14-joint3": (
        "iiwa14",
        (-2.0069, 1.959, 0.095, -1.6014, 0.7303, 1.1534, 0.688),
        (2.6432, -2.1127, 0.1811, -0.1866, -2.7721, 0.6485, 2.2952),
    ),
}


@pytest.mark.parametrize("case", list(SILENT_EXCESS))
def test_motions_that_once_passed_a_torque_limit_without_a_fallback(case):
    name, initial, target = SILENT_EXCESS[case]
    result = _run(name, initial, target, duration_s=0.5)
    assert result.metrics["governor"]["fallbacks"] == {}
    torque, joint = _excess(result)
    assert torque <= TORQUE_TOL_NM and joint <= JOINT_TOL_RAD, (torque, joint)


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
    result = _run("fr3", initial, target, duration_s=1.5)
    gov = result.metrics["governor"]
    assert gov["fallbacks"] and gov["certified_fallback_steps"] > 0  # the case it covers
    torque, joint = _excess(result)
    assert torque <= TORQUE_TOL_NM and joint <= JOINT_TOL_RAD, (torque, joint)


def test_the_certifier_steps_the_servo_converted_friction_arm_as_the_plant_does():
    """The certification's simulated state one sample on is the state the plant then
    measures, to the certificate's tolerance (1e-9), at every step a simulated
    certificate covers: the converted servos, the folded actuatorfrcrange, the
    friction and the control law act the same in both."""
    from refgov.governor.certify import MATCH_TOL

    holder: dict = {}

    def factory(config, arm, reference):
        from refgov.supervisors import build_governor

        holder["gov"] = build_governor(config, arm, reference)
        return holder["gov"]

    path, _ = ARMS["fr3"]
    initial, target = FALLBACK_MOTIONS["fr3-12"]
    checked = []
    original = None

    def admit(ctx, x, *args, **kwargs):
        previous = holder["gov"].certified.certificate
        if previous is not None and previous.states is not None and previous.terminal > 0:
            checked.append(float(np.abs(previous.states[0, 1] - x).max()))
        return original(ctx, x, *args, **kwargs)

    config = RunConfig(
        "governor-constrained",
        model=str(path),
        initial_rad=initial,
        target_rad=target,
        duration_s=0.6,
    )

    def patched(config, arm, reference):
        nonlocal original
        gov = factory(config, arm, reference)
        original = gov.certified.admit
        gov.certified.admit = admit
        return gov

    run(config, supervisor=patched)
    assert len(checked) > 5
    assert max(checked) <= MATCH_TOL
