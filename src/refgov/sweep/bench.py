"""Benchmark of ``refgov sweep``: ``python -m refgov.sweep.bench [--repeats N] [--quick]``.

Prints measured figures (no pass/fail):

1. speed-up of 2 local workers over 1 on the same 200 cases (the spec of the sweep
   section of the README: model mismatch on ``governor-constrained``, 4 s runs);
2. the sweep machinery's cost per case: the sweep with 1 worker against the same cases
   run one after the other by bare ``run(config, arm)`` calls in this process;
3. the coordinator's memory over a sweep of many short cases (it must stay flat).

Repeats are interleaved (bare, 1 worker, 2 workers, then again), so that load from other
processes on the machine falls on every variant alike; every repeat is printed.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread per process, workers included

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

SPEC = """
name = "bench"
cases = {draws}
seed = 1

[base]
scenario = "governor-constrained"
duration_s = {duration}

[vary]
target_rad = {{ uniform = [[-0.6, -3.2], [1.3, 3.2]] }}
initial_rad = {{ uniform = [[-0.3, -2.8], [0.9, 2.8]] }}
plant_inertia_scale = {{ uniform = [0.7, 1.3] }}
payload_kg = {{ choice = [0.0, 0.5, 1.0] }}
solver = {{ grid = ["clarabel", "daqp"] }}
"""

MEMORY_SPEC = """
name = "memory"
cases = {cases}
seed = 2

[base]
scenario = "pd-saturated"
duration_s = 0.05

