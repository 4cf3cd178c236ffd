"""The ``refgov`` command line's arguments: the parser, and the parsing of flag values
into the numbers, seeds and sets :class:`refgov.simulation.RunConfig` takes, each bad
value a :class:`refgov.errors.ConfigError` naming the flag, the value and what was
expected."""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, NoReturn

from refgov.collision import DEFAULT_MIN_DISTANCE_M
from refgov.errors import ConfigError
from refgov.scenarios import SCENARIOS

if TYPE_CHECKING:  # imported when parsed: `refgov --help` stays quick
    from refgov.uncertainty import UncertaintySet

EXIT_BAD_INPUT = 2


class Parser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"refgov: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def _numbers(flag: str, text: str, expected: str, finite: str) -> tuple[float, ...]:
    """Comma-separated floats, or a ConfigError naming the flag, the value and ``expected``."""
    try:
        values = tuple(float(p.strip()) for p in text.split(","))
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: expected {expected}") from None
    if not all(v == v and abs(v) != float("inf") for v in values):
        raise ConfigError(f"{flag} {text!r}: expected {finite}")
    return values


def parse_angles(flag: str, text: str) -> tuple[float, ...]:
    """Parse ``"Q1,Q2"`` (rad) into floats, naming the flag and the value on failure."""
    return _numbers(flag, text, "comma-separated angles in rad, e.g. 1,1", "finite angles in rad")


def parse_values(flag: str, text: str) -> tuple[float, ...]:
    """Parse ``"V"`` or ``"V1,V2,..."`` (one value for every joint, or one per joint)."""
    return _numbers(
        flag,
        text,
        "one number for all joints or one per joint, comma-separated, e.g. 100 or 100,80",
        "finite numbers",
    )


VALUE_FLAGS = frozenset(
    {
        "--target",
        "--initial",
        "--kp",
        "--kd",
        "--psi",
        "--lam",
        "--duration",
        "--quintic-time",
        "--torque-limit",
    }
    | {"--erg-kappa", "--erg-influence", "--erg-smoothing", "--erg-static-margin"}
)
"""Flags whose value may be negative (angles, numbers)."""

