"""The sweep spec: parsing, checks (before any simulation), draws, seeds, grids, commands."""

from __future__ import annotations

import shlex
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers.cli import call
from refgov.errors import ConfigError
from refgov.simulation import RunConfig
from refgov.sweep.command import cli_command, python_command, reproduce_command
from refgov.sweep.spec import parse_spec

BASE = """
name = "t"
cases = 50
seed = 7

[base]
scenario = "governor-constrained"
duration_s = 1.0
"""


def spec_of(vary: str, head: str = BASE):
    return parse_spec(textwrap.dedent(head) + "\n[vary]\n" + textwrap.dedent(vary))


def test_same_spec_same_cases_in_any_order() -> None:
    vary = """
    target_rad = { uniform = [[-0.6, -3.2], [1.3, 3.2]] }
    plant_inertia_scale = { normal = [1.0, 0.1] }
    payload_kg = { choice = [0.0, 0.5, 1.0] }
    """
    a, b = spec_of(vary), spec_of(vary)
    forward = [a.case(i) for i in range(a.n_cases)]
    backward = [b.case(i) for i in reversed(range(b.n_cases))][::-1]
    assert forward == backward
    assert len({c.seed for c in forward}) == a.n_cases  # every case its own seed
    assert all(c.config["seed"] == c.seed for c in forward)  # the noise seed of the run
    other = parse_spec(spec_of(vary).text.replace("seed = 7", "seed = 8"))
    assert other.case(0).config["target_rad"] != a.case(0).config["target_rad"]


def test_case_i_does_not_depend_on_the_number_of_cases() -> None:
    vary = "target_rad = { uniform = [[0.0, 0.0], [1.0, 1.0]] }"
    small = spec_of(vary, BASE.replace("cases = 50", "cases = 3"))
    large = spec_of(vary)
    assert [small.case(i) for i in range(3)] == [large.case(i) for i in range(3)]


def test_grid_multiplies_the_draws_and_pairs_them() -> None:
    spec = spec_of(
        """
        target_rad = { uniform = [[0.0, 0.0], [1.0, 1.0]] }
        solver = { grid = ["clarabel", "daqp"] }
        reference = { grid = ["step", "quintic"] }
        """
    )
    assert (spec.draws, spec.combinations, spec.n_cases) == (50, 4, 200)
    combos = set()
    for d in range(spec.draws):
        group = [spec.case(4 * d + g) for g in range(4)]
        # the same draw and the same noise seed for every grid combination
        assert len({c.seed for c in group}) == 1
        assert len({c.config["target_rad"] for c in group}) == 1
        combos = {(c.config["solver"], c.config["reference"]) for c in group}
        assert len(combos) == 4
    assert spec.case(1).config["reference"] == "quintic"  # the last grid key varies fastest


@settings(max_examples=40)
@given(
    lo=st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=2),
    span=st.lists(st.floats(0.0, 2.0), min_size=2, max_size=2),
    scale=st.tuples(st.floats(0.1, 5.0), st.floats(0.0, 3.0)),
)
def test_uniform_draws_stay_within_their_bounds(lo, span, scale) -> None:
    hi = [a + s for a, s in zip(lo, span, strict=True)]
    low_s, extra = scale
    spec = spec_of(
        f"""
        initial_rad = {{ uniform = [{lo}, {hi}] }}
        plant_inertia_scale = {{ uniform = [{low_s}, {low_s + extra}] }}
        """
    )
    for i in range(spec.n_cases):
        c = spec.case(i).config
        assert all(a <= q <= b for a, q, b in zip(lo, c["initial_rad"], hi, strict=True))
        assert low_s <= c["plant_inertia_scale"] <= low_s + extra


def test_normal_and_choice_draw_the_stated_distribution() -> None:
    head = BASE.replace("cases = 50", "cases = 4000")
    spec = spec_of(
        """
        plant_inertia_scale = { normal = [1.0, 0.1] }
        payload_kg = { choice = [0.0, 0.5, 1.0] }
        """,
        head,
    )
    x = np.array([spec.case(i).config["plant_inertia_scale"] for i in range(spec.n_cases)])
    assert abs(x.mean() - 1.0) < 4 * 0.1 / np.sqrt(x.size)
    assert abs(x.std() - 0.1) < 0.01
    picks = [spec.case(i).config["payload_kg"] for i in range(spec.n_cases)]
    counts = np.array([picks.count(v) for v in (0.0, 0.5, 1.0)])
    assert counts.sum() == spec.n_cases and np.all(np.abs(counts / spec.n_cases - 1 / 3) < 0.03)


