"""The shipped sweep specs (``tools/studies/*.toml``): each parses, its first 2 cases
run, and their motions are the paper arm's ranges that the property tests draw from.

The mixture draw kind itself: weights, one column per component name and field, the
same component's fields drawn together, and its errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import STUDIES, study
from refgov.arm import load_arm
from refgov.errors import ConfigError
from refgov.governor.constraints import JOINT_MARGIN_RAD
from refgov.sweep.case import run_case
from refgov.sweep.spec import parse_spec

SHIPPED = sorted(p.stem for p in STUDIES.glob("*.toml"))


def test_the_studies_are_shipped() -> None:
    assert {"battery", "robust_battery"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_spec_parses_and_its_first_two_cases_run(name) -> None:
    spec = study(name)
    assert spec.name == name
    for index in (0, 1):
        case = spec.case(index)
        task = {"case": index, "seed": case.seed, "config": case.config}
        row = run_case({**task, "columns": case.columns})["row"]
        assert row["status"] == "ok", row["error"]
        assert set(spec.varied) <= set(row)


def _motion(name: str):
    (motion,) = [d for d in study(name).vary if d.field == "motion"]
    return motion


def test_the_batteries_draw_one_motion_distribution_over_the_paper_arm() -> None:
    """Every other battery's motions are battery.toml's (the robust, real-time and 100 Hz
    ones); the bounds are the arm's joint ranges (inside the governor's back-off for
    starts, 0.3 rad beyond for targets)."""
    nominal = _motion("battery")
    others = [name for name in SHIPPED if name != "battery" and "battery" in name]
    assert {"robust_battery", "realtime_battery", "battery_100hz"} <= set(others)
    for other in map(_motion, others):
        assert [(c.name, c.weight) for c in nominal.components] == [
            (c.name, c.weight) for c in other.components
        ]
        for a, b in zip(nominal.components, other.components, strict=True):
            for da, db in zip(a.fields, b.fields, strict=True):
                assert da.field == db.field and da.kind == db.kind == "uniform"
                assert np.array_equal(da.a, db.a) and np.array_equal(da.b, db.b)
    limits = load_arm().joint_limits_rad
    inner = limits + np.array([JOINT_MARGIN_RAD, -JOINT_MARGIN_RAD])
    beyond = limits + np.array([-0.3, 0.3])
    by_name = {c.name: {d.field: d for d in c.fields} for c in nominal.components}
    anywhere = by_name["any"]
    assert np.array_equal(anywhere["initial_rad"].a, inner[:, 0])
    assert np.array_equal(anywhere["initial_rad"].b, inner[:, 1])
    assert np.array_equal(anywhere["target_rad"].a, beyond[:, 0])
    assert np.array_equal(anywhere["target_rad"].b, beyond[:, 1])
    weights = {c.name: c.weight for c in nominal.components}
    assert weights["any"] == 2 * (weights["swing up"] + weights["swing down"])  # 1 in 3 swing
    for name, sign in (("swing up", 1.0), ("swing down", -1.0)):
        start, goal = by_name[name]["initial_rad"], by_name[name]["target_rad"]
        assert np.array_equal(start.a[:1], inner[:1, 0]) and np.array_equal(
            goal.a[:1], beyond[:1, 0]
        )
        # the elbow starts on one side (|q2| in [2.5, 2.9]) and aims at the other
        assert sorted(np.abs([start.a[1], start.b[1]])) == [2.5, 2.9]
        assert np.sign(start.a[1]) == -sign and np.sign(goal.a[1] + goal.b[1]) == sign
        assert sorted(np.abs([goal.a[1], goal.b[1]])) == [2.5, beyond[1, 1]]


MIXTURE = """
name = "m"
cases = 3000
seed = 2

[base]
scenario = "pd-saturated"
duration_s = 0.05

[vary]
payload_kg = { uniform = [0.0, 1.0] }

