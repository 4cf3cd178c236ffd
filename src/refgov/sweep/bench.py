"""Benchmark of ``refgov sweep``: ``python -m refgov.sweep.bench [--repeats N] [--quick]``.

Prints measured figures (no pass/fail):

1. speed-up of 2 local workers over 1 on the same 200 cases (the spec of the sweep
   section of the README: model mismatch on ``governor-constrained``, 4 s runs);
2. the sweep machinery's cost per case: the sweep with 1 worker against the same cases
   run one after the other by bare ``run(config, arm)`` calls in this process, in CPU
   time (every process of the sweep) and in wall time;
3. the coordinator's memory over a sweep of many short cases (it must stay flat), and
   the journal's and the table's bytes per case;
4. with ``--dask``: the coordinator's CPU per case and the rate on 2000 short cases,
   local workers against a Dask scheduler and 2 workers it starts on 127.0.0.1, with one
   case per task and with ``--batch 10``.

Repeats are interleaved (bare, 1 worker, 2 workers, then again), so that load from other
processes on the machine falls on every variant alike; every repeat is printed, with a
check of what the machine gave two processes just before it (two busy loops side by
side against one: 2.0x on two idle cores). ``--wait-idle S`` waits up to S seconds
before each repeat for that check to reach 1.85x.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread per process, workers included

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import signal  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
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


def _cpu_s() -> float:
    """CPU time of this process and of its finished (joined) children, s."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _bare(spec, half: int) -> dict[str, float]:
    """Every case by ``run(RunConfig(**config), arm)`` in this process, one after another
    (``wall2``, ``cpu2``: the cases from ``half`` on)."""
    from refgov.arm import load_arm
    from refgov.simulation import RunConfig, run

    arms: dict[str, object] = {}
    loops = 0.0
    t0, c0 = time.perf_counter(), _cpu_s()
    t_half, c_half = t0, c0
    for case in spec.cases():
        if case.index == half:
            t_half, c_half = time.perf_counter(), _cpu_s()
        config = RunConfig(**case.config)
        if config.model not in arms:
            arms[config.model] = load_arm(config.model)
        loops += run(config, arms[config.model]).metrics["wall_s"]  # type: ignore[arg-type]
    t1, c1 = time.perf_counter(), _cpu_s()
    return {
        "wall": t1 - t0,
        "cpu": c1 - c0,
        "loops": loops,
        "wall2": t1 - t_half,
        "cpu2": c1 - c_half,
    }


def _sweep(spec, folder: Path, workers: int) -> dict[str, float]:
    """One sweep with ``workers`` local processes: wall and CPU time (all processes)."""
    from refgov.sweep.results import read_results
    from refgov.sweep.runner import sweep

    t0, c0 = time.perf_counter(), _cpu_s()
    outcome = sweep(spec, folder, workers=workers, overwrite=True)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    if outcome.state != "finished":
        raise SystemExit(f"sweep did not finish: {outcome.message}")
    loops = sum(read_results(folder / "results.parquet", ["wall_s"])["wall_s"].to_pylist())
    return {
        "wall": wall,
        "cpu": cpu,
        "loops": float(loops),
        "cases": outcome.cases_s,
        "start": outcome.startup_s,
        "final": outcome.finalize_s,
    }


def _burn(n: int) -> float:
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i * i
    return time.perf_counter() - t0


def _parallelism(n: int = 3_000_000) -> float:
    """What the machine gives two processes right now: (1 busy loop) / (2 at once) x 2.

    2.0 on two idle cores; about 1.0 when other work holds one of them.
    """
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_burn, [1000, 1000])  # started
        one = pool.apply(_burn, (n,))
        two = max(pool.map(_burn, [n, n]))
    return 2 * one / two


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


def _self_cpu_s() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    return me.ru_utime + me.ru_stime


