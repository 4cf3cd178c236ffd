"""The command line on any arm: --model, --keyframe, gains and weights, negative angles,
``refgov arms``, ``refgov bench --model``, --torque-limit (the iiwa 14 refused without
one; a looser or bad one refused in one line), and bad input on other arms."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from helpers.cli import call
from helpers.models import FR3, IIWA, IIWA_LIMITS_NM
from helpers.rrd import run_rerun
from refgov.cli import join_negative_values

SERVO = """
<mujoco model="servo_cli">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001"/>
  <worldbody>
    <body name="l1">
      <joint name="j1" axis="0 1 0" range="-3 3"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom type="capsule" size="0.03" fromto="0 0 0 0.4 0 0" contype="0" conaffinity="0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="j2" axis="0 1 0" range="-3 3"/>
        <inertial pos="0.15 0 0" mass="1" diaginertia="0.005 0.02 0.02"/>
        <geom type="capsule" size="0.03" fromto="0 0 0 0.3 0 0" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""


def _model(tmp_path: Path, name: str, actuators: str, extra: str = "") -> Path:
    path = tmp_path / name
    xml = SERVO.format(actuators=actuators)
    if extra:
        xml = xml.replace("  <actuator>", extra + "\n  <actuator>")
    path.write_text(xml)
    return path


