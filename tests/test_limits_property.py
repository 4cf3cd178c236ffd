"""The constrained governor on arms as users bring them (MuJoCo Menagerie's FR3, torque
limits as joint actuatorfrcrange, Coulomb friction; Menagerie's iiwa 14 with KUKA's data
sheet torques given as ``torque_limit_nm``): on random motions (seeded; starts anywhere
inside the ranges, targets up to 0.2 rad beyond them) the commanded torque never passes
its limit and no joint passes its range, also on the motions that once broke this
(the applied plan is certified on the arm's own model since)."""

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
    result = _run(name, initial, target, duration_s=0.5)
    assert result.metrics["governor"]["uncertified_steps"] == 0
    torque, joint = _excess(result)
    assert torque <= TORQUE_TOL_NM and joint <= JOINT_TOL_RAD, (torque, joint)
