"""Joint speed limits (issue 19, item 3): read from the run or the model, kept by the
constrained governor at every physics step (rows on the predicted states, the
certification's check, the terminal set), measured in ``velocity_violation_rad_s``. On
MuJoCo Menagerie's FR3 (Coulomb friction on every joint) with its data sheet's speeds,
random motions never pass a speed, torque or joint limit, where the same motions without
the speed limit run past it; an arm without a speed limit keeps exactly its rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers.cli import call
from refgov.arm import load_arm
from refgov.config import resolve
from refgov.errors import ConfigError, ModelError
from refgov.simulation import RunConfig, _reference, run
from refgov.supervisors import build_governor

FR3 = str(Path(__file__).resolve().parent / "models" / "fr3_capsules.xml")
FR3_SPEEDS_RAD_S = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
"""Franka's FR3 joint speed limits (franka_description, robots/fr3/joint_limits.yaml)."""

SPEED_TOL_RAD_S = 1e-6


def _motions(seed: int, count: int) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """Starts anywhere inside the FR3's ranges, targets up to 0.2 rad beyond them."""
    arm = load_arm(FR3)
    lo, hi = arm.joint_limits_rad.T
    rng = np.random.default_rng(seed)
    return [
        (tuple(rng.uniform(lo + 0.01, hi - 0.01)), tuple(rng.uniform(lo - 0.2, hi + 0.2)))
        for _ in range(count)
    ]


def _run(initial, target, duration_s: float, speeds=FR3_SPEEDS_RAD_S):
    return run(
        RunConfig(
            "governor-constrained",
            model=FR3,
            initial_rad=initial,
            target_rad=target,
            duration_s=duration_s,
            velocity_limit_rad_s=speeds,
        )
    )


def _kept(result) -> None:
    m = result.metrics
    assert max(m["velocity_violation_rad_s"]) <= SPEED_TOL_RAD_S, m["velocity_violation_rad_s"]
    speed = np.abs(result.qd).max(axis=0)  # the metric is the trajectory's
    assert np.all(speed <= np.asarray(FR3_SPEEDS_RAD_S) + SPEED_TOL_RAD_S)
    assert max(m["torque_violation_nm"]) <= 1e-6
    assert max(m["joint_violation_rad"]) <= 1e-6
    assert not m["limits_exceeded"]


@pytest.mark.parametrize("k", range(3))
def test_random_motions_keep_the_fr3_speeds(k):
    initial, target = _motions(seed=0, count=3)[k]
    _kept(_run(initial, target, duration_s=1.0))


@pytest.mark.slow
@pytest.mark.parametrize("k", range(10))
def test_random_motions_keep_the_fr3_speeds_battery(k):
    initial, target = _motions(seed=7, count=10)[k]
    _kept(_run(initial, target, duration_s=2.0))


def test_without_the_speed_limit_the_same_motions_run_past_it():
    """The property is not vacuous: unconstrained in speed, the FR3 moves faster."""
    faster = 0
    for initial, target in _motions(seed=0, count=3):
        result = run(
            RunConfig(
                "governor-constrained",
                model=FR3,
                initial_rad=initial,
                target_rad=target,
                duration_s=1.0,
            )
        )
        assert "velocity_violation_rad_s" not in result.metrics  # no limit, no key
        faster += bool(np.any(np.abs(result.qd).max(axis=0) > np.asarray(FR3_SPEEDS_RAD_S)))
    assert faster >= 2


def _governor(**fields):
    arm = load_arm(fields.get("model", FR3))
    config = resolve(RunConfig("governor-constrained", **{"model": FR3, **fields}), arm)
    return build_governor(config, arm, _reference(config, arm.n))