@pytest.fixture
def models(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("models")
    return {
        "servo": _model(
            folder,
            "servo.xml",
            '<position name="p1" joint="j1" kp="800" forcerange="-90 90"/>'
            '<general name="g2" joint="j2" gainprm="300" biastype="affine" '
            'biasprm="0 -300 -30" forcerange="-20 20"/>',
        ),
        "no-actuator": _model(folder, "bare.xml", ""),
        "tendon": _model(
            folder,
            "tendon.xml",
            '<motor name="pull" tendon="both" ctrlrange="-5 5"/>',
            '  <tendon><fixed name="both"><joint joint="j1" coef="1"/>'
            '<joint joint="j2" coef="1"/></fixed></tendon>',
        ),
    }


def test_negative_values_without_equals(capsys, tmp_path):
    assert join_negative_values(["run", "x", "--target", "-0.3,2.6", "--kp", "-.5"]) == [
        "run",
        "x",
        "--target=-0.3,2.6",
        "--kp=-.5",
    ]
    assert join_negative_values(["--out", "-dir", "--target", "1,2"]) == [
        "--out",
        "-dir",
        "--target",
        "1,2",
    ]
    out = tmp_path / "run"
    code, _, err = call(
        [
            "run",
            "pd-saturated",
            "--target",
            "-0.3,2.6",
            "--initial",
            "-0.1,-0.2",
            "--duration",
            "0.2",
            "--out",
            out,
            "--no-recording",
        ],
        capsys,
    )
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["target_rad"] == [-0.3, 2.6]
    assert metrics["initial_rad"] == [-0.1, -0.2]


def test_arms_lists_the_shipped_models(capsys):
    code, out, err = call(["arms"], capsys)
    assert code == 0 and err == ""
    rows = {line.split()[0]: line for line in out.splitlines()}
    assert set(rows) == {"two_link_arm", "ur5e", "panda"}
    assert "2 joints" in rows["two_link_arm"] and "(default)" in rows["two_link_arm"]
    assert "6 joints" in rows["ur5e"] and "UR5e" in rows["ur5e"]
    assert "7 joints" in rows["panda"] and "Panda" in rows["panda"]


def test_keyframe_gains_and_weights_on_the_panda(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = call(
        [
            "run",
            "governor-constrained",
            "--model",
            "panda",
            "--keyframe",
            "home",
            "--kp",
            "64",
            "--kd",
            "16,16,16,16,16,16,16",
            "--psi",
            "5",
            "--lam",
            "0.02",
            "--duration",
            "0.3",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0, err
    config = json.loads((out / "config.json").read_text())
    assert config["keyframe"] == "home"
    assert config["initial_rad"] == [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]
    assert config["kp"] == [64.0] * 7 and config["kd"] == [16.0] * 7
    assert config["psi"] == [5.0] * 7 and config["lam"] == [0.02] * 7
    assert len(config["joint_names"]) == 7
    # the 7-DOF recording verifies and draws the arm's geoms
    verify = run_rerun("rrd", "verify", str(out / "recording.rrd"))
    assert verify.returncode == 0, verify.stdout + verify.stderr


def test_servo_model_runs_from_the_command_line_with_a_note(models, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "pd-saturated", "--model", models["servo"], "--target", "0.5,-0.5"]
    code, _, err = call([*argv, "--duration", "0.5", "--out", out, "--no-recording"], capsys)
    assert code == 0, err
    notes = [line for line in err.splitlines() if line.startswith("refgov: note: ")]
    assert len(notes) == 1 and "p1 +-90 N m" in notes[0] and "g2 +-20 N m" in notes[0]
    config = json.loads((out / "config.json").read_text())
    assert config["torque_limits_nm"] == [90.0, 20.0]
    assert config["model_notes"] == [notes[0].removeprefix("refgov: note: ")]


BAD = {
    "unknown-keyframe": (
        ["run", "pd-saturated", "--model", "ur5e", "--keyframe", "nope"],
        ["'nope'", "'home'"],
    ),
    "keyframe-and-initial": (
        ["run", "pd-saturated", "--model", "ur5e", "--keyframe", "home", "--initial", "0,0"],
        ["--keyframe", "--initial"],
    ),
    "three-gains-on-7": (
        ["run", "governor-constrained", "--model", "panda", "--kp", "1,2,3"],
        ["kp=[1.0, 2.0, 3.0]", "7 values"],
    ),
    "two-weights-on-6": (
        ["run", "governor-constrained", "--model", "ur5e", "--lam", "0.1,0.2"],
        ["lam=[0.1, 0.2]", "6 values"],
    ),
    "negative-gain": (["run", "pd-saturated", "--kp", "-5"], ["-5"]),
    "bad-gain-text": (["run", "pd-saturated", "--kd", "stiff"], ["stiff"]),
    "start-beyond-limit": (
        ["run", "pd-saturated", "--model", "panda", "--initial", "0,0,0,0,0,0,0"],
        ["joint4 = 0 rad", "[-3.0718, -0.0698]"],
    ),
    "no-actuated-joint": (["run", "pd-saturated", "--model", "@no-actuator"], ["bare.xml", "j1"]),
    "tendon-actuator": (["run", "pd-saturated", "--model", "@tendon"], ["'pull'", "tendon"]),
    "bench-peers-on-panda": (["bench", "--model", "panda", "--peers", "--quick"], ["panda"]),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_input_on_any_arm_exits_2(case, models, tmp_path, capsys):
    argv, shown = BAD[case]
    argv = [models[a[1:]] if a.startswith("@") else a for a in argv]
    out = tmp_path / "out"
    flag = ["--json", out / "bench.json"] if argv[0] == "bench" else ["--out", out]
    code, stdout, err = call([*argv, *flag], capsys)
    assert code == 2, err
    assert stdout == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("refgov: error: ")
    for text in shown:
        assert text in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []


def test_bench_any_arm_quick(capsys, tmp_path):
    code, out, err = call(
        ["bench", "--model", "ur5e", "--quick", "--json", tmp_path / "b.json"], capsys
    )
    assert code == 0, err
    assert "  ur5e (6 joints), " in out.splitlines()[2]
    rows = json.loads((tmp_path / "b.json").read_text())["rows"]
    # the paper's arm first, as the reference the ratios are taken to, then the arm
    assert rows[0]["method"] == "two_link_arm/refgov/clarabel"
    assert rows[0]["ratio_to_default"] == 1.0 == rows[0]["p99_ratio_to_default"]
    # then the ERG on the paper's arm, the arm's governor rows and the ERG on the arm
    assert rows[1]["method"] == "two_link_arm/erg"
    assert rows[-1]["method"] == "ur5e/erg"
    arm_rows = rows[2:-1]
    assert arm_rows and all(r["method"].startswith("ur5e/refgov/") for r in arm_rows)
    assert len(rows[-1]["peak_commanded_torque_nm"]) == 6
    assert all(len(r["peak_commanded_torque_nm"]) == 6 == r["joints"] for r in arm_rows)
    for r in rows:  # the constrained governor keeps the torque limits on this move
        assert max(r["torque_violation_nm"]) <= 1e-6, r["method"]
        assert np.isfinite(r["step_ms"]["p99"])
        assert r["ratio_to_default"] == r["step_ms"]["median"] / rows[0]["step_ms"]["median"]


def test_cli_iiwa_refused_without_torque_limit_and_runs_with_it(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "governor-constrained", "--model", IIWA, "--duration", "0.3", "--out", out]
    code, stdout, err = call([*argv, "--no-recording"], capsys)
    assert code == 2 and stdout == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("refgov: error: ")
    assert "joint1" in lines[0] and "--torque-limit" in lines[0]
    assert not out.exists()
    limits = ",".join(f"{v:g}" for v in IIWA_LIMITS_NM)
    code, stdout, err = call([*argv, "--no-recording", "--torque-limit", limits], capsys)
    assert code == 0, err
    config = json.loads((out / "config.json").read_text())
    assert config["torque_limit_nm"] == list(IIWA_LIMITS_NM)
    assert config["torque_limits_nm"] == list(IIWA_LIMITS_NM)
    assert config["torque_limit_sources"] == ["torque_limit_nm"] * 7
    assert config["model_torque_limits_nm"] == [None] * 7
    assert "torque limit [N m]           [320, 320, 176, 176, 110, 40, 40]" in stdout


LOOSER = {
    "one-value": ("100", ["'fr3_joint1'", "100 N m", "87 N m", "actuatorfrcrange"]),
    "per-joint": ("87,87,87,87,12,12,13", ["'fr3_joint7'", "13 N m", "12 N m"]),
    "count": ("87,87", ["2 values", "fr3_joint1"]),
    "negative": ("-5", ["-5", "positive"]),
    "text": ("strong", ["strong"]),
}


@pytest.mark.parametrize("case", list(LOOSER), ids=list(LOOSER))
def test_cli_torque_limit_looser_or_bad_is_refused_with_one_line(case, tmp_path, capsys):
    value, shown = LOOSER[case]
    out = tmp_path / "run"
    code, stdout, err = call(
        ["run", "pd-saturated", "--model", FR3, "--torque-limit", value, "--out", out], capsys
    )
    assert code == 2 and stdout == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("refgov: error: ")
    for text in shown:
        assert text in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []
