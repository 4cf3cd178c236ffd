"""The robust governor (``RunConfig.robust``, ``refgov run --robust``): the limits hold
for every plant of the stated uncertainty set.

* a hypothesis property over plants drawn from the set (inertia x0.7-1.3, payload 0-1
  kg, 0.5 mrad encoder noise), its corners included, with random starts and targets
  (elbow swings from one side of its range to the other among them): commanded torque
  at most 0.1 % of its limit over, joints at most 1 mrad beyond their limits, settled
  within 1 deg of the admissible target after 4 s, no limit cycle;
* the nominal governor on the same plants does pass the limits (the property is not
  vacuous);
* a set of one point, the nominal plant, is the nominal governor (same trajectory);
* the estimate of the plant finds a corner plant; the set, its text and its errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from helpers import spec_strategy, study
from refgov.cli import main
from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run
from refgov.uncertainty import UncertaintySet

SET = "inertia=0.7:1.3,payload=0:1,noise_q=5e-4"
SETTLED_RAD = math.radians(1.0)


def check_robust_run(result) -> None:
    m = result.metrics
    limit = np.asarray(m["torque_limit_nm"])
    over = np.abs(result.tau_cmd).max(axis=0) - limit
    assert np.all(over <= 1e-3 * limit), f"commanded torque over its limit by {over} N m"
    lim = result.arm.joint_limits_rad
    beyond = np.maximum(result.q.max(axis=0) - lim[:, 1], lim[:, 0] - result.q.min(axis=0))
    assert np.all(beyond <= 1e-3), f"joints {beyond} rad beyond their limits"
    error = np.abs(m["final_admissible_error_rad"])
    assert np.all(error <= SETTLED_RAD), f"final error {error} rad from the admissible target"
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
            robust=SET,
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


@settings(
    max_examples=40,  # with the 5 examples: a 10 % failure rate unseen with p = 0.9^45 = 0.9 %
    deadline=None,
    derandomize=True,  # the same cases every run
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
            robust=SET,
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
        RunConfig("governor-constrained", duration_s=2.0, plant_inertia_scale=1.3, robust=SET)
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


def test_the_set_reads_back_from_its_text():
    s = UncertaintySet.parse("inertia=0.8:1.2, payload=0:0.5,noise_q=1e-3,noise_qd=0.01")
    assert s == UncertaintySet((0.8, 1.2), (0.0, 0.5), 1e-3, 0.01)
    assert UncertaintySet.parse(s.text()) == s
    assert UncertaintySet.coerce(s.to_dict()) == s
    assert UncertaintySet.coerce({"inertia": (0.9, 1.1)}) == UncertaintySet((0.9, 1.1))
    assert sorted(s.vertices()) == [(0.8, 0.0), (0.8, 0.5), (1.2, 0.0), (1.2, 0.5)]
    # the nominal (1, 0) is predicted anyway: a corner on it is not a vertex
    assert UncertaintySet.parse("inertia=1:1.3").vertices() == [(1.3, 0.0)]


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("inertia=1.3:0.7", "inertia=1.3:0.7"),
        ("payload=-1:1", "payload=-1:1"),
        ("friction=1:2", "friction=1:2"),
        ("inertia=0:1", "inertia=0:1"),
        ("inertia=a:b", "inertia='a:b'"),
        ("noise_q=-1e-3", "noise_q=-0.001"),
        ("inertia=0.7:1.3,inertia=0.8:1.2", "inertia given twice"),
        ("", "''"),
    ],
)
def test_a_bad_set_raises_naming_it(text, named):
    with pytest.raises(ConfigError, match="robust") as info:
        RunConfig("governor-constrained", robust=text)
    assert named in str(info.value)


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--robust", "inertia=1.3:0.7"], "--robust inertia=1.3:0.7"),
        (["--robust", "payload=-1:1"], "--robust payload=-1:1"),
        (["--robust", "stiffness=2"], "--robust 'stiffness=2'"),
        (["--payload-kg", "-1"], "--payload-kg '-1'"),
        (["--plant-inertia-scale", "0"], "--plant-inertia-scale '0'"),
        (["--noise-q", "nan"], "--noise-q 'nan'"),
        (["--noise-qd", "-0.1"], "--noise-qd '-0.1'"),
        (["--seed", "1.5"], "--seed '1.5'"),
    ],
)
def test_cli_bad_robust_or_plant_input_exits_2_with_one_line(argv, named, tmp_path, capsys):
    code = main(["run", "governor-constrained", "--out", str(tmp_path / "r"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and named in err[0], err
    assert not (tmp_path / "r").exists()


def test_cli_robust_run_writes_the_set_and_the_plant(tmp_path, capsys):
    import json

    out = tmp_path / "r"
    argv = ["run", "governor-constrained", "--duration", "1", "--out", str(out)]
    argv += ["--robust", SET, "--plant-inertia-scale", "1.3", "--payload-kg", "0.5"]
    argv += ["--noise-q", "5e-4", "--seed", "3", "--no-recording"]
    assert main(argv) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["robust"] == UncertaintySet.parse(SET).to_dict()
    assert (config["plant_inertia_scale"], config["payload_kg"]) == (1.3, 0.5)
    assert (config["noise_q_rad"], config["seed"]) == (5e-4, 3)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["governor"]["robust"]["set"] == config["robust"]
    assert max(metrics["torque_violation_nm"]) == 0.0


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
            robust=SET,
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