def test_an_arm_without_a_speed_limit_keeps_its_rows():
    plain = _governor()
    limited = _governor(velocity_limit_rad_s=FR3_SPEEDS_RAD_S)
    assert [b.kind for b in plain.refiner.bounds] == ["joint", "torque"]
    assert [b.kind for b in limited.refiner.bounds] == ["joint", "torque", "velocity"]
    velocity = limited.refiner.bounds[-1]
    assert velocity.channels.tolist() == list(range(14, 21))  # after the outputs
    np.testing.assert_allclose(velocity.hi, 0.98 * np.asarray(FR3_SPEEDS_RAD_S))
    assert not plain.certified.certifier.extra_limits


def test_the_speed_rows_are_the_predicted_states():
    """A row's value at z is the prediction's own joint speed at that physics step."""
    gov = _governor(velocity_limit_rad_s=FR3_SPEEDS_RAD_S)
    arm = gov.arm
    x = np.concatenate(
        (np.asarray(resolve(RunConfig(model=FR3), arm).initial_rad), 0.3 * np.ones(7))
    )
    from refgov.governor.prediction import predict

    lin = gov.linearizer.linearize(x, x[:7])
    pred = predict(
        lin, x0=x, r_prev=x[:7], v=np.zeros(14), substeps=50, horizon=60, control_horizon=4
    )
    bound = gov.refiner.bounds[-1]
    z = np.random.default_rng(0).normal(0.0, 0.2, pred.nz)
    xa = pred.augmented(z)
    values = bound.values(pred, xa, pred.outputs_by_step(z, xa))
    rng = np.random.default_rng(1)
    i, j, c = rng.integers(0, 60, 20), rng.integers(0, 50, 20), rng.integers(0, 7, 20)
    states = np.array(
        [pred.sample_states(xa, ii)[jj, 7 + cc] for ii, jj, cc in zip(i, j, c, strict=True)]
    )
    keep = ~((i == 0) & (j == 0))  # the current speed reads as the next step's
    np.testing.assert_allclose(values[j, c, i][keep], states[keep], atol=1e-12)
    G, h = bound.rows(pred, i, j, c)  # the upper rows: qd <= hi
    np.testing.assert_allclose(
        (G @ z - h)[keep], (states - bound.hi[c])[keep] / bound.scale[c], atol=1e-9
    )


def test_the_terminal_set_holds_only_inside_the_speed_limit():
    from refgov.governor.terminal import SHRINK, TerminalSet

    arm = load_arm(FR3)
    kp, kd = np.full(7, 100.0), np.full(7, 20.0)
    speeds = np.asarray(FR3_SPEEDS_RAD_S)
    plain = TerminalSet(arm, kp, kd)
    limited = TerminalSet(arm, kp, kd, velocity_limit=speeds)
    r = np.asarray(resolve(RunConfig(model=FR3), arm).initial_rad)
    x = np.concatenate((r, np.zeros(7)))
    # joint 7 (5.26 rad/s, the wrist's light link): the speed, not the torque, decides
    x[13] = 0.9 * speeds[6] * np.sqrt(1 - SHRINK)
    assert limited.contains(x, r) and plain.contains(x, r)
    x[13] = 1.02 * speeds[6] * np.sqrt(1 - SHRINK)
    assert plain.contains(x, r) and not limited.contains(x, r)


def test_the_certification_rejects_a_plan_over_the_speed_limit():
    from refgov.governor.step import finish as _finish

    gov = _governor(velocity_limit_rad_s=FR3_SPEEDS_RAD_S)
    r = np.asarray(resolve(RunConfig(model=FR3), gov.arm).initial_rad)
    x0 = np.concatenate((r, np.zeros(7)))
    ramp = np.arange(1, 9)[:, None] * np.eye(7)[0]  # joint 1 on, sample by sample

    def certify(rad_per_sample: float):
        refs = r + rad_per_sample * ramp  # held 8 samples of 0.05 s, then the last for ever
        return _finish(gov.certified.certifier.certify(x0, refs))

    fast = certify(0.15)  # 3 rad/s
    assert fast.certificate is None
    assert fast.reason.startswith("fr3_joint1") and "over its speed limit" in fast.reason
    assert certify(0.05).certificate is not None, "1 rad/s"


