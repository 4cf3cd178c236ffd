"""What a real-time budget costs the governor, measured: the paper's case (and any other)
with a wall-clock budget per step D, as a markdown table.

    python tools/realtime_table.py                      # D = 2, 5, 10, 20 ms and none
    python tools/realtime_table.py --deadlines 2 5 --repeats 3 --target 0.49,3.248 \\
        --initial 0.655,-2.601                           # another motion

Each row: the IAE and the 2 % settling time per joint, the violations, the steps over
their budget (count, p99.9 and max of the overrun), the steps that applied the certified
plan while the planning went on, and the step time (median, max). The budget is wall
clock, so the rows depend on the machine and its load: run it on a quiet machine, and
compare rows of one run only (the repeats alternate the budgets).
"""

from __future__ import annotations

import argparse

from refgov.config import RunConfig
from refgov.simulation import run


def _angles(text: str | None) -> tuple[float, ...] | None:
    return None if text is None else tuple(float(v) for v in text.split(","))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--deadlines", nargs="*", type=float, default=[2.0, 5.0, 10.0, 20.0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--target", default=None)
    parser.add_argument("--initial", default=None)
    parser.add_argument("--model", default=None)
    parser.add_argument("--ts", type=float, default=0.05)
    parser.add_argument("--duration", type=float, default=5.0)
    args = parser.parse_args(argv)
    budgets: list[float | None] = [*args.deadlines, None]
    fields: dict[str, object] = {"duration_s": args.duration, "sample_time_s": args.ts}
    if args.model:
        fields["model"] = args.model
    if args.target:
        fields["target_rad"] = _angles(args.target)
    if args.initial:
        fields["initial_rad"] = _angles(args.initial)
    rows: dict[float | None, list[dict]] = {d: [] for d in budgets}
    for _ in range(args.repeats):
        for d in budgets:
            rows[d].append(run(RunConfig("governor-constrained", deadline_ms=d, **fields)).metrics)
    print(
        "| D [ms] | IAE [rad s] | settling 2 % [s] | violations torque / joint | overruns: "
        "steps, p99.9 / max [ms] | certified plan held [steps] | step median / max [ms] |"
    )
    print("|---|---|---|---|---|---|---|")
    for d in budgets:
        for m in rows[d]:
            g = m["governor"]
            iae = " / ".join(f"{v:.3f}" for v in m["iae_rad_s"])
            settle = " / ".join("never" if v is None else f"{v:.2f}" for v in m["settling_time_s"])
            viol = f"{max(m['torque_violation_nm']):.3g} / {max(m['joint_violation_rad']):.3g}"
            over = g.get("overrun_ms")
            overruns = (
                "-"
                if over is None
                else (f"{g['deadline_overruns']}, {over['p99.9']:.2f} / {over['max']:.2f}")
            )
            step = g["step_ms"]
            print(
                f"| {'none' if d is None else f'{d:g}'} | {iae} | {settle} | {viol} | {overruns} "
                f"| {g['held_steps']} | {step['median']:.2f} / {step['max']:.1f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
