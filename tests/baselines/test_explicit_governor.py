"""The explicit reference governor (refgov.baselines.explicit_governor, scenario ``erg``).

* its guarantee over random motions on the nominal plant (random starts anywhere in the
  joint range, targets anywhere in it and beyond it; the paper's arm, the UR5e and the
  Panda): the commanded torque within its limit at every physics step, no joint beyond
  its limit, and at every update the measured state inside the set of the reference it
  applies (the discrete-time condition); on the paper's arm the state leaves its set by
  less than the friction allowance, on the frictionless arms not at all;
* it gets there: a target in range is reached, one beyond a limit is approached to the
  static margin inside it;
* settings: defaults, validation with the flag's name, ``pd_mode`` refused, the
  factories of ``refgov.baselines``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from helpers.checks import assert_limits_hold
from helpers.motions import motions
from refgov import baselines
from refgov.arm import load_arm
from refgov.baselines.explicit_governor import (
    DEFAULT_INFLUENCE_RAD,
    DEFAULT_KAPPA_PER_S,
    DEFAULT_SMOOTHING_RAD,
    DEFAULT_STATIC_MARGIN_RAD,
    ErgSettings,
)
from refgov.errors import ConfigError
from refgov.governor.constraints import JOINT_MARGIN_RAD
from refgov.invariant import error_radius
from refgov.simulation import RunConfig, run, validate

_ARMS: dict[str, object] = {}


def _arm(name: str):
    if name not in _ARMS:
        _ARMS[name] = load_arm(name)
    return _ARMS[name]


def check_erg_run(result) -> None:
    """The ERG's guarantee on one nominal run (module docstring)."""
    arm, m, erg = result.arm, result.metrics, result.supervisor
    assert m["governor"]["method"] == "erg"
    assert_limits_hold(result, torque_nm=0.0, joint_rad=0.0)  # exactly, at every step
    assert m["torque_violation_nm"] == [0.0] * arm.n
    assert m["joint_violation_rad"] == [0.0] * arm.n
    kp = np.asarray(result.config.kp)
    substeps = round(result.config.sample_time_s / arm.timestep_s)
    room = erg.sets.allowance
    for k in range(0, len(result.t), substeps):
        hold = erg.sets.hold(result.q_ref[k])  # the reference applied from t_k
        span = slice(k, k + substeps)
        radius = error_radius(result.q[span], result.qd[span], result.q_ref[k], kp)
        if erg.margins[k // substeps] >= 0:  # the state was in S(v_k): x_k in S(v_k+1)
            assert hold.margin(result.q[k], result.qd[k], kp) >= 0.0, result.t[k]
        assert np.all(radius <= hold.radius_rad + room + 1e-9), (result.t[k], radius.max(0))
    if not np.any(arm.coulomb_nm > 0):
        assert m["governor"]["outside_set_steps"] == 0


def _erg_run(name: str, initial, target, duration_s: float = 3.0):
    config = RunConfig(
        "erg",
        model=name,
        initial_rad=tuple(initial),
        target_rad=tuple(target),
        duration_s=duration_s,
    )
    return run(config, _arm(name))


@settings(
    max_examples=12,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(motion=motions())
def test_paper_arm_random_motions_keep_every_limit(motion):
    initial, target = motion
    check_erg_run(_erg_run("two_link_arm.xml", initial, target))


def _draws(name: str, count: int, seed: int):
    """Starts uniform over the range (inside the joint margin), targets up to 0.3 rad
    beyond it."""
    lim = _arm(name).joint_limits_rad
    rng = np.random.default_rng(seed)
    for _ in range(count):
        initial = rng.uniform(lim[:, 0] + JOINT_MARGIN_RAD, lim[:, 1] - JOINT_MARGIN_RAD)
        yield initial, rng.uniform(lim[:, 0] - 0.3, lim[:, 1] + 0.3)


@pytest.mark.parametrize("name", ["ur5e", "panda"])
@pytest.mark.parametrize("k", range(6))
def test_shipped_arms_random_motions_keep_every_limit(name, k):
    initial, target = list(_draws(name, 6, seed=20))[k]
    check_erg_run(_erg_run(name, initial, target))


def test_paper_case_and_a_target_beyond_a_limit():
    arm = _arm("two_link_arm.xml")
    paper = run(RunConfig("erg"), arm)
    check_erg_run(paper)
    assert abs(paper.metrics["final_error_rad"][0]) < 2e-3  # the shoulder gets there
    # the elbow stops where its dry friction holds it: within its dead zone
    dead_zone = arm.coulomb_nm[1] / (0.19 * 60.0)
    assert abs(paper.metrics["final_error_rad"][1]) < dead_zone
    beyond = run(RunConfig("erg", target_rad=(1.3, 1.0)), arm)
    check_erg_run(beyond)
    hi = arm.joint_limits_rad[0, 1]
    assert beyond.q[:, 0].max() < hi
    # the repulsion balances the attraction at the static margin inside the limit's margin
    gap = hi - beyond.q_ref[-1, 0]
    stop = JOINT_MARGIN_RAD + DEFAULT_STATIC_MARGIN_RAD
    assert stop <= gap <= stop + 1e-3


@pytest.mark.parametrize(("name", "seconds"), [("ur5e", 4.0), ("panda", 7.0)])
def test_frictionless_arms_reach_an_admissible_target(name, seconds):
    arm = _arm(name)
    result = run(RunConfig("erg", model=name, keyframe="home", duration_s=seconds), arm)
    check_erg_run(result)
    moved = np.abs(np.asarray(result.config.target_rad) - result.config.initial_rad)
    assert moved.max() > 0.4
    assert np.all(np.abs(result.metrics["final_admissible_error_rad"]) < 1e-3)


def test_settings_defaults_validation_and_flags():
    s = ErgSettings()
    assert (s.kappa, s.influence_rad, s.static_margin_rad, s.smoothing_rad) == (
        DEFAULT_KAPPA_PER_S,
        DEFAULT_INFLUENCE_RAD,
        DEFAULT_STATIC_MARGIN_RAD,
        DEFAULT_SMOOTHING_RAD,
    )
    config = RunConfig("erg", extra={"erg_kappa": 7, "erg_smoothing_rad": 0.03})
    got = ErgSettings.from_config(config)
    assert (got.kappa, got.smoothing_rad) == (7.0, 0.03)
    assert got.influence_rad == DEFAULT_INFLUENCE_RAD
    bad = {
        "erg_kappa": (0.0, "--erg-kappa"),
        "erg_smoothing_rad": (-1.0, "--erg-smoothing"),
        "erg_static_margin_rad": (-1e-3, "--erg-static-margin"),
        "erg_influence_rad": (1e-3, "--erg-influence"),
    }
    arm = _arm("two_link_arm.xml")
    for key, (value, flag) in bad.items():
        with pytest.raises(ConfigError, match=f"{key} \\({flag}\\)={value!r}"):
            validate(RunConfig("erg", extra={key: value}), arm)
    with pytest.raises(ConfigError, match="expected a number"):
        ErgSettings(kappa="fast")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="pd_mode 'zoh'"):
        validate(RunConfig("erg", pd_mode="zoh"), arm)


def test_the_factories_of_refgov_baselines():
    arm = _arm("two_link_arm.xml")
    config = RunConfig("governor-constrained", duration_s=0.2)
    for name in ("conventional", "scalar", "erg"):
        factory = getattr(baselines, name)
        result = run(config, arm, supervisor=factory, label=name)
        assert result.metrics["governor"]["method"] == name
    summary = run(RunConfig("erg", duration_s=0.2), arm).metrics["governor"]
    assert summary["solver"] == "closed-form"
    assert summary["settings"]["kappa"] == DEFAULT_KAPPA_PER_S
    assert {"halvings", "held_steps", "outside_set_steps", "reanchored_steps"} <= set(summary)
