"""``refgov``: the command line (a thin layer over :mod:`refgov.simulation`).

Exit codes: 0 on success, 2 on bad input (one line on stderr), 1 on an internal error or,
with ``refgov run --strict``, a run that exceeded a limit (its directory is written).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from refgov.arguments import (
    EXIT_BAD_INPUT,
    build_parser,
    join_negative_values,
    parse_amount,
    parse_angles,
    parse_count,
    parse_erg,
    parse_float,
    parse_robust,
    parse_seed,
    parse_torque_limit,
    parse_values,
    parse_velocity_limit,
)
from refgov.display import number, values
from refgov.errors import ConfigError, OutputError, RefgovError
from refgov.scenarios import SCENARIOS

EXIT_STRICT = 1
"""``refgov run --strict``: the exit code of a run that exceeded a limit."""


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


def _min_distance(args: argparse.Namespace) -> dict[str, Any]:
    """RunConfig's min_distance_m from --min-distance, when given (else its default)."""
    if args.min_distance is None:
        return {}
    return {"min_distance_m": parse_amount("--min-distance", args.min_distance, "distance >= 0 m")}


def _timing(args: argparse.Namespace) -> dict[str, Any]:
    """``--ts`` and ``--horizon`` as RunConfig fields (absent: RunConfig's defaults)."""
    out: dict[str, Any] = {}
    if args.ts is not None:
        out["sample_time_s"] = parse_amount("--ts", args.ts, "time > 0 s")
    if args.horizon is not None:
        out["horizon"] = parse_count("--horizon", args.horizon, "a whole number of samples >= 1", 1)
    return out


def _cmd_run(args: argparse.Namespace) -> int:
    from refgov.arm import DEFAULT_MODEL, load_arm
    from refgov.metrics import exceeded
    from refgov.rundir import commit, staged, write_files
    from refgov.simulation import RunConfig, run, validate

    duration = parse_float("--duration", args.duration)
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
        quintic_time_s=parse_float("--quintic-time", args.quintic_time),
        pd_mode=args.pd_mode,
        solver=args.solver,
        prediction=args.prediction,
        deadline_ms=None
        if args.deadline_ms is None
        else parse_float("--deadline-ms", args.deadline_ms),
        work_budget=None
        if args.work_budget is None
        else parse_count("--work-budget", args.work_budget, "a whole number of units >= 0", 0),
        **_timing(args),
        robust=parse_robust(args.robust),
        plant_inertia_scale=parse_amount(
            "--plant-inertia-scale", args.plant_inertia_scale, "factor > 0"
        ),
        payload_kg=parse_amount("--payload-kg", args.payload_kg, "mass >= 0 kg"),
        noise_q_rad=parse_amount("--noise-q", args.noise_q, "standard deviation >= 0 rad"),
        noise_qd_rad_s=parse_amount("--noise-qd", args.noise_qd, "standard deviation >= 0 rad/s"),
        seed=parse_seed(args.seed),
        torque_limit_nm=vector("--torque-limit", args.torque_limit, parse_torque_limit),
        velocity_limit_rad_s=vector("--velocity-limit", args.velocity_limit, parse_velocity_limit),
        collision_constraints=not args.no_collision_constraints,
        **_min_distance(args),
        extra=parse_erg(
            args.scenario,
            {
                "--erg-kappa": args.erg_kappa,
                "--erg-influence": args.erg_influence,
                "--erg-smoothing": args.erg_smoothing,
                "--erg-static-margin": args.erg_static_margin,
            },
        ),
    )
    arm = load_arm(config.model)
    validate(config, arm)  # every bad-input error before anything touches the disk
    _notes(arm)
    _constraint_notes(config, arm)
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
    for line in summary(m):
        print(line)
    over = exceeded(m, result.arm.joint_names)
    if over:
        sys.stderr.write(
            f"refgov: warning: limits exceeded: {'; '.join(over)} (see {out / 'metrics.json'})\n"
        )
        if args.strict:
            return EXIT_STRICT
    return 0


def _constraint_notes(config: object, arm: object) -> None:
    """One stderr line on what the constrained governor keeps beyond the joint and
    torque limits: the geom pairs that can touch (or that it ignores them) and the
    speed limits, where the run has them."""
    from refgov.collision import CollisionPairs
    from refgov.config import RunConfig, resolve

    if not isinstance(config, RunConfig):
        return
    governor = config.scenario_spec.governor
    if governor == "erg":
        ignored = []
        pairs = len(CollisionPairs(arm))  # type: ignore[arg-type]
        if pairs:
            ignored.append(f"the {pairs} geom pairs the arm can bring into contact")
        if resolve(config, arm).velocity_limit_rad_s is not None:  # type: ignore[arg-type]
            ignored.append("the joint speed limits")
        if ignored:
            sys.stderr.write(
                "refgov: note: the ERG keeps the joint and torque limits only: it ignores "
                f"{' and '.join(ignored)} (measured in metrics.json)\n"
            )
        return
    if governor != "constrained":
        return
    pairs = len(CollisionPairs(arm))  # type: ignore[arg-type]
    if pairs and config.collision_constraints:
        sys.stderr.write(
            f"refgov: note: keeping the {pairs} geom pairs the arm can bring into contact at "
            f"least {number(config.min_distance_m)} m apart (--no-collision-constraints: off)\n"
        )
    elif pairs:
        sys.stderr.write(
            f"refgov: note: collision constraints off (--no-collision-constraints): the "
            f"governor ignores the {pairs} geom pairs the arm can bring into contact "
            "(contacts are measured)\n"
        )
    speed = resolve(config, arm).velocity_limit_rad_s  # type: ignore[arg-type]
    if speed is not None:
        source = "--velocity-limit" if config.velocity_limit_rad_s else "the model's"
        sys.stderr.write(
            f"refgov: note: keeping the joint speeds within {values(speed)} rad/s ({source})\n"
        )