def _start_cluster(folder: Path) -> tuple[str, list[subprocess.Popen[bytes]]]:
    """A Dask scheduler and 2 single-thread workers on 127.0.0.1 (stopped by the caller)."""
    from refgov.sweep.cluster import LOOPBACK_FLAGS

    dask = str(Path(sys.executable).with_name("dask"))
    sched = folder / "scheduler.json"
    log = open(folder / "dask.log", "wb")  # noqa: SIM115  (closed with the processes)
    procs = [
        subprocess.Popen(
            [dask, "scheduler", *LOOPBACK_FLAGS, "--port", "0", "--scheduler-file", str(sched)],
            stdout=log, stderr=log, start_new_session=True,
        )
    ]  # fmt: skip
    deadline = time.monotonic() + 60
    while not sched.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    address = json.loads(sched.read_text())["address"]
    procs.append(
        subprocess.Popen(
            [dask, "worker", address, "--nthreads", "1", "--nworkers", "2", *LOOPBACK_FLAGS,
             "--local-directory", str(folder / "worker")],
            stdout=log, stderr=log, start_new_session=True,
        )
    )  # fmt: skip
    return address, procs


def _stop_cluster(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in reversed(procs):
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
    for proc in reversed(procs):
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=20)


def _dask(folder: Path, cases: int) -> None:
    """Coordinator CPU per case and rate: local workers, Dask with 1 and 10 cases a task."""
    from refgov.sweep.runner import sweep
    from refgov.sweep.spec import parse_spec

    spec = parse_spec(MEMORY_SPEC.format(cases=cases))
    address, procs = _start_cluster(folder)
    try:
        print(f"\n{cases} cases of 0.05 s (pd-saturated); Dask: scheduler + 2 workers, 127.0.0.1")
        print("| where | coordinator CPU per case [ms] | cases/s | table [s] |")
        print("|---|---|---|---|")
        variants = (
            ("local, 2 workers", {"workers": 2}),
            ("Dask, 1 case per task", {"scheduler": address}),
            ("Dask, --batch 10", {"scheduler": address, "batch": 10}),
        )
        for name, kwargs in variants:
            c0 = _self_cpu_s()
            out = sweep(spec, folder / "sweep", overwrite=True, report=False, **kwargs)
            cpu = _self_cpu_s() - c0
            if out.state != "finished":
                raise SystemExit(f"sweep did not finish: {out.message}")
            rate = spec.n_cases / out.cases_s
            print(f"| {name} | {1000 * cpu / cases:.2f} | {rate:.0f} | {out.finalize_s:.2f} |")
    finally:
        _stop_cluster(procs)


ROWS = {
    "par": "machine: 2 busy loops / 1, before the repeat [x]",
    "bare.wall": "bare run() one after another: wall [s]",
    "bare.cpu": "bare run(): CPU [s]",
    "w1.wall": "sweep, 1 worker: wall, end to end [s]",
    "w1.cases": "sweep, 1 worker: cases phase [s]",
    "w1.cpu": "sweep, 1 worker: CPU, all processes [s]",
    "w2.wall": "sweep, 2 workers: wall, end to end [s]",
    "w2.cases": "sweep, 2 workers: cases phase [s]",
    "w2.cpu": "sweep, 2 workers: CPU, all processes [s]",
    "h1.cases": "sweep of the first half, 1 worker: cases phase [s]",
    "h1.cpu": "sweep of the first half, 1 worker: CPU [s]",
    "bare.wall2": "bare run(), second half: wall [s]",
    "bare.cpu2": "bare run(), second half: CPU [s]",
    "w1.start": "sweep, 1 worker: start the worker [s]",
    "w2.start": "sweep, 2 workers: start the workers [s]",
    "w2.final": "sweep: table + summary + figures [s]",
    "bare.loops": "sum of the runs' own wall_s: bare [s]",
    "w1.loops": "sum of the runs' own wall_s: 1 worker [s]",
    "w2.loops": "sum of the runs' own wall_s: 2 workers [s]",
}


