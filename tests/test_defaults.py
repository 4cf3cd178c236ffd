"""refgov.defaults: an arm's default gains, weights, start and target (from its MJCF:
the Panda's, the paper arm's), and the generic default move that stays inside the range."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers.models import MODELS
from refgov.arm import load_arm
from refgov.defaults import DEFAULT_MOVE_RAD, PAPER_DEFAULTS, resolve
from refgov.simulation import RunConfig


def test_the_arms_defaults():
    panda = load_arm("panda")
    config = resolve(RunConfig("governor-constrained", model="panda"), panda)
    assert config.initial_rad == tuple(panda.keyframe_q("home"))
    np.testing.assert_allclose(config.target_rad, panda.numeric("refgov_target"))
    assert config.kp == (100.0,) * 7 and config.kd == (20.0,) * 7
    assert config.psi == (10.0,) * 7 and config.lam == (1.0,) * 7
    # one value for all joints; resolving twice changes nothing
    one = resolve(RunConfig("pd-saturated", model="panda", kp=(50.0,), keyframe="home"), panda)
    assert one.kp == (50.0,) * 7
    assert resolve(one, panda) == one
    # the paper's arm from a path carries the paper's values in its MJCF
    path = str(MODELS / "two_link_arm.xml")
    paper = resolve(RunConfig("pd-saturated", model=path), load_arm(path))
    for field, value in PAPER_DEFAULTS.items():
        assert getattr(paper, field) == value, field
    assert RunConfig().kp == PAPER_DEFAULTS["kp"]


@given(
    q0=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    lo=st.floats(-3.0, -0.2),
    width=st.floats(0.3, 5.0),
)
@settings(max_examples=40)
def test_generic_default_target_stays_inside_the_range(q0, lo, width):
    arm = load_arm(MODELS / "two_link_arm.xml")
    from refgov.defaults import default_move

    hi = lo + width
    fake = type("A", (), {"joint_limits_rad": np.array([[lo, hi]] * 3)})()
    start = np.clip(np.array(q0), lo, hi)
    target = np.array(default_move(fake, start))  # type: ignore[arg-type]
    assert np.all(target >= lo) and np.all(target <= hi)
    moved = np.abs(target - start)
    # a full move wherever the range allows one in either direction
    roomy = (start + DEFAULT_MOVE_RAD <= hi - 1e-3) | (start - DEFAULT_MOVE_RAD >= lo + 1e-3)
    np.testing.assert_allclose(moved[roomy], DEFAULT_MOVE_RAD, atol=1e-12)
    assert arm.n == 2