BAD_SPECS = [
    ("[vary]\nfoo = { uniform = [0, 1] }", "vary.foo"),
    ("[vary]\ntarget_rad = { uniform = [[0, 0, 0], [1, 1, 1]] }", "vary.target_rad"),
    ("[vary]\nplant_inertia_scale = { uniform = [1.3, 0.7] }", "vary.plant_inertia_scale"),
    ("[vary]\ntarget_rad = { uniform = [[0, 0], [1]] }", "vary.target_rad"),
    ("[vary]\npayload_kg = { beta = [1, 2] }", "vary.payload_kg"),
    ("[vary]\npayload_kg = { normal = [0.5, -0.1] }", "vary.payload_kg"),
    ("[vary]\npayload_kg = { choice = [0.0, -1.0] }", "vary.payload_kg"),
    ("[vary]\npayload_kg = { choice = [0.0, 'heavy'] }", "vary.payload_kg"),
    ("[vary]\npayload_kg = 0.5", "vary.payload_kg"),
    ("[vary]\nsolver = { grid = ['clarabel', 'nosuch'] }", "vary.solver"),
    ("[vary]\nmodel = { choice = ['two_link_arm.xml', 'missing.xml'] }", "vary.model"),
    ("[vary]\nduration_s = { grid = [] }", "vary.duration_s"),
    ("[vary]\nseed = { uniform = [0, 9] }", "vary.seed"),
    ("[vary]\nscenario = { choice = ['pd-saturated'] }", "vary.scenario"),
]


@pytest.mark.parametrize(("tail", "key"), BAD_SPECS)
def test_a_bad_spec_exits_2_naming_the_key_and_leaves_nothing(tail, key, capsys) -> None:
    Path("s.toml").write_text(BASE + tail + "\n")
    code, _, err = call(["sweep", "s.toml", "--workers", "1"], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("refgov: error: "), err
    assert key in err, err
    assert sorted(p.name for p in Path(".").iterdir()) == ["s.toml"]  # no runs/ folder


@pytest.mark.parametrize(
    ("flags", "key"),
    [
        (["--workers", "0"], "--workers"),
        (["--workers", "1.5"], "--workers"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers"),
        (["--recording"], "--recording"),
        (["--tls-cert", "c.pem", "--scheduler", "tls://127.0.0.1:1"], "--tls-ca-file"),
        (["--scheduler", "http://127.0.0.1:1"], "tcp://HOST:PORT"),
        # TLS without certificates: refused before connecting (nothing listens on port 1)
        (["--scheduler", "tls://127.0.0.1:1"], "TLS needs --tls-ca-file, --tls-cert and"),
        (
            [
                "--scheduler",
                "tcp://127.0.0.1:1",
                "--tls-ca-file",
                "s.toml",
                "--tls-cert",
                "s.toml",
                "--tls-key",
                "s.toml",
            ],
            "only with --scheduler tls://",
        ),
    ],
)
def test_bad_sweep_flags_exit_2_and_leave_nothing(flags, key, capsys) -> None:
    Path("s.toml").write_text(BASE + "[vary]\npayload_kg = { choice = [0.0, 1.0] }\n")
    code, _, err = call(["sweep", "s.toml", *flags], capsys)
    assert code == 2 and err.count("\n") == 1 and key in err, err
    assert sorted(p.name for p in Path(".").iterdir()) == ["s.toml"]


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("cases = 3\n[base]\nscenario = 'pd-saturated'\n", "name"),
        ("name = 'a b'\n", "name"),
        ("name = 'x'\ncases = 0\n", "cases"),
        ("name = 'x'\nseed = -1\n", "seed"),
        ("name = 'x'\nworkers = 2\n", "workers"),
        ("name = 'x'\n[base]\nduration = 4.0\n", "base.duration"),
        ("name = 'x'\n[base]\nscenario = 'nope'\n", "base.scenario = 'nope'"),
        ("name = 'x'\n[base]\nduration_s = 'long'\n", "base.duration_s = 'long'"),
        ("name = 'x'\n[base]\nseed = 3\n", "base.seed"),
        (
            "name = 'x'\n[base]\npayload_kg = 1.0\n[vary]\npayload_kg = { choice = [0.0] }\n",
            "vary.payload_kg",
        ),
        ("name = 'x'\n[base\n", "TOML"),
    ],
)
def test_bad_top_level_and_base_keys(text, key) -> None:
    with pytest.raises(ConfigError, match=None) as info:
        parse_spec(text)
    assert key in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


