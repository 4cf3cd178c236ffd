"""The robust governor (``RunConfig.robust``, refgov.governor.robust): the limits hold for
every plant of the stated uncertainty set.

* a hypothesis property over plants drawn from the set (inertia x0.7-1.3, payload 0-1
  kg, 0.5 mrad encoder noise), its corners included, with random starts and targets
  (elbow swings from one side of its range to the other among them): commanded torque
  at most 0.1 % of its limit over, joints at most 1 mrad beyond their limits, settled
  within 1 deg of the admissible target after 4 s, no limit cycle;
* the nominal governor on the same plants does pass the limits (the property is not
  vacuous);
* a set of one point, the nominal plant, is the nominal governor (same trajectory);
* the estimate of the plant finds a corner plant; every certificate covers every member.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from helpers.checks import (
    SET_JOINT_RAD,
    SET_TORQUE_FRACTION,
    SETTLED_RAD,
    assert_limits_hold,
    assert_settled,
)
from helpers.motions import spec_strategy, study
from helpers.runs import UNCERTAINTY_SET
from refgov.simulation import RunConfig, run


def check_robust_run(result) -> None:
    """The robust governor's guarantee on one run (the module docstring's first point)."""
    m = result.metrics
    limit = np.asarray(m["torque_limit_nm"])
    assert_limits_hold(result, torque_nm=SET_TORQUE_FRACTION * limit, joint_rad=SET_JOINT_RAD)
    assert_settled(result)
    last = result.q[result.t >= result.t[-1] - 1.0]
    swing = last.max(axis=0) - last.min(axis=0)
    assert np.all(swing <= SETTLED_RAD), f"still moving {swing} rad over the last second"
    assert not m["diverged"]


def check_robust_motion(initial, target, **fields) -> None:
    """A 4 s run of the constrained governor under the set from ``initial`` to
    ``target`` (plant and seed in ``fields``), checked by :func:`check_robust_run`."""
    result = run(
        RunConfig(
            "governor-constrained",
            target_rad=target,
            initial_rad=initial,
            duration_s=4.0,
            robust=UNCERTAINTY_SET,
            **fields,
        )
    )
    check_robust_run(result)


@st.composite
def cases(draw):
    """(initial, target, plant) from the robust battery's draws
    (``tools/studies/robust_battery.toml``): starts inside the ranges, targets up to 0.3
    rad beyond them, one in three an elbow swing across its range; the plant uniform over
    the set or one of its corners; encoder noise of the set's size on half of them."""
    v = draw(spec_strategy(study("robust_battery")))
    plant = {k: v[k] for k in ("plant_inertia_scale", "payload_kg", "noise_q_rad")}
    return v["initial_rad"], v["target_rad"], plant


CORNERS = [
    {"plant_inertia_scale": inertia, "payload_kg": payload, "noise_q_rad": 5e-4}
    for inertia in (0.7, 1.3)
    for payload in (0.0, 1.0)
]


@pytest.mark.slow
@settings(
    max_examples=40,  # with the 5 examples: a 10 % failure rate unseen with p = 0.9^45 = 0.9 %
    suppress_health_check=[HealthCheck.too_slow],
)
@given(cases())
@example(((0.0, 0.0), (1.0, 1.0), CORNERS[0]))  # the paper's step on each corner
@example(((0.0, 0.0), (1.0, 1.0), CORNERS[1]))
@example(((0.0, 0.0), (1.0, 1.0), CORNERS[2]))
@example(((0.0, 0.0), (1.0, 1.0), CORNERS[3]))
@example(((0.655, -2.601), (0.49, 3.248), CORNERS[3]))  # the elbow swing, heaviest corner
def test_limits_hold_for_every_plant_of_the_set(case):
    initial, target, plant = case
    check_robust_motion(initial, target, seed=7, **plant)