def _wait_idle(limit_s: float) -> float:
    """Wait (up to ``limit_s``) until two busy loops run side by side (>= 1.85x)."""
    deadline = time.monotonic() + limit_s
    par = _parallelism()
    while par < 1.85 and time.monotonic() < deadline:
        time.sleep(5.0)
        par = _parallelism()
    return par


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m refgov.sweep.bench")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (3)")
    parser.add_argument("--quick", action="store_true", help="40 cases of 1 s, one repeat")
    parser.add_argument(
        "--wait-idle",
        type=float,
        default=0.0,
        metavar="S",
        help="before each repeat, wait up to S seconds for two idle cores",
    )
    parser.add_argument(
        "--dask",
        action="store_true",
        help="also time the coordinator on a Dask scheduler + 2 workers on 127.0.0.1",
    )
    args = parser.parse_args(argv)
    from refgov.sweep.spec import parse_spec

    draws, duration, repeats = (20, 1.0, 1) if args.quick else (100, 4.0, args.repeats)
    spec = parse_spec(SPEC.format(draws=draws, duration=duration))
    half_spec = parse_spec(SPEC.format(draws=draws // 2, duration=duration))  # its first cases
    n = spec.n_cases
    print(f"sweep benchmark: {n} cases of {duration:g} s ({spec.name} spec), {repeats} repeat(s)")
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at start")
    rows: dict[str, list[float]] = {k: [] for k in ROWS}
    with tempfile.TemporaryDirectory(prefix="refgov-sweep-bench-") as tmp:
        folder = Path(tmp) / "sweep"
        for r in range(repeats):
            rows["par"].append(_wait_idle(args.wait_idle) if args.wait_idle else _parallelism())
            results = {"bare": _bare(spec, half_spec.n_cases)}
            results["h1"] = _sweep(half_spec, folder, 1)
            results["w1"] = _sweep(spec, folder, 1)
            results["w2"] = _sweep(spec, folder, 2)
            for key in ROWS:
                if key != "par":
                    name, field = key.split(".")
                    rows[key].append(results[name][field])
            print(
                f"  repeat {r + 1}: bare {rows['bare.wall'][-1]:.2f} s, 1 worker "
                f"{rows['w1.wall'][-1]:.2f} s, 2 workers {rows['w2.wall'][-1]:.2f} s",
                file=sys.stderr,
                flush=True,
            )
        sizes = [
            (folder / name).stat().st_size / n for name in ("journal.jsonl", "results.parquet")
        ]
        cases = 2000 if args.quick else 10000
        samples = _memory(Path(tmp) / "memory", cases)
        if args.dask:
            (Path(tmp) / "dask").mkdir()
            _dask(Path(tmp) / "dask", 2000)
    print("\n| | " + " | ".join(f"repeat {r + 1}" for r in range(repeats)) + " | median |")
    print("|---" * (repeats + 2) + "|")
    for key, label in ROWS.items():
        cells = " | ".join(f"{v:.2f}" for v in rows[key])
        print(f"| {label} | {cells} | {statistics.median(rows[key]):.2f} |")

    def ratios(a: str, b: str) -> str:
        values = [x / y for x, y in zip(rows[a], rows[b], strict=True)]
        return (
            ", ".join(f"{v:.2f}x" for v in values) + f" (median {statistics.median(values):.2f}x)"
        )

    def overhead(a: str, b: str, less: str | None = None) -> str:
        minus = rows[less] if less else [0.0] * repeats
        pairs = zip(rows[a], minus, rows[b], strict=True)
        values = [100 * ((x - m) / y - 1) for x, m, y in pairs]
        return (
            ", ".join(f"{v:+.1f} %" for v in values)
            + f" (median {statistics.median(values):+.1f} %)"
        )

    print(f"\nspeed-up, 2 workers over 1, end to end: {ratios('w1.wall', 'w2.wall')}")
    print(f"speed-up, 2 workers over 1, cases phase: {ratios('w1.cases', 'w2.cases')}")
    # per case: the second half of the cases, as (whole sweep) - (sweep of the first half)
    per_case = "sweep cost per case over bare run() (second half of the cases, 1 worker)"
    print(f"{per_case}, CPU: {overhead('w1.cpu', 'bare.cpu2', 'h1.cpu')}")
    print(f"{per_case}, wall: {overhead('w1.cases', 'bare.wall2', 'h1.cases')}")
    print(f"sweep, 1 worker, over bare run(), all {n} cases, CPU: {overhead('w1.cpu', 'bare.cpu')}")
    print(f"sweep, 1 worker, over bare run(), end to end wall: {overhead('w1.wall', 'bare.wall')}")
    if samples:
        shown = [samples[0], samples[len(samples) // 2], samples[-1]]
        print(
            f"coordinator memory over {cases} cases of 0.05 s (RSS): "
            + ", ".join(f"{mb:.0f} MB after {done} cases" for done, mb in shown)
        )
    print(f"per case: journal {sizes[0]:.0f} B, results.parquet {sizes[1]:.0f} B ({n} cases)")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