def test_command_is_refgov_run_when_the_cli_has_every_flag(capsys) -> None:
    config = {
        "scenario": "governor-constrained",
        "duration_s": 1.0,
        "target_rad": (-0.3, 2.6),
        "initial_rad": (0.12345678901234567, -0.5),
        "solver": "daqp",
        "seed": 123,  # no noise: the seed changes nothing
    }
    cmd = cli_command(config)
    assert cmd is not None
    assert "--target=-0.3,2.6" in cmd and "--initial=0.12345678901234566,-0.5" in cmd
    argv = shlex.split(cmd)
    assert argv[:3] == ["refgov", "run", "governor-constrained"]
    code, _, err = call([*argv[1:], "--no-recording", "--out", "r"], capsys)
    assert code == 0, err
    written = RunConfig(**{k: v for k, v in config.items() if k != "seed"})
    import json

    got = json.loads(Path("r/config.json").read_text())
    for key in ("target_rad", "initial_rad", "duration_s", "solver", "scenario"):
        assert got[key] == json.loads(json.dumps(getattr(written, key))), key


def test_command_is_python_when_a_setting_has_no_flag() -> None:
    config = {"scenario": "pd-saturated", "control_horizon": 3, "noise_q_rad": 0.001}
    config["seed"] = 5
    assert cli_command(config) is None
    cmd = reproduce_command(config)
    assert cmd == python_command(config)
    code = shlex.split(cmd)[2]
    assert "control_horizon=3" in code and "seed=5" in code  # noise: the seed matters
    assert cmd.startswith('python -c "from refgov.simulation import RunConfig, run;')


def test_plant_and_robust_settings_are_one_refgov_run_command(tmp_path) -> None:
    """A robustness case (plant, noise, seed, uncertainty set as text or as a table) is
    a ``refgov run`` command that gives the same config.json."""
    import json

    from refgov.cli import main
    from refgov.simulation import RunConfig

    for robust in ("inertia=0.7:1.3,payload=0:1,noise_q=5e-4", {"inertia": [0.8, 1.2]}):
        config = {
            "scenario": "governor-constrained",
            "target_rad": (0.5, -1.0),
            "initial_rad": (0.0, 0.0),
            "duration_s": 0.2,
            "plant_inertia_scale": 0.8,
            "payload_kg": 0.25,
            "noise_q_rad": 5e-4,
            "seed": 123456,
            "robust": robust,
        }
        out = tmp_path / str(len(str(robust)))
        argv = shlex.split(cli_command(config, str(out)))
        assert argv[:2] == ["refgov", "run"]
        assert main([*argv[1:], "--no-recording"]) == 0
        written = json.loads((out / "config.json").read_text())
        expected = RunConfig(**config).to_dict()
        for key in ("plant_inertia_scale", "payload_kg", "noise_q_rad", "seed", "robust"):
            assert written[key] == expected[key], key


@pytest.mark.parametrize(
    ("address", "loopback"),
    [
        ("tcp://127.0.0.1:8786", True),
        ("tcp://127.3.4.5:8786", True),
        ("tcp://[::1]:8786", True),
        ("tcp://localhost:8786", True),
        ("tcp://LocalHost.:8786", True),
        ("tcp://0.0.0.0:8786", False),
        ("tcp://10.0.0.5:8786", False),
        ("tcp://192.0.2.1:8786", False),
        ("tcp://[2001:db8::1]:8786", False),
        ("tcp://scheduler.invalid:8786", False),
        ("tcp://127.0.0.1.invalid:8786", False),
    ],
)
def test_plain_tcp_off_the_loopback_is_warned_about(address, loopback) -> None:
    from refgov.sweep.cluster import is_loopback, scheduler_warning

    assert is_loopback(address) is loopback
    warning = scheduler_warning(address)
    assert (warning is None) is loopback
    if warning is not None:
        assert (
            "\n" not in warning
            and "any client's code on its workers" in warning
            and "tls://" in warning
        )
    assert scheduler_warning(address.replace("tcp://", "tls://")) is None


def test_the_warning_is_one_line_on_stderr_before_connecting(capsys, monkeypatch) -> None:
    """No traffic: the Dask client is replaced by one that records the address."""
    import refgov.sweep.cluster as cluster

    reached = []

    class Unreachable:
        def __init__(self, address, security=None, **_):
            reached.append(address)
            raise ConfigError(f"--scheduler {address!r}: cannot connect: (test)")

    monkeypatch.setattr(cluster, "DaskBackend", Unreachable)
    Path("s.toml").write_text(BASE + "[vary]\npayload_kg = { choice = [0.0, 1.0] }\n")
    for address, warned in (
        ("tcp://sched.invalid:8786", True),
        ("tcp://127.0.0.1:8786", False),
    ):
        code, _, err = call(["sweep", "s.toml", "--scheduler", address], capsys)
        lines = err.splitlines()
        assert code == 2 and lines[-1].startswith("refgov: error: --scheduler"), err
        assert len(lines) == 1 + warned, err
        if warned:
            assert lines[0].startswith("refgov: warning: --scheduler tcp://sched.invalid:8786")
    assert reached == ["tcp://sched.invalid:8786", "tcp://127.0.0.1:8786"]