[vary]
target_rad = {{ uniform = [[-0.4, -2.0], [1.0, 2.0]] }}
"""


def _bare(spec) -> tuple[float, float]:
    """Every case by ``run(RunConfig(**config), arm)`` in this process, one after another;
    returns (wall time, sum of the runs' own ``wall_s``: their time-stepping loops)."""
    from refgov.arm import load_arm
    from refgov.simulation import RunConfig, run

    arms: dict[str, object] = {}
    loops = 0.0
    t0 = time.perf_counter()
    for case in spec.cases():
        config = RunConfig(**case.config)
        if config.model not in arms:
            arms[config.model] = load_arm(config.model)
        loops += run(config, arms[config.model]).metrics["wall_s"]  # type: ignore[arg-type]
    return time.perf_counter() - t0, loops


def _loops(folder: Path) -> float:
    """Sum of the cases' ``wall_s`` in a sweep's table."""
    from refgov.sweep.results import read_results

    return float(sum(read_results(folder / "results.parquet", ["wall_s"])["wall_s"].to_pylist()))


def _sweep(spec, folder: Path, workers: int):
    from refgov.sweep.runner import sweep

    t0 = time.perf_counter()
    outcome = sweep(spec, folder, workers=workers, overwrite=True)
    wall = time.perf_counter() - t0
    if outcome.state != "finished":
        raise SystemExit(f"sweep did not finish: {outcome.message}")
    return wall, outcome


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _memory(folder: Path, cases: int) -> list[tuple[int, float]]:
    """The coordinator's resident memory as the cases come in (sampled by progress)."""
    import refgov.sweep.runner as runner
    from refgov.sweep.spec import parse_spec

    spec = parse_spec(MEMORY_SPEC.format(cases=cases))
    samples: list[tuple[int, float]] = []
    old = runner.PROGRESS_INTERVAL_S
    runner.PROGRESS_INTERVAL_S = 0.5
    try:
        runner.sweep(
            spec,
            folder,
            workers=2,
            overwrite=True,
            report=False,
            progress=lambda msg: samples.append((int(msg.split(": ")[1].split("/")[0]), _rss_mb())),
        )
    finally:
        runner.PROGRESS_INTERVAL_S = old
    return samples


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m refgov.sweep.bench")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (3)")
    parser.add_argument("--quick", action="store_true", help="40 cases of 1 s, one repeat")
    args = parser.parse_args(argv)
    from refgov.sweep.spec import parse_spec

    draws, duration, repeats = (20, 1.0, 1) if args.quick else (100, 4.0, args.repeats)
    spec = parse_spec(SPEC.format(draws=draws, duration=duration))
    n = spec.n_cases
    print(f"sweep benchmark: {n} cases of {duration:g} s ({spec.name} spec), {repeats} repeat(s)")
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at start")
    keys = ("bare", "w1", "w1_cases", "w2", "w2_cases", "bare_loops", "w1_loops", "w2_loops")
    keys += ("w1_start", "w2_start", "w1_final", "w2_final")
    rows: dict[str, list[float]] = {k: [] for k in keys}
    with tempfile.TemporaryDirectory(prefix="refgov-sweep-bench-") as tmp:
        folder = Path(tmp) / "sweep"
        for r in range(repeats):
            bare, loops = _bare(spec)
            rows["bare"].append(bare)
            rows["bare_loops"].append(loops)
            for w in (1, 2):
                wall, outcome = _sweep(spec, folder, w)
                rows[f"w{w}"].append(wall)
                rows[f"w{w}_cases"].append(outcome.cases_s)
                rows[f"w{w}_loops"].append(_loops(folder))
                rows[f"w{w}_start"].append(outcome.startup_s)
                rows[f"w{w}_final"].append(outcome.finalize_s)
            print(
                f"  repeat {r + 1}: bare {rows['bare'][-1]:.2f} s; 1 worker {rows['w1'][-1]:.2f} s "
                f"(cases {rows['w1_cases'][-1]:.2f} s); 2 workers {rows['w2'][-1]:.2f} s "
                f"(cases {rows['w2_cases'][-1]:.2f} s)",
                file=sys.stderr,
                flush=True,
            )
        med = {k: statistics.median(v) for k, v in rows.items()}
        print("\n| | " + " | ".join(f"repeat {r + 1}" for r in range(repeats)) + " | median |")
        print("|---" * (repeats + 2) + "|")
        labels = {
            "bare": f"bare run() x {n}, one process [s]",
            "w1": "sweep, 1 worker, end to end [s]",
            "w1_cases": "sweep, 1 worker, cases phase [s]",
            "w2": "sweep, 2 workers, end to end [s]",
            "w2_cases": "sweep, 2 workers, cases phase [s]",
            "bare_loops": "sum of the runs' wall_s, bare [s]",
            "w1_loops": "sum of the runs' wall_s, 1 worker [s]",
            "w2_loops": "sum of the runs' wall_s, 2 workers [s]",
            "w1_start": "sweep, 1 worker, starting the worker [s]",
            "w2_start": "sweep, 2 workers, starting the workers [s]",
            "w1_final": "sweep, 1 worker, table + summary + figures [s]",
            "w2_final": "sweep, 2 workers, table + summary + figures [s]",
        }
        for key, label in labels.items():
            cells = " | ".join(f"{v:.2f}" for v in rows[key])
            print(f"| {label} | {cells} | {med[key]:.2f} |")
        speed = [a / b for a, b in zip(rows["w1"], rows["w2"], strict=True)]
        speed_c = [a / b for a, b in zip(rows["w1_cases"], rows["w2_cases"], strict=True)]
        over = [c / b - 1 for c, b in zip(rows["w1_cases"], rows["bare"], strict=True)]
        over_e = [c / b - 1 for c, b in zip(rows["w1"], rows["bare"], strict=True)]
        print(
            "\nspeed-up, 2 workers over 1: end to end "
            + ", ".join(f"{s:.2f}x" for s in speed)
            + " ; cases phase "
            + ", ".join(f"{s:.2f}x" for s in speed_c)
        )
        print(
            "sweep overhead per case (1 worker vs bare run()): cases phase "
            + ", ".join(f"{100 * o:+.1f} %" for o in over)
            + f" ({1000 * (med['w1_cases'] - med['bare']) / n:+.2f} ms per case of "
            f"{1000 * med['bare'] / n:.1f} ms); end to end "
            + ", ".join(f"{100 * o:+.1f} %" for o in over_e)
        )
        cases = 2000 if args.quick else 10000
        samples = _memory(Path(tmp) / "memory", cases)
    if samples:
        shown = [samples[0], samples[len(samples) // 2], samples[-1]]
        print(
            f"coordinator memory over {cases} cases of 0.05 s (RSS): "
            + ", ".join(f"{mb:.0f} MB after {done} cases" for done, mb in shown)
        )
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