_NEGATIVE = re.compile(r"^-(\d|\.\d)[0-9eE.,+\-\s]*$")


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--target -0.3,2.6`` -> ``--target=-0.3,2.6``: argparse takes a value that starts
    with '-' and is not a plain number for an option, and rejects the flag."""
    out: list[str] = []
    args = list(argv)
    k = 0
    while k < len(args):
        tok = args[k]
        if tok in VALUE_FLAGS and k + 1 < len(args) and _NEGATIVE.match(args[k + 1]):
            out.append(f"{tok}={args[k + 1]}")
            k += 2
            continue
        out.append(tok)
        k += 1
    return out


ERG_FLAGS: tuple[tuple[str, str, str], ...] = (
    ("--erg-kappa", "K", "gain of the dynamic safety margin, 1/s (> 0)"),
    ("--erg-influence", "RAD", "distance from a joint limit where the repulsion starts (> 0)"),
    ("--erg-smoothing", "RAD", "radius in which the attraction to the target shrinks (> 0)"),
    ("--erg-static-margin", "RAD", "distance from a joint limit where the reference stops"),
)
"""The ``refgov run`` flags of the ERG's settings (their defaults:
:mod:`refgov.baselines.explicit_governor`)."""

ERG_EXTRA = {
    "--erg-kappa": "erg_kappa",
    "--erg-influence": "erg_influence_rad",
    "--erg-smoothing": "erg_smoothing_rad",
    "--erg-static-margin": "erg_static_margin_rad",
}
"""The ``RunConfig.extra`` key each ERG flag sets."""


def parse_erg(scenario: str, values: dict[str, str | None]) -> dict[str, float]:
    """The ``RunConfig.extra`` entries of the ERG flags given (``{flag: text or None}``).

    Raises:
        ConfigError: a value is not a finite number >= 0, or a flag is given with another
            scenario than ``erg``.
    """
    given = {flag: text for flag, text in values.items() if text is not None}
    if given and scenario != "erg":
        raise ConfigError(f"{', '.join(given)}: only with the erg scenario (got {scenario!r})")
    return {
        ERG_EXTRA[flag]: parse_amount(
            flag, text, "number >= 0" if flag == "--erg-static-margin" else "number > 0"
        )
        for flag, text in given.items()
    }


def build_parser() -> Parser:
    parser = Parser(
        prog="refgov",
        description="MuJoCo testbed for a predictive reference governor over an arm's PD loop.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    sub.add_parser("scenarios", help="list the scenario names, one per line")
    sub.add_parser("arms", help="list the shipped arm models: name, joints, description")

    run = sub.add_parser(
        "run",
        help="simulate one scenario and write its run directory",
        description="Simulate one scenario. Angles in rad, one per joint, comma-separated; "
        "defaults are the arm's (the paper's case on the paper's arm).",
    )
    run.add_argument("scenario", help="one of: " + ", ".join(SCENARIOS))
    run.add_argument(
        "--target", default=None, help="goal angles Q1,Q2,... in rad (default: the arm's; 1,1)"
    )
    run.add_argument(
        "--initial", default=None, help="rest angles at t=0 in rad (default: the arm's; 0,0)"
    )
    run.add_argument(
        "--keyframe", default=None, help="start from this keyframe of the model (e.g. home)"
    )
    for flag, what in (
        ("--kp", "PD stiffness Kp, 1/s^2"),
        ("--kd", "PD damping Kd, 1/s"),
        ("--psi", "governor tracking weight psi"),
        ("--lam", "governor increment weight lambda"),
    ):
        run.add_argument(
            flag, default=None, help=f"{what}: one value for all joints or one per joint"
        )
    run.add_argument(
        "--torque-limit",
        default=None,
        metavar="L",
        help="joint torque limit in N m, one value for all joints or one per joint: for a "
        "model that states none, or tighter than the model's (never looser)",
    )
    run.add_argument(
        "--velocity-limit",
        default=None,
        metavar="RAD_S",
        help="joint speed limit in rad/s, one value for all joints or one per joint (inf: "
        "none on that joint), kept by the constrained governor (default: the model's "
        "refgov_velocity_limit, else none)",
    )
    run.add_argument(
        "--min-distance",
        default=None,
        metavar="M",
        help="distance in m the constrained governor keeps between every pair of geoms the "
        f"arm can bring into contact (default {DEFAULT_MIN_DISTANCE_M:g})",
    )
    run.add_argument(
        "--no-collision-constraints",
        action="store_true",
        help="leave contacts to the plant: the governor keeps no distance between geoms "
        "(contacts are still measured: contact_steps, min_distance_m)",
    )
    run.add_argument(
        "--strict",
        action="store_true",
        help="exit 1 when the run exceeded a limit (torque commanded over its limit, a joint "
        "past its range or over its speed limit, a contact), after writing the run directory",
    )
    run.add_argument("--duration", default="5", help="simulated time in s (default 5)")
    run.add_argument("--out", default=None, help="run directory (default runs/<scenario>)")
    run.add_argument("--no-recording", action="store_true", help="do not write recording.rrd")
    run.add_argument(
        "--reference",
        default="step",
        choices=("step", "quintic"),
        help="desired trajectory: the paper's step (default) or a quintic",
    )
    run.add_argument(
        "--quintic-time", default="2", help="duration of the quintic reference in s (default 2)"
    )
    run.add_argument(
        "--pd-mode",
        default="physics",
        choices=("physics", "zoh"),
        help="PD at every physics step (default) or torque held over Ts (unstable, see README)",
    )
    run.add_argument(
        "--solver", default="clarabel", help="qpsolvers backend of the governor (default clarabel)"
    )
    run.add_argument(
        "--model",
        default=None,
        help="MJCF file, or a shipped model's name (refgov arms); default two_link_arm",
    )
    run.add_argument(
        "--prediction",
        default="nsl",
        choices=("nsl", "point"),
        help="governor prediction: MPC-NSL (default) or one linearisation at the current state",
    )
    run.add_argument(
        "--deadline-ms",
        default=None,
        help="real-time budget of one governor step in ms; the planning that does not fit "
        "goes on over the next steps while the certified plan runs (default none)",
    )
    run.add_argument(
        "--work-budget",
        default=None,
        metavar="UNITS",
        help="a governor step's budget in units of work (a QP solve, a simulated sample, a "
        "linearisation): --deadline-ms's code path, deterministic (default none)",
    )
    run.add_argument(
        "--ts",
        default=None,
        metavar="SECONDS",
        help="the governor's sample time Ts, a whole number of physics steps (default 0.05)",
    )
    run.add_argument(
        "--horizon",
        default=None,
        metavar="N",
        help="the governor's prediction horizon Np in samples (default 60)",
    )
    run.add_argument(
        "--robust",
        default=None,
        metavar="SET",
        help="keep the limits for every plant in this set: inertia=LO:HI,payload=LO:HI,"
        "noise_q=RAD,noise_qd=RAD_S (any subset; default: the nominal governor)",
    )
    plant = run.add_argument_group("the simulated plant (the governor and PD keep the model)")
    plant.add_argument(
        "--plant-inertia-scale",
        default="1",
        metavar="S",
        help="links' masses, inertias and armature times S (default 1)",
    )
    plant.add_argument(
        "--payload-kg", default="0", metavar="M", help="point mass at the tool tip, kg (default 0)"
    )
    plant.add_argument(
        "--noise-q", default="0", metavar="RAD", help="encoder noise std on q, rad (default 0)"
    )
    plant.add_argument(
        "--noise-qd",
        default="0",
        metavar="RAD_S",
        help="measurement noise std on qdot, rad/s (default 0)",
    )
    plant.add_argument("--seed", default="0", metavar="N", help="seed of the noise (default 0)")
    explicit = run.add_argument_group("the explicit reference governor (scenario erg)")
    for flag, metavar, what in ERG_FLAGS:
        explicit.add_argument(flag, default=None, metavar=metavar, help=what)

    compare = sub.add_parser(
        "compare",
        help="the paper's study: 4 scenarios + baselines on hard cases, report and figures",
        description="Run every method on every case; write DIR/report.md and DIR/figures.",
    )
    compare.add_argument(
        "--out", default="runs/compare", help="output folder (default runs/compare)"
    )
    compare.add_argument("--no-recording", action="store_true", help="skip the .rrd files")
    compare.add_argument(
        "--quick", action="store_true", help="short mode: 2 s runs of the paper case only"
    )

    bench = sub.add_parser(
        "bench",
        help="time the governor per installed qpsolvers backend",
        description="Per-step and closed-loop timings of the governor on an arm's default "
        "case (the paper's case on the paper's arm).",
    )
    bench.add_argument(
        "--model",
        action="append",
        default=None,
        help="also bench this arm (MJCF file or shipped model name; repeatable), beside the "
        "paper's arm",
    )
    bench.add_argument(
        "--deadline-ms",
        action="append",
        default=None,
        metavar="D",
        help="also bench the governor with this budget per step (repeatable): its step "
        "times beside the overruns (count, p99.9, max) and the steps that applied the "
        "certified plan",
    )
    bench.add_argument("--json", default=None, help="also write the rows as JSON to PATH")
    bench.add_argument("--repeats", default="3", help="interleaved repeats per method (default 3)")
    bench.add_argument(
        "--quick", action="store_true", help="short mode: one repeat of 1 s runs (for CI)"
    )
    bench.add_argument(
        "--peers",
        action="store_true",
        help="also run the CasADi/IPOPT and scipy-SLSQP nonlinear MPC peers (extra 'peers')",
    )
    add_sweep_parser(sub)
    return parser


def parse_float(flag: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: expected a number") from None
    return value


def parse_amount(flag: str, text: str, expected: str) -> float:
    """A finite number, > 0 if ``expected`` says "> 0", else >= 0."""
    value = parse_float(flag, text)
    low_ok = value > 0 if "> 0" in expected else value >= 0
    if not (math.isfinite(value) and low_ok):
        raise ConfigError(f"{flag} {text!r}: expected a {expected}")
    return value


def parse_torque_limit(flag: str, text: str) -> tuple[float, ...]:
    """``--torque-limit L`` or ``L1,L2,...``: positive limits in N m."""
    limits = _numbers(
        flag,
        text,
        "one limit in N m for all joints or one per joint, comma-separated, e.g. 87 or 87,87,12",
        "finite limits in N m",
    )
    if not all(v > 0 for v in limits):
        raise ConfigError(f"{flag} {text!r}: expected positive limits in N m")
    return limits


def parse_velocity_limit(flag: str, text: str) -> tuple[float, ...]:
    """``--velocity-limit V`` or ``V1,V2,...``: positive speed limits in rad/s (``inf``:
    none on that joint)."""
    try:
        limits = tuple(float(p.strip()) for p in text.split(","))
    except ValueError:
        raise ConfigError(
            f"{flag} {text!r}: expected one speed limit in rad/s for all joints or one per "
            "joint, comma-separated, e.g. 2.62 or 2.62,2.62,5.26"
        ) from None
    if not all(v > 0 for v in limits):  # nan fails too
        raise ConfigError(f"{flag} {text!r}: expected positive speed limits in rad/s")
    return limits


def parse_seed(text: str) -> int:
    return parse_count("--seed", text, "a non-negative integer", 0)


def parse_count(flag: str, text: str, expected: str, lowest: int) -> int:
    """A whole number >= ``lowest``, else a ConfigError naming ``flag`` and ``expected``."""
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: expected {expected}") from None
    if value < lowest:
        raise ConfigError(f"{flag} {text!r}: expected {expected}")
    return value


def parse_robust(text: str | None) -> UncertaintySet | None:
    from refgov.uncertainty import UncertaintySet

    if text is None:
        return None
    try:
        return UncertaintySet.parse(text)
    except ConfigError as exc:  # name the flag: "--robust inertia=1.3:0.7: ..."
        raise ConfigError(f"--{exc}") from None


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    sweep = sub.add_parser(
        "sweep",
        help="Monte Carlo study of a TOML spec, on local cores or a Dask cluster",
        description="Run every case of SPEC.toml; write DIR/results.parquet, DIR/summary.md "
        "and DIR/figures. Rerun the same command to resume an interrupted sweep.",
    )
    sweep.add_argument("spec", help="the study's TOML spec")
    sweep.add_argument("--out", default=None, help="sweep folder (default runs/sweep/<name>)")
    sweep.add_argument(
        "--workers", default=None, help="local worker processes (default: number of cores)"
    )
    sweep.add_argument(
        "--scheduler", default=None, help="run on a Dask cluster: tcp://HOST:PORT or tls://..."
    )
    sweep.add_argument(
        "--batch", default="1", help="with --scheduler: cases per Dask task (default 1)"
    )
    sweep.add_argument("--tls-ca-file", default=None, help="CA certificate (PEM) for tls://")
    sweep.add_argument("--tls-cert", default=None, help="this client's certificate (PEM)")
    sweep.add_argument("--tls-key", default=None, help="this client's private key (PEM)")
    sweep.add_argument(
        "--keep-runs", action="store_true", help="also save each case's run directory"
    )
    sweep.add_argument(
        "--recording", action="store_true", help="with --keep-runs: write recording.rrd too"
    )
    sweep.add_argument(
        "--overwrite", action="store_true", help="replace a sweep of another spec in --out"
    )
