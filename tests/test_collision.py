"""Collision geometry as constraints (issue 19, item 1): which geom pairs MuJoCo can make
touch, their distances and levers, the certification's watch on them (bit for bit the
plant's physics), and the constrained governor on the shipped arm in front of a table:
0 contacts and every pair at least the minimum distance apart on random motions, where
PD alone and the governor without collision constraints hit the table."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from helpers.cli import call
from refgov.arm import load_arm, model_path
from refgov.collision import DEFAULT_MIN_DISTANCE_M, FAR_M, CollisionPairs, contact_pairs
from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run

TABLE = "panda_table"
INTO_TABLE = (0.0, 1.0, 0.0, -0.87079, 0.0, 1.97079, -0.7853)  # the compare case's target


def _variants() -> dict[str, str]:
    """The table arm's MJCF, and variants with self-collision, an exclude with an explicit
    pair (a parent-child pair MuJoCo's filter drops), and the parent filter disabled."""
    src = model_path(TABLE).read_text()
    self_coll = src.replace(
        'contype="1" conaffinity="0" group="1"', 'contype="1" conaffinity="1" group="1"'
    )
    assert self_coll != src
    excluded = self_coll.replace(
        "<worldbody>",
        '<contact><exclude body1="link2" body2="link4"/>'
        '<pair geom1="link2" geom2="joint3"/></contact><worldbody>',
        1,
    )
    no_parent = self_coll.replace(
        '<option timestep="0.001"',
        '<option><flag filterparent="disable"/></option><option timestep="0.001"',
        1,
    )
    assert no_parent != self_coll
    return {
        "table": src,
        "self": self_coll,
        "exclude+pair": excluded,
        "no-parent-filter": no_parent,
    }


def _pipeline_pairs(model: mujoco.MjModel, configs: np.ndarray) -> set[tuple[int, int]]:
    """The pairs MuJoCo's own collision detection reports once every pair is in reach
    (gap raised far beyond the model, mid-phase off) at ``configs``."""
    m = copy.copy(model)
    m.geom_gap[:] = 50.0
    m.pair_gap[:] = 50.0
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    d = mujoco.MjData(m)
    found = set()
    for q in configs:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        c = d.contact
        found |= {tuple(sorted((int(a), int(b)))) for a, b in zip(c.geom1, c.geom2, strict=True)}
    return found


@pytest.mark.parametrize("variant", list(_variants()))
def test_the_pairs_are_the_ones_mujocos_collision_detection_makes(variant):
    model = mujoco.MjModel.from_xml_string(_variants()[variant])
    configs = np.random.default_rng(0).uniform(-1.0, 1.0, (4, model.nq))
    assert set(contact_pairs(model)) == _pipeline_pairs(model, configs)


def test_the_pairs_are_the_arms_and_none_on_the_shipped_arms_without_contacts():
    table = CollisionPairs(load_arm(TABLE))
    names = {table.pair_names(p) for p in range(len(table))}
    assert len(table) == 11  # each moving link's geom against the table, nothing else
    assert all("'table'" in name for name in names)
    for shipped in ("two_link_arm", "panda", "ur5e"):
        assert len(CollisionPairs(load_arm(shipped))) == 0, shipped


@pytest.fixture(scope="module")
def table_pairs() -> CollisionPairs:
    return CollisionPairs(load_arm(TABLE))


def test_the_levers_bound_how_fast_each_distance_changes(table_pairs):
    """Central differences of MuJoCo's distances never exceed the levers, at random
    configurations over the ranges (the terminal set and the screening rely on it)."""
    arm = table_pairs.arm
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(1)
    eps = 1e-6
    worst = -np.inf
    for q in rng.uniform(lo, hi, (60, arm.n)):
        rate = np.empty((len(table_pairs), arm.n))
        for i in range(arm.n):
            step = np.zeros(arm.n)
            step[i] = eps
            rate[:, i] = (table_pairs.distances(q + step) - table_pairs.distances(q - step)) / (
                2 * eps
            )
        worst = max(worst, float((np.abs(rate) - table_pairs.levers).max()))
    assert worst <= 1e-6


def test_the_gradient_is_the_distances_derivative(table_pairs):
    arm = table_pairs.arm
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(2)
    checked = 0
    for q in rng.uniform(lo, hi, (30, arm.n)):
        for p in range(len(table_pairs)):
            table_pairs.set_configuration(q)
            d = table_pairs.distance(p)
            if not 0.0 < d < FAR_M:  # penetration is not smooth in q; farther reads FAR_M
                continue
            gradient = table_pairs.gradient(p, d)
            fd = np.array(
                [
                    (table_pairs.distances(q + e)[p] - table_pairs.distances(q - e)[p]) / 2e-6
                    for e in np.eye(arm.n) * 1e-6
                ]
            )
            np.testing.assert_allclose(gradient, fd, atol=1e-5)
            checked += 1
    assert checked > 200


def _governor(config: RunConfig):
    """The run's governor and its resolved config."""
    from refgov.config import resolve
    from refgov.simulation import _reference
    from refgov.supervisors import build_governor

    arm = load_arm(config.model)
    config = resolve(config, arm)
    return build_governor(config, arm, _reference(config, arm.n)), config


def test_the_certifiers_watched_model_steps_bit_for_bit_like_the_plant(table_pairs):
    """The certifier's copy (gaps raised, mid-phase off) reports the near pairs as
    contacts and steps exactly as the plant's model while no contact acts."""
    gov, _ = _governor(RunConfig("governor-constrained", model=TABLE, duration_s=1.0))
    watched = gov.certified.certifier._plants[0].model
    arm = table_pairs.arm
    plant = arm.new_model()
    assert np.all(watched.geom_gap > plant.geom_gap)
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(3)
    near_steps = compared = 0
    for _ in range(20):
        q = rng.uniform(lo, hi)
        while not 0.002 < table_pairs.distances(q).min() < DEFAULT_MIN_DISTANCE_M:
            q = rng.uniform(lo, hi)
        qd = rng.normal(0.0, 0.3, arm.n)
        datas = [mujoco.MjData(plant), mujoco.MjData(watched)]
        for d in datas:
            d.qpos[:], d.qvel[:] = q, qd
        for _ in range(200):
            for m, d in zip((plant, watched), datas, strict=True):
                mujoco.mj_step1(m, d)
                d.ctrl[:] = 0.0
                mujoco.mj_step2(m, d)
            if datas[0].ncon:  # a contact acts on the plant: beyond the claim
                break
            near_steps += datas[1].ncon > 0
            np.testing.assert_array_equal(datas[0].qpos, datas[1].qpos)
            np.testing.assert_array_equal(datas[0].qvel, datas[1].qvel)
            compared += 1
    assert compared > 1000 and near_steps > 500


def test_the_certification_rejects_a_plan_into_the_table_and_passes_one_above_it():
    from refgov.governor.step import finish as _finish

    gov, config = _governor(RunConfig("governor-constrained", model=TABLE, duration_s=1.0))
    certifier = gov.certified.certifier
    home = gov.arm.keyframe_q("home")
    x0 = np.concatenate((home, np.zeros(gov.arm.n)))
    steps = np.linspace(0.0, 1.0, 41)[1:, None]  # 40 samples, 2 s, from home
    into = _finish(certifier.certify(x0, home + steps * (np.asarray(INTO_TABLE) - home)))
    assert into.certificate is None
    assert "'table'" in into.reason and "closer than 0.01 m" in into.reason
    above = np.asarray(config.target_rad)  # the default target, 3 cm above the table top
    clear = _finish(certifier.certify(x0, home + steps * (above - home)))
    assert clear.certificate is not None, clear.reason


def test_the_terminal_set_keeps_its_error_box_clear_of_the_table(table_pairs):
    """A held reference 2 cm above the table: a state 1 mrad off it stays in the set,
    one 30 mrad off on the shoulder (whose box the levers can carry 2.6 cm down) not,
    though the joint and torque limits alone would keep it."""
    from refgov.governor.terminal import TerminalSet

    arm = table_pairs.arm
    home = arm.keyframe_q("home")
    into = np.asarray(INTO_TABLE)
    a, b = 0.0, 1.0  # along home -> into the table, where the distance is 2 cm
    for _ in range(30):
        s = 0.5 * (a + b)
        a, b = (s, b) if table_pairs.distances(home + s * (into - home)).min() > 0.02 else (a, s)
    r = home + a * (into - home)
    kp, kd = np.full(arm.n, 100.0), np.full(arm.n, 20.0)
    plain = TerminalSet(arm, kp, kd)
    watched = TerminalSet(arm, kp, kd, collision=CollisionPairs(arm), min_distance_m=0.01)
    for off, inside in ((1e-3, True), (3e-2, False)):
        x = np.concatenate((r, np.zeros(arm.n)))
        x[1] += off
        assert plain.contains(x, r)
        assert watched.contains(x, r) == inside, off


def test_a_start_in_contact_is_refused(table_pairs):
    arm = table_pairs.arm
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(4)
    q = rng.uniform(lo, hi)
    while table_pairs.distances(q).min() >= -1e-3:
        q = rng.uniform(lo, hi)
    config = RunConfig("governor-constrained", model=TABLE, initial_rad=tuple(q), duration_s=0.1)
    with pytest.raises(ConfigError, match="in contact"):
        run(config)
    # PD alone, or the governor told to leave contacts to the plant, may start there
    run(RunConfig("pd-saturated", model=TABLE, initial_rad=tuple(q), duration_s=0.01))


def test_pd_alone_hits_the_table_where_the_governor_keeps_off_it():
    """What the rows are for: the target 4 cm into the table top."""
    m = run(RunConfig("pd-saturated", model=TABLE, target_rad=INTO_TABLE, duration_s=1.0)).metrics
    assert m["contact_steps"] > 100 and m["min_distance_m"] < 0.0
    assert m["limits_exceeded"]


def test_no_collision_constraints_leaves_out_the_rows_and_the_watch():
    kept, _ = _governor(RunConfig("governor-constrained", model=TABLE))
    off, _ = _governor(RunConfig("governor-constrained", model=TABLE, collision_constraints=False))
    assert [b.kind for b in kept.refiner.bounds] == ["joint", "torque", "distance"]
    assert [b.kind for b in off.refiner.bounds] == ["joint", "torque"]
    assert kept.certified.certifier.extra_limits and not off.certified.certifier.extra_limits


def _clear(result, min_distance_m: float) -> None:
    m = result.metrics
    assert m["contact_steps"] == 0
    assert m["min_distance_m"] >= min_distance_m - 1e-9, m["min_distance_m"]
    assert max(m["torque_violation_nm"]) <= 1e-6
    assert max(m["joint_violation_rad"]) <= 1e-6


def test_the_governor_keeps_the_table_at_the_minimum_distance():
    result = run(
        RunConfig("governor-constrained", model=TABLE, target_rad=INTO_TABLE, duration_s=2.0)
    )
    _clear(result, DEFAULT_MIN_DISTANCE_M)
    gov = result.metrics["governor"]
    assert gov["fallbacks"] == {}
    assert result.metrics["min_distance_m"] < DEFAULT_MIN_DISTANCE_M + 5e-3  # it went close


def _table_motions(seed: int, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random motions in front of the table: starts clear of it by 5 cm (anywhere in the
    ranges), targets anywhere in the ranges, one in two inside or under the table top."""
    arm = load_arm(TABLE)
    pairs = CollisionPairs(arm)
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        start = rng.uniform(lo + 0.01, hi - 0.01)
        if pairs.distances(start).min() < 0.05:
            continue
        target = rng.uniform(lo + 0.01, hi - 0.01)
        into = pairs.distances(target).min() < 0.0
        if into != (len(out) % 2 == 1):
            continue
        out.append((start, target))
    return out


@pytest.mark.parametrize("k", range(3))
def test_random_motions_in_front_of_the_table_never_touch_it(k):
    start, target = _table_motions(seed=5, count=3)[k]
    result = run(
        RunConfig(
            "governor-constrained",
            model=TABLE,
            initial_rad=tuple(start),
            target_rad=tuple(target),
            duration_s=1.0,
            min_distance_m=0.02,
        )
    )
    _clear(result, 0.02)


@pytest.mark.slow
@pytest.mark.parametrize("k", range(12))
def test_random_motions_in_front_of_the_table_never_touch_it_battery(k):
    start, target = _table_motions(seed=6, count=12)[k]
    result = run(
        RunConfig(
            "governor-constrained",
            model=TABLE,
            initial_rad=tuple(start),
            target_rad=tuple(target),
            duration_s=2.5,
        )
    )
    _clear(result, DEFAULT_MIN_DISTANCE_M)


def test_the_cli_says_what_it_keeps_and_when_it_keeps_nothing(tmp_path, capsys):
    base = ["run", "governor-constrained", "--model", TABLE, "--duration", "0.1", "--no-recording"]
    code, out, err = call([*base, "--out", tmp_path / "a"], capsys)
    assert code == 0
    assert "keeping the 11 geom pairs the arm can bring into contact at least 0.01 m apart" in err
    assert "contact steps" in out and "closest geoms [m]" in out
    code, out, err = call([*base, "--no-collision-constraints", "--out", tmp_path / "b"], capsys)
    assert code == 0
    assert "collision constraints off (--no-collision-constraints)" in err
    code, out, err = call([*base, "--min-distance", "0.03", "--out", tmp_path / "c"], capsys)
    assert code == 0 and "at least 0.03 m apart" in err
    code, out, err = call([*base, "--min-distance", "-1", "--out", tmp_path / "d"], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "--min-distance" in err


def test_runs_without_collision_geometry_have_no_contact_keys():
    m = run(RunConfig("governor-constrained", duration_s=0.2)).metrics
    assert "contact_steps" not in m and "min_distance_m" not in m