def test_the_model_states_a_speed_limit_and_the_run_overrides_it(tmp_path):
    text = (
        Path(FR3)
        .read_text()
        .replace(
            "<default>",
            '<custom><numeric name="refgov_velocity_limit" '
            'data="2.62 2.62 2.62 2.62 5.26 4.18 5.26"/></custom>\n  <default>',
            1,
        )
    )
    path = tmp_path / "fr3_speeds.xml"
    path.write_text(text)
    arm = load_arm(path)
    assert resolve(RunConfig(model=str(path)), arm).velocity_limit_rad_s == FR3_SPEEDS_RAD_S
    given = resolve(RunConfig(model=str(path), velocity_limit_rad_s=(1.5,)), arm)
    assert given.velocity_limit_rad_s == (1.5,) * 7
    with pytest.raises(ConfigError, match="expected one speed limit"):
        resolve(RunConfig(model=str(path), velocity_limit_rad_s=(1.0, 2.0)), arm)
    bad = tmp_path / "bad.xml"
    bad.write_text(text.replace('data="2.62 2.62', 'data="-1 2.62', 1))
    with pytest.raises(ModelError, match="refgov_velocity_limit"):
        resolve(RunConfig(model=str(bad)), load_arm(bad))


@pytest.mark.parametrize("value", ["0", "-1", "nan", "fast"])
def test_a_bad_speed_limit_is_one_line(value, tmp_path, capsys):
    code, out, err = call(
        [
            "run",
            "governor-constrained",
            "--model",
            FR3,
            "--velocity-limit",
            value,
            "--out",
            tmp_path / "r",
        ],
        capsys,
    )
    assert code == 2 and out == ""
    assert len(err.splitlines()) == 1 and "--velocity-limit" in err
    assert not (tmp_path / "r").exists()


def test_the_cli_reports_the_speed_limit(tmp_path, capsys):
    code, out, err = call(
        [
            "run",
            "governor-constrained",
            "--model",
            FR3,
            "--velocity-limit",
            "2.62,2.62,2.62,2.62,5.26,4.18,inf",
            "--duration",
            "0.2",
            "--no-recording",
            "--out",
            tmp_path / "r",
        ],
        capsys,
    )
    assert code == 0
    assert "keeping the joint speeds within [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, inf]" in err
    assert "speed violation [rad/s]" in out
    import json

    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["velocity_limit_rad_s"][-1] is None  # inf: no limit on that joint
    assert len(metrics["velocity_violation_rad_s"]) == 7


def test_compare_reports_the_speed_violation_where_a_case_sets_a_limit(tmp_path):
    from refgov.comparison import METHODS, Case, compare, load_metrics

    case = Case(
        "fr3-speeds",
        "FR3 with its data sheet speeds",
        {
            "model": FR3,
            "velocity_limit_rad_s": FR3_SPEEDS_RAD_S,
            "target_rad": (1.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853),  # home, joint 1 on
        },
        True,
    )
    methods = tuple(m for m in METHODS if m.name in ("pd-saturated", "governor-constrained"))
    report = compare(tmp_path, cases=(case,), methods=methods, duration_s=0.5, recording=False)
    lines = [line for line in report.read_text().splitlines() if line.startswith("| ")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    column = header.index("speed violation [rad/s]")
    for line in lines[1:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        metrics = load_metrics(tmp_path, case.name, cells[0])
        shown = " / ".join(f"{v:.3g}" for v in metrics["velocity_violation_rad_s"])
        assert cells[column] == shown
    pd = load_metrics(tmp_path, case.name, "pd-saturated")
    assert max(pd["velocity_violation_rad_s"]) > 0.1  # PD alone runs past the speeds
    assert (
        max(load_metrics(tmp_path, case.name, "governor-constrained")["velocity_violation_rad_s"])
        == 0
    )
