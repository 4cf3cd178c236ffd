"""``refgov``: the command line (a thin layer over :mod:`refgov.simulation`).

Exit codes: 0 on success, 2 on bad input (one line on stderr), 1 on an internal error.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from refgov.errors import ConfigError, OutputError, RefgovError
from refgov.scenarios import SCENARIOS

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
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
    {"--target", "--initial", "--kp", "--kd", "--psi", "--lam", "--duration", "--quintic-time"}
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


def _build_parser() -> _Parser:
    parser = _Parser(
        prog="refgov",
        description="MuJoCo testbed for a predictive reference governor over an arm's PD loop.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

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
        help="real-time budget of one governor step in ms (default none: deterministic)",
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
    _add_sweep_parser(sub)
    return parser


def _float(flag: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: expected a number") from None
    return value


def _amount(flag: str, text: str, expected: str) -> float:
    """A finite number, > 0 if ``expected`` says "> 0", else >= 0."""
    value = _float(flag, text)
    low_ok = value > 0 if "> 0" in expected else value >= 0
    if not (math.isfinite(value) and low_ok):
        raise ConfigError(f"{flag} {text!r}: expected a {expected}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"--seed {text!r}: expected a non-negative integer") from None
    if value < 0:
        raise ConfigError(f"--seed {text!r}: expected a non-negative integer")
    return value


def _robust(text: str | None) -> object:
    from refgov.governor.uncertainty import UncertaintySet

    if text is None:
        return None
    try:
        return UncertaintySet.parse(text)
    except ConfigError as exc:  # name the flag: "--robust inertia=1.3:0.7: ..."
        raise ConfigError(f"--{exc}") from None


def _cmd_scenarios() -> int:
    for name in SCENARIOS:
        print(name)
    return 0


def _notes(arm: object) -> None:
    for note in getattr(arm, "notes", ()):
        sys.stderr.write(f"refgov: note: {note}\n")


def _cmd_arms() -> int:
    from refgov.arm import DEFAULT_MODEL, load_arm, shipped_models

    for path in shipped_models():
        arm = load_arm(path)
        default = " (default)" if path.name == DEFAULT_MODEL else ""
        about = arm.text("refgov_description") or ""
        print(f"{path.stem:<14} {arm.n} joints  {about}{default}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from refgov.arm import DEFAULT_MODEL, load_arm
    from refgov.rundir import commit, staged, write_files
    from refgov.simulation import RunConfig, run, validate

    duration = _float("--duration", args.duration)
    if not duration > 0 or duration == float("inf"):
        raise ConfigError(f"--duration {args.duration!r}: expected a positive time in s")
    if args.initial is not None and args.keyframe is not None:
        raise ConfigError(
            f"--initial {args.initial!r} and --keyframe {args.keyframe!r}: expected one of them"
        )

    def vector(flag: str, text: str | None, parse=parse_values) -> tuple[float, ...] | None:
        return None if text is None else parse(flag, text)

    config = RunConfig(
        scenario=args.scenario,
        target_rad=vector("--target", args.target, parse_angles),
        initial_rad=vector("--initial", args.initial, parse_angles),
        keyframe=args.keyframe,
        kp=vector("--kp", args.kp),
        kd=vector("--kd", args.kd),
        psi=vector("--psi", args.psi),
        lam=vector("--lam", args.lam),
        duration_s=duration,
        model=args.model or DEFAULT_MODEL,
        reference=args.reference,
        quintic_time_s=_float("--quintic-time", args.quintic_time),
        pd_mode=args.pd_mode,
        solver=args.solver,
        prediction=args.prediction,
        deadline_ms=None if args.deadline_ms is None else _float("--deadline-ms", args.deadline_ms),
        robust=_robust(args.robust),
        plant_inertia_scale=_amount(
            "--plant-inertia-scale", args.plant_inertia_scale, "factor > 0"
        ),
        payload_kg=_amount("--payload-kg", args.payload_kg, "mass >= 0 kg"),
        noise_q_rad=_amount("--noise-q", args.noise_q, "standard deviation >= 0 rad"),
        noise_qd_rad_s=_amount("--noise-qd", args.noise_qd, "standard deviation >= 0 rad/s"),
        seed=_seed(args.seed),
    )
    arm = load_arm(config.model)
    validate(config, arm)  # every bad-input error before anything touches the disk
    _notes(arm)
    out = Path(args.out) if args.out else Path("runs") / config.scenario
    with staged(out) as staging:
        result = run(config, arm)
        write_files(result, staging, recording=not args.no_recording)
        commit(staging, out)
    m = result.metrics
    gov = m.get("governor") or {}
    if gov.get("fallbacks"):
        sys.stderr.write(
            f"refgov: warning: governor fallbacks {gov['fallbacks']} in {gov['steps']} steps "
            f"(see {out / 'metrics.json'}, 'events')\n"
        )
    print(f"{config.scenario}: wrote {out}")
    print(f"  peak commanded torque [N m]  {_fmt(m['peak_commanded_torque_nm'])}")
    print(f"  torque violation [N m]       {_fmt(m['torque_violation_nm'])}")
    print(f"  joint violation [rad]        {_fmt(m['joint_violation_rad'])}")
    print(f"  overshoot [deg]              {_fmt(m['overshoot_deg'])}")
    print(f"  settling time [s]            {m['settling_time_s']}")
    print(f"  final error [rad]            {_fmt(m['final_error_rad'])}")
    if m.get("diverged"):
        print(f"  DIVERGED at t = {m['diverged_at_s']} s")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from refgov.comparison import CASES, compare

    out = Path(args.out)
    cases = CASES[:1] if args.quick else CASES
    report = compare(
        out,
        cases=cases,
        duration_s=2.0 if args.quick else 5.0,
        recording=not args.no_recording,
        progress=lambda msg: print(msg, file=sys.stderr, flush=True),
    )
    print(f"wrote {report} and {out / 'figures'}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    import json

    from refgov.arm import DEFAULT_MODEL, load_arm
    from refgov.bench import (
        format_table,
        mj_step_floor_us,
        peer_methods,
        point_method,
        qp_floor_ms,
        robust_method,
        rows,
        run_methods,
        solver_methods,
    )
    from refgov.defaults import resolve
    from refgov.governor.solver import available_solvers
    from refgov.simulation import validate

    repeats = 1 if args.quick else int(_float("--repeats", args.repeats))
    if repeats < 1:
        raise ConfigError(f"--repeats {args.repeats!r}: expected a positive integer")
    json_path = Path(args.json) if args.json else None
    if json_path is not None and json_path.exists() and json_path.is_dir():
        raise ConfigError(f"--json {args.json!r} is a directory: expected a file path")
    models = list(dict.fromkeys(args.model or []))
    paper = load_arm(DEFAULT_MODEL)
    duration = 1.0 if args.quick else 5.0
    solvers = available_solvers()
    if not models:
        methods = solver_methods(solvers, duration_s=duration)
        methods.append(point_method(duration_s=duration))
        methods.append(robust_method(duration_s=duration))
        reference = "refgov/clarabel"
    else:  # the paper's arm (clarabel) as the reference, then each arm, every backend
        reference = f"{paper.name}/refgov/clarabel"
        methods = solver_methods(["clarabel"], duration_s=duration, prefix=f"{paper.name}/")
        for model in models:
            arm = load_arm(model)
            arm_methods = solver_methods(
                solvers, duration_s=duration, model=model, prefix=f"{arm.name}/", arm=arm
            )
            case = resolve(arm_methods[0].config, arm)
            validate(case, arm)  # bad input (a start beyond a limit, RK4) before any timing
            if args.peers:
                from refgov.peers.model import arm_parameters

                arm_parameters(arm)  # the peers model the paper's arm only: refuse others
            _notes(arm)
            methods += arm_methods
    if args.peers:
        methods += peer_methods(duration_s=duration)
    run_methods(
        methods,
        repeats=repeats,
        arm=paper,
        progress=lambda msg: print(f"  {msg}", file=sys.stderr),
    )
    table = rows(methods, reference=reference)
    floor = {"mj_step_us": mj_step_floor_us(paper), "qp_solve_ms": qp_floor_ms(methods, reference)}
    if not models:
        print(f"governor-constrained, paper case, {duration:g} s runs, {repeats} repeat(s)")
    else:
        print(f"governor-constrained, {duration:g} s runs, {repeats} repeat(s), each arm's case:")
        print(f"  {paper.name} ({paper.n} joints): the paper case (reference)")
        for method in methods:
            if method.arm is not None and method.name.endswith("/refgov/clarabel"):
                case = resolve(method.config, method.arm)
                print(
                    f"  {method.arm.name} ({method.arm.n} joints), "
                    f"{_fmt(case.initial_rad or ())} -> {_fmt(case.target_rad or ())} rad"
                )
    print(format_table(table))
    qp = floor["qp_solve_ms"]
    print(
        f"floor: one bare mj_step ({paper.name}) = {floor['mj_step_us']:.2f} us; "
        f"QP solve alone ({reference}, median) = " + (f"{qp:.3f} ms" if qp is not None else "n/a")
    )
    if json_path is not None:
        try:
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps({"rows": table, "floor": floor}, indent=2) + "\n")
        except OSError as exc:
            raise OutputError(f"--json {args.json!r} is not writable: {exc}") from exc
    return 0


def _add_sweep_parser(sub: argparse._SubParsersAction) -> None:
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


def _cmd_sweep(args: argparse.Namespace) -> int:
    # one BLAS thread per worker process (they inherit this environment)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from refgov.sweep.cluster import dask_security
    from refgov.sweep.runner import sweep
    from refgov.sweep.spec import load_spec

    workers = None
    if args.workers is not None:
        workers = int(_float("--workers", args.workers))
        if workers < 1 or workers != _float("--workers", args.workers):
            raise ConfigError(f"--workers {args.workers!r}: expected a positive integer")
    batch = int(_float("--batch", args.batch))
    if batch < 1 or batch != _float("--batch", args.batch):
        raise ConfigError(f"--batch {args.batch!r}: expected a positive integer")
    if batch != 1 and not args.scheduler:
        raise ConfigError("--batch: only with --scheduler (local workers take one case at a time)")
    if workers is not None and args.scheduler:
        raise ConfigError("--workers: not with --scheduler (the cluster's workers run the cases)")
    if args.recording and not args.keep_runs:
        raise ConfigError("--recording: only with --keep-runs (the runs are not kept otherwise)")
    security = dask_security(args.tls_ca_file, args.tls_cert, args.tls_key)
    if security is not None and not args.scheduler:
        raise ConfigError("--tls-ca-file/--tls-cert/--tls-key: only with --scheduler tls://...")
    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("runs") / "sweep" / spec.name
    try:
        outcome = sweep(
            spec,
            out,
            workers=workers,
            scheduler=args.scheduler,
            security=security,
            batch=batch,
            keep_runs=args.keep_runs,
            recording=args.recording,
            overwrite=args.overwrite,
            progress=lambda msg: print(msg, file=sys.stderr, flush=True),
        )
    except KeyboardInterrupt:
        sys.stderr.write("refgov: sweep interrupted; run the same command to resume\n")
        return 130
    if outcome.state == "interrupted":
        sys.stderr.write(f"refgov: {outcome.message}\n")
        return 130
    if outcome.state == "aborted":
        sys.stderr.write(f"refgov: error: {outcome.message}\n")
        return 1
    print(outcome.message)
    if outcome.state == "finished":
        print(f"  summary {out / 'summary.md'}, figures {out / 'figures'}")
    return 0


def _fmt(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``refgov`` console script."""
    args = _build_parser().parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    if args.command == "bench" and "numpy" not in sys.modules:
        # One BLAS thread per process, so that every method is timed on one core alike
        # (multithreaded BLAS made SLSQP's median step 63 ms instead of 37 ms here).
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ.setdefault(var, "1")
    try:
        if args.command == "scenarios":
            return _cmd_scenarios()
        if args.command == "arms":
            return _cmd_arms()
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "compare":
            return _cmd_compare(args)
        if args.command == "bench":
            return _cmd_bench(args)
        if args.command == "sweep":
            return _cmd_sweep(args)
    except RefgovError as exc:
        sys.stderr.write(f"refgov: error: {exc}\n")
        return EXIT_BAD_INPUT
    raise ConfigError(f"unknown command {args.command!r}")  # unreachable: argparse checks


if __name__ == "__main__":
    raise SystemExit(main())