[[vary.pose.mixture]]
name = "low"
weight = 3
initial_rad = { uniform = [[-0.4, -2.9], [0.0, -2.5]] }
target_rad = { choice = [[0.0, 0.0]] }

[[vary.pose.mixture]]
name = "high"
target_rad = { choice = [[1.0, 2.0], [0.5, 1.0]] }
initial_rad = { uniform = [[0.5, 2.5], [1.0, 2.9]] }
"""


def test_a_mixture_draws_a_component_by_weight_and_its_fields_together() -> None:
    spec = parse_spec(MIXTURE)
    assert spec.varied == ("payload_kg", "pose", "initial_rad", "target_rad")
    cases = [spec.case(i) for i in range(spec.n_cases)]
    names = [c.columns["pose"] for c in cases]
    share = names.count("low") / len(names)
    assert abs(share - 0.75) < 4 * np.sqrt(0.75 * 0.25 / len(names))
    for c in cases:
        q = np.array(c.config["initial_rad"])
        if c.columns["pose"] == "low":
            assert np.all(q >= [-0.4, -2.9]) and np.all(q <= [0.0, -2.5])
            assert c.config["target_rad"] == (0.0, 0.0)
        else:
            assert np.all(q >= [0.5, 2.5]) and np.all(q <= [1.0, 2.9])
            assert c.config["target_rad"] in ((1.0, 2.0), (0.5, 1.0))
        assert "pose" not in c.config  # a column, not a RunConfig field
        assert c.columns["initial_rad"] == list(c.config["initial_rad"])
    assert parse_spec(MIXTURE).case(17) == cases[17]  # same spec, same case


BAD_MIXTURES = [
    ("[[vary.pose.mixture]]\nname = 'a'\n", "at least one RunConfig field"),
    ("[[vary.pose.mixture]]\nfoo = { uniform = [0, 1] }\n", "vary.pose[1].foo"),
    ("[[vary.pose.mixture]]\nweight = 0\npayload_kg = { uniform = [0, 1] }\n", "weight"),
    ("[[vary.pose.mixture]]\npayload_kg = { grid = [0, 1] }\n", "vary.pose[1].payload_kg"),
    (
        "[[vary.pose.mixture]]\npayload_kg = { uniform = [0, 1] }\n"
        "[[vary.pose.mixture]]\nduration_s = { uniform = [0.1, 1] }\n",
        "expected the fields of every component alike",
    ),
    (
        "[[vary.pose.mixture]]\nname = 'a'\npayload_kg = { uniform = [0, 1] }\n"
        "[[vary.pose.mixture]]\nname = 'a'\npayload_kg = { uniform = [0, 1] }\n",
        "distinct names",
    ),
    (
        "[vary]\npayload_kg = { uniform = [0, 1] }\n[[vary.pose.mixture]]\n"
        "payload_kg = { uniform = [0, 1] }\n",
        "also drawn by vary.payload_kg",
    ),
    ("[[vary.payload_kg.mixture]]\npayload_kg = { uniform = [0, 1] }\n", "names its column"),
    ("[[vary.pose.mixture]]\npayload_kg = { uniform = [0, -1] }\n", "vary.pose[1].payload_kg"),
    ("[[vary.pose.mixture]]\npayload_kg = { choice = [-1.0] }\n", "vary.pose[1] = "),
    (
        "[[vary.pose.mixture]]\ntarget_rad = { uniform = [[0, 0], [1, 1]] }\n"
        "[[vary.pose.mixture]]\ntarget_rad = { choice = [1.0] }\n",
        "different types or shapes",
    ),
]


@pytest.mark.parametrize(("tail", "key"), BAD_MIXTURES)
def test_a_bad_mixture_names_its_key(tail, key) -> None:
    with pytest.raises(ConfigError) as info:
        parse_spec('name = "m"\n[base]\nscenario = "pd-saturated"\n' + tail)
    message = str(info.value)
    assert key in message and "\n" not in message, message