# motions of a random battery of 200 under the set (seeds 12 and 13; every fourth an
# elbow swing, every fifth plant a corner) that once passed a limit or settled late: fast
# elbow swings (the heavy corner's shoulder thrown past its limit two samples on: the
# moves' effect on a vertex is linear about the current state), a plan over rows the full
# working set could not take, a capped plan past the increment box; (initial, target,
# inertia, payload kg, noise rad, seed)
BATTERY = [
    ((-0.2852, -2.5216), (-0.4511, 3.1351), 1.3, 1.0, 5e-4, 59),
    ((0.9474, 2.5116), (0.1302, -2.9649), 0.7969, 0.276, 5e-4, 75),
    ((0.0857, -2.5354), (-0.6443, 2.6597), 1.2468, 0.7541, 5e-4, 127),
    ((0.0775, 2.7992), (1.1276, -3.2278), 1.3, 1.0, 5e-4, 199),
    ((0.2686, -2.644), (1.2394, 3.1286), 0.9288, 0.4664, 5e-4, 43),
    ((-0.4296, -2.0119), (-0.209, -0.5749), 0.8812, 0.0674, 0.0, 150),
    ((0.1416, -2.8401), (-0.6738, 3.053), 1.3, 1.0, 5e-4, 179),
    (
        (-0.009054816626373696, -2.8724785632300067),
        (-0.38841312084232865, 2.870037621781609),
        0.8591851699051534,
        0.3529892300478261,
        5e-4,
        195,
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize(("initial", "target", "inertia", "payload", "noise", "seed"), BATTERY)
def test_the_battery_motions_that_once_failed(initial, target, inertia, payload, noise, seed):
    check_robust_motion(
        initial,
        target,
        plant_inertia_scale=inertia,
        payload_kg=payload,
        noise_q_rad=noise,
        seed=seed,
    )


def test_on_the_lightest_corner_the_cost_leaves_an_unmoved_joint_alone():
    """The cost predicts with the lightest plant the rows keep: on the lightest corner a
    shoulder-only step leaves the elbow where it was and both joints end on target
    (measured: 0.0 mrad; with the heaviest member's prediction the elbow ended 7.1 mrad
    off and its IAE was 0.032 rad s)."""
    result = run(
        RunConfig(
            "governor-constrained",
            target_rad=(0.27, 0.0),
            plant_inertia_scale=0.7,
            robust=UNCERTAINTY_SET,
            duration_s=4.0,
        )
    )
    assert np.all(np.abs(result.metrics["final_admissible_error_rad"]) <= 1e-3)
    assert result.metrics["iae_rad_s"][1] <= 2e-3


def test_the_nominal_governor_passes_the_limits_on_plants_of_the_set():
    """The same kind of case without the set: the heavy corner's torque and a payload's
    elbow pass their limits (so the property above is not vacuous)."""
    heavy = run(RunConfig("governor-constrained", duration_s=2.0, plant_inertia_scale=1.3))
    assert max(heavy.metrics["torque_violation_nm"]) > 10.0  # measured: 25 N m
    robust = run(
        RunConfig(
            "governor-constrained", duration_s=2.0, plant_inertia_scale=1.3, robust=UNCERTAINTY_SET
        )
    )
    assert max(robust.metrics["torque_violation_nm"]) == 0.0


def test_a_set_of_the_nominal_plant_alone_is_the_nominal_governor():
    """inertia 1:1, payload 0:0, no noise: no vertex, no tightening; the same trajectory."""
    config = {"target_rad": (0.6, -2.0), "initial_rad": (-0.2, 1.5), "duration_s": 2.0}
    nominal = run(RunConfig("governor-constrained", **config))
    point = run(
        RunConfig("governor-constrained", robust="inertia=1:1,payload=0:0,noise_q=0", **config)
    )
    np.testing.assert_allclose(point.q, nominal.q, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(point.q_ref, nominal.q_ref, rtol=0.0, atol=1e-9)
    assert point.metrics["governor"]["robust"]["vertices"] == []
    assert nominal.metrics["governor"]["robust"] is None


@pytest.mark.parametrize(("inertia", "payload"), [(0.7, 0.0), (1.3, 1.0)])
def test_the_estimate_finds_a_corner_plant(inertia, payload):
    """On a corner of the set the estimate (the cost's model, and which vertices keep
    rows) ends nearer that corner than the nominal (1, 0): the motion says which it is."""
    result = run(
        RunConfig(
            "governor-constrained",
            duration_s=2.0,
            robust="inertia=0.7:1.3,payload=0:1",
            plant_inertia_scale=inertia,
            payload_kg=payload,
        )
    )
    estimate = result.metrics["governor"]["robust"]["estimate"]
    assert estimate["fits"] >= 3
    corner = np.array([inertia, payload])
    found = np.array([estimate["inertia"], estimate["payload_kg"]])
    assert np.linalg.norm(found - corner) < 0.5 * np.linalg.norm(corner - [1.0, 0.0])


@pytest.mark.slow
def test_every_certificate_covers_the_nominal_and_every_member_plant(monkeypatch):
    """The robust governor certifies each plan it applies on the nominal plant and on
    every member vertex's: each simulated certificate holds the states of 1 + members
    plants (a battery motion whose members change as the estimate learns the plant)."""
    from refgov.governor.certify import Certifier

    seen: list[tuple[int, int]] = []
    certify = Certifier.certify

    def spy(self, x0, refs, members=None, collect=False):
        result = yield from certify(self, x0, refs, members, collect)
        if result.certificate is not None and result.certificate.states is not None:
            seen.append((result.certificate.states.shape[0], len(members)))
        return result

    monkeypatch.setattr(Certifier, "certify", spy)
    result = run(
        RunConfig(
            "governor-constrained",
            target_rad=(0.1302, -2.9649),
            initial_rad=(0.9474, 2.5116),
            duration_s=1.0,
            robust=UNCERTAINTY_SET,
            plant_inertia_scale=0.7969,
            payload_kg=0.276,
            noise_q_rad=5e-4,
            seed=75,
        )
    )
    gov = result.supervisor
    assert seen and all(plants == members for plants, members in seen)
    assert max(members for _, members in seen) == 1 + len(gov.vertices)  # all at first
    assert gov.summary()["uncertified_steps"] == 0
