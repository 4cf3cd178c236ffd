"""The shipped sweep specs (``tools/studies/*.toml``): each parses, its first 2 cases run,
and their motions are the paper arm's ranges that the property tests draw from."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.motions import STUDIES, study
from refgov.arm import load_arm
from refgov.governor.constraints import JOINT_MARGIN_RAD
from refgov.sweep.case import run_case

SHIPPED = sorted(p.stem for p in STUDIES.glob("*.toml"))


def test_the_studies_are_shipped() -> None:
    assert {"battery", "robust_battery"} <= set(SHIPPED)


@pytest.mark.parametrize(
    "name",
    [
        # the robust battery's cases run the robust governor: the slow group
        pytest.param(name, marks=pytest.mark.slow) if name == "robust_battery" else name
        for name in SHIPPED
    ],
)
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
