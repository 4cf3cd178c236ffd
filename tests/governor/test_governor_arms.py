"""The constrained governor on the shipped 6- and 7-DOF arms (vertical, gravity): from
``home``, over random targets inside their ranges and over moves that drive the shoulder
joints into their torque limits, the commanded torque never passes a limit (1e-6 N m), no
joint passes its limit, and the arm settles within 1 deg of the admissible target."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from refgov.arm import load_arm
from refgov.simulation import RunConfig, run

TORQUE_TOL_NM = 1e-6
JOINT_TOL_RAD = 1e-6
SETTLED_RAD = math.radians(1.0)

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


def _check(result) -> None:
    m = result.metrics
    arm = result.arm
    over = np.abs(result.tau_cmd).max(axis=0) - arm.torque_limits_nm
    assert np.all(over <= TORQUE_TOL_NM), f"torque over its limit by {over} N m"
    lim = arm.joint_limits_rad
    assert np.all(result.q <= lim[:, 1] + JOINT_TOL_RAD)
    assert np.all(result.q >= lim[:, 0] - JOINT_TOL_RAD)
    error = np.abs(m["final_admissible_error_rad"])
    assert np.all(error <= SETTLED_RAD), error
    gov = m["governor"]
    assert gov["fallbacks"] == {} and gov["refinement_cap_steps"] == 0


@pytest.mark.parametrize("move", list(HARD_MOVES))
def test_moves_into_the_shoulder_torque_limits(move):
    model, target = HARD_MOVES[move]
    arm = ARMS[model]
    config = RunConfig(
        "governor-constrained", model=model, keyframe="home", target_rad=target, duration_s=4.0
    )
    result = run(config, arm)
    _check(result)
    peak = np.abs(result.tau_cmd).max(axis=0) / arm.torque_limits_nm
    assert peak[:2].max() >= 0.998, peak  # a shoulder joint rides its limit (0.1 % margin)
    pd = run(RunConfig("pd-saturated", model=model, keyframe="home", target_rad=target), arm)
    assert max(pd.metrics["torque_violation_nm"]) > 10.0  # PD alone breaks it


def _targets(model: str):
    arm = ARMS[model]
    lo = np.maximum(arm.joint_limits_rad[:, 0], -np.pi)
    hi = np.minimum(arm.joint_limits_rad[:, 1], np.pi)
    return st.tuples(*(st.floats(float(a), float(b)) for a, b in zip(lo, hi, strict=True)))


@pytest.mark.parametrize("model", list(ARMS))
def test_random_targets_from_home(model):
    @settings(
        max_examples=10,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(_targets(model))
    def check(target):
        config = RunConfig(
            "governor-constrained", model=model, keyframe="home", target_rad=target, duration_s=4.0
        )
        _check(run(config, ARMS[model]))

    check()