def summary(m: dict) -> list[str]:
    """The lines ``refgov run`` prints under its first, from a run's metrics.

    Settling and the final error are against the settling target (the goal, or the
    joint's limit less the governor's back-off where the goal is beyond it; its line is
    shown when it differs from the goal); "never" for a joint not settled at the end.
    """
    rows = [
        ("peak commanded torque [N m]", values(m["peak_commanded_torque_nm"])),
        ("torque limit [N m]", values(m["torque_limit_nm"])),
        ("torque violation [N m]", values(m["torque_violation_nm"])),
        ("joint violation [rad]", values(m["joint_violation_rad"])),
        ("overshoot [deg]", values(m["overshoot_deg"])),
    ]
    if m["settling_target_rad"] != m["target_rad"]:
        rows.append(("target within limits [rad]", values(m["settling_target_rad"])))
    rows += [
        ("settled at [s]", values(m["settled_at_s"], none="never")),
        ("final error [rad]", values(m["final_settling_error_rad"])),
    ]
    if "velocity_violation_rad_s" in m:
        rows.append(("speed violation [rad/s]", values(m["velocity_violation_rad_s"])))
    if "contact_steps" in m:
        rows.append(("contact steps", str(m["contact_steps"])))
        rows.append(("closest geoms [m]", number(m["min_distance_m"], none="> 1")))
    lines = [f"  {label:<29}{text}" for label, text in rows]
    if m.get("diverged"):
        lines.append(f"  DIVERGED at t = {number(m['diverged_at_s'])} s")
    return lines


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
        deadline_methods,
        erg_method,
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

    repeats = 1 if args.quick else int(parse_float("--repeats", args.repeats))
    if repeats < 1:
        raise ConfigError(f"--repeats {args.repeats!r}: expected a positive integer")
    json_path = Path(args.json) if args.json else None
    if json_path is not None and json_path.exists() and json_path.is_dir():
        raise ConfigError(f"--json {args.json!r} is a directory: expected a file path")
    models = list(dict.fromkeys(args.model or []))
    deadlines = [parse_amount("--deadline-ms", d, "time > 0 ms") for d in args.deadline_ms or []]
    paper = load_arm(DEFAULT_MODEL)
    duration = 1.0 if args.quick else 5.0
    solvers = available_solvers()
    if not models:
        methods = solver_methods(solvers, duration_s=duration)
        methods.append(point_method(duration_s=duration))
        methods.append(robust_method(duration_s=duration))
        methods.append(erg_method(duration_s=duration))
        methods += deadline_methods(deadlines, duration_s=duration)
        reference = "refgov/clarabel"
    else:  # the paper's arm (clarabel) as the reference, then each arm, every backend
        reference = f"{paper.name}/refgov/clarabel"
        methods = solver_methods(["clarabel"], duration_s=duration, prefix=f"{paper.name}/")
        methods.append(erg_method(duration_s=duration, prefix=f"{paper.name}/"))
        methods += deadline_methods(deadlines, duration_s=duration, prefix=f"{paper.name}/")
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
            methods.append(
                erg_method(duration_s=duration, model=model, prefix=f"{arm.name}/", arm=arm)
            )
            methods += deadline_methods(
                deadlines, duration_s=duration, model=model, prefix=f"{arm.name}/", arm=arm
            )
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
                    f"{values(case.initial_rad or ())} -> {values(case.target_rad or ())} rad"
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


def _cmd_sweep(args: argparse.Namespace) -> int:
    # one BLAS thread per worker process (they inherit this environment)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from refgov.sweep.cluster import check_scheduler, dask_security, scheduler_warning
    from refgov.sweep.runner import sweep
    from refgov.sweep.spec import load_spec

    workers = None
    if args.workers is not None:
        workers = int(parse_float("--workers", args.workers))
        if workers < 1 or workers != parse_float("--workers", args.workers):
            raise ConfigError(f"--workers {args.workers!r}: expected a positive integer")
    batch = int(parse_float("--batch", args.batch))
    if batch < 1 or batch != parse_float("--batch", args.batch):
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
    if args.scheduler:
        check_scheduler(args.scheduler, security)  # before connecting: no wait, no traffic
        warning = scheduler_warning(args.scheduler)
        if warning is not None:
            sys.stderr.write(f"refgov: warning: {warning}\n")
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``refgov`` console script."""
    args = build_parser().parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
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
