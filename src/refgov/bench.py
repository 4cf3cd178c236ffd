"""Speed benchmark of the governor: per-step time and closed-loop wall time per method.

``refgov bench`` runs the paper's constrained case (target [1, 1], 5 s, 1 ms physics) with
refgov's governor on every installed qpsolvers backend, and the same case with the
single-point prediction (``refgov/clarabel-point``), so that MPC-NSL's cost is measured
beside it, and with the robust governor over an uncertainty set
(``refgov/clarabel-robust``, :data:`ROBUST_SET`), and the explicit reference governor
(``erg``: closed form, no QP). ``--model`` (repeatable) benches other
arms on their default cases (for the shipped arms: from the keyframe ``home`` to the
model's ``refgov_target``, :mod:`refgov.defaults`) in the same run, beside the paper arm
with clarabel as the reference. Methods are interleaved across repeats so that machine
drift affects all of them alike. Every figure is measured and printed, never asserted in tests.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import mujoco
import numpy as np

from refgov.arm import DEFAULT_MODEL, Arm, load_arm
from refgov.config import RunConfig
from refgov.metrics import percentiles
from refgov.simulation import run
from refgov.supervisors import SupervisorFactory


@dataclass
class Method:
    """One benchmarked method: a label, a config and (optionally) a supervisor factory."""

    name: str
    config: RunConfig
    factory: SupervisorFactory | None = None
    arm: Arm | None = None  # None: the run's arm (run_methods' ``arm``)
    steps_ms: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    parts_ms: dict[str, list[float]] = field(default_factory=dict)
    metrics: dict[str, Any] | None = None
    overruns: int = 0
    overrun_ms: list[float] = field(default_factory=list)
    held_steps: int = 0


def _step_times(supervisor: Any) -> dict[str, list[float]]:
    timings = getattr(supervisor, "timings", None)
    if isinstance(timings, dict):
        out = {k: list(v) for k, v in timings.items()}
        calls = getattr(supervisor, "solve_calls_ms", None)
        if isinstance(calls, list):
            out["solve_call_ms"] = list(calls)
        return out
    steps = getattr(supervisor, "step_ms", None)  # the peers keep a plain list
    if isinstance(steps, list):
        return {"step_ms": list(steps)}
    return {}


def mj_step_floor_us(arm: Arm, repeats: int = 20000) -> float:
    """Median-free mean time of one bare ``mj_step`` of the arm (no callback), us."""
    model = arm.new_model()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data)
    start = time.perf_counter()
    for _ in range(repeats):
        mujoco.mj_step(model, data)
    return (time.perf_counter() - start) / repeats * 1e6


def run_methods(
    methods: list[Method],
    *,
    repeats: int,
    arm: Arm | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[Method]:
    """Run every method ``repeats`` times, interleaved, after one warm-up run each."""
    arm = arm if arm is not None else load_arm()
    for method in methods:  # warm-up: imports, caches, first-call costs
        run(
            replace(method.config, duration_s=0.2),
            method.arm or arm,
            supervisor=method.factory,
        )
    for rep in range(repeats):
        for method in methods:
            if progress is not None:
                progress(f"repeat {rep + 1}/{repeats}: {method.name}")
            gc.collect()  # each run starts from a collected heap, whatever ran before it
            result = run(method.config, method.arm or arm, supervisor=method.factory)
            times = _step_times(result.supervisor)
            method.steps_ms.extend(times.get("step_ms", []))
            for key, values in times.items():
                method.parts_ms.setdefault(key, []).extend(values)
            method.wall_s.append(float(result.metrics["wall_s"]))
            method.metrics = result.metrics
            governor = result.metrics.get("governor") or {}
            deadline = governor.get("deadline_ms")
            if deadline is not None:
                over = np.maximum(np.asarray(times.get("step_ms", [])) - deadline, 0.0)
                method.overrun_ms.extend(over.tolist())
                method.overruns += int(np.count_nonzero(over))
            method.held_steps += int(governor.get("held_steps") or 0)
    return methods


def rows(methods: list[Method], reference: str | None = None) -> list[dict[str, Any]]:
    """One JSON-ready row per method."""
    out: list[dict[str, Any]] = []
    base = next((m for m in methods if m.name == reference), methods[0] if methods else None)
    base_step = percentiles(base.steps_ms) if base else {"median": None, "p99": None}

    def ratio(value: float | None, to: float | None) -> float | None:
        return value / to if value is not None and to else None

    for m in methods:
        step = percentiles(m.steps_ms)
        metrics = m.metrics or {}
        governor = metrics.get("governor") or {}
        out.append(
            {
                "method": m.name,
                "arm": (m.arm.name if m.arm is not None else None),
                "joints": len(metrics.get("peak_commanded_torque_nm") or []),
                "step_ms": step,
                "ratio_to_default": ratio(step["median"], base_step["median"]),
                "p99_ratio_to_default": ratio(step["p99"], base_step["p99"]),
                "parts_ms": {k: percentiles(v) for k, v in m.parts_ms.items() if k != "step_ms"},
                "wall_s": percentiles(m.wall_s),
                "iae_rad_s": metrics.get("iae_rad_s"),
                "peak_commanded_torque_nm": metrics.get("peak_commanded_torque_nm"),
                "torque_violation_nm": metrics.get("torque_violation_nm"),
                "joint_violation_rad": metrics.get("joint_violation_rad"),
                "deadline_ms": governor.get("deadline_ms"),
                "overruns": m.overruns,
                "overrun_ms": _overrun_stats(m.overrun_ms),
                "held_steps": m.held_steps,
                "runs": len(m.wall_s),
            }
        )
    return out


def solver_methods(
    solvers: list[str],
    duration_s: float = 5.0,
    model: str = DEFAULT_MODEL,
    *,
    prefix: str = "",
    arm: Arm | None = None,
) -> list[Method]:
    """refgov's constrained governor on ``model``'s default case (the paper's case on the
    paper's arm; see :mod:`refgov.defaults`), one method per backend, named
    ``<prefix>refgov/<solver>``."""
    return [
        Method(
            f"{prefix}refgov/{s}",
            RunConfig("governor-constrained", duration_s=duration_s, solver=s, model=model),
            arm=arm,
        )
        for s in solvers
    ]


def point_method(duration_s: float = 5.0) -> Method:
    """The paper's case with the single-point prediction (``prediction="point"``)."""
    return Method(
        "refgov/clarabel-point",
        RunConfig("governor-constrained", duration_s=duration_s, prediction="point"),
    )


ROBUST_SET = "inertia=0.7:1.3,payload=0:1,noise_q=5e-4"
"""The uncertainty set of ``refgov/clarabel-robust`` (the README's robust figures)."""


def robust_method(duration_s: float = 5.0) -> Method:
    """The paper's case (the nominal plant) with the robust governor over ROBUST_SET:
    what keeping the limits for the set costs per step, beside the nominal governor."""
    return Method(
        "refgov/clarabel-robust",
        RunConfig("governor-constrained", duration_s=duration_s, robust=ROBUST_SET),
    )


def erg_method(
    duration_s: float = 5.0,
    model: str = DEFAULT_MODEL,
    *,
    prefix: str = "",
    arm: Arm | None = None,
) -> Method:
    """The explicit reference governor (scenario ``erg``, closed form) on ``model``'s
    default case, named ``<prefix>erg``."""
    return Method(f"{prefix}erg", RunConfig("erg", duration_s=duration_s, model=model), arm=arm)


def deadline_methods(
    deadlines: list[float],
    duration_s: float = 5.0,
    model: str = DEFAULT_MODEL,
    *,
    prefix: str = "",
    arm: Arm | None = None,
) -> list[Method]:
    """The constrained governor (clarabel) on ``model``'s default case with each budget
    per step of ``deadlines`` (ms), named ``<prefix>refgov/clarabel-D<ms>``."""
    return [
        Method(
            f"{prefix}refgov/clarabel-D{d:g}",
            RunConfig("governor-constrained", duration_s=duration_s, model=model, deadline_ms=d),
            arm=arm,
        )
        for d in deadlines
    ]


def peer_methods(duration_s: float = 5.0) -> list[Method]:
    """The nonlinear-MPC peers on the same problem (needs the ``peers`` extra)."""
    from refgov.peers import casadi_nmpc, slsqp_nmpc

    config = RunConfig("governor-constrained", duration_s=duration_s)
    return [
        Method("casadi-ipopt", config, casadi_nmpc),
        Method("scipy-slsqp", config, slsqp_nmpc),
    ]


def qp_floor_ms(methods: list[Method], name: str = "refgov/clarabel") -> float | None:
    """Median time of one QP solve (one qpsolvers call) inside refgov's default governor,
    ms; the closed-form steps call none."""
    for m in methods:
        calls = m.parts_ms.get("solve_call_ms", [])
        if m.name == name and calls:
            return float(np.median(calls))
    return None


def _overrun_stats(over_ms: list[float]) -> dict[str, float] | None:
    """p99.9 and max of the steps' overruns past their deadline, ms (None: no deadline)."""
    if not over_ms:
        return None
    a = np.asarray(over_ms)
    return {"p99.9": float(np.percentile(a, 99.9)), "max": float(a.max())}


def format_table(table: list[dict[str, Any]]) -> str:
    """A fixed-width text table of :func:`rows`."""
    width = max([22, *(len(r["method"]) + 1 for r in table)])
    header = (
        f"{'method':<{width}} {'step med ms':>11} {'step p99 ms':>11} {'x default':>9} "
        f"{'p99 x':>6} {'run wall s':>10} {'IAE rad s':>16} {'peak tau N m':>16} "
        f"{'viol tau/q':>12}"
    )
    budgeted = any(r.get("deadline_ms") is not None for r in table)
    if budgeted:
        header += f" {'overruns n p99.9/max ms':>24} {'held':>6}"
    lines = [header, "-" * len(header)]
    for r in table:
        med = r["step_ms"]["median"]
        p99 = r["step_ms"]["p99"]
        ratio = r["ratio_to_default"]
        p99_ratio = r.get("p99_ratio_to_default")
        iae = r["iae_rad_s"] or []
        peak = r["peak_commanded_torque_nm"] or []
        tv = max(r["torque_violation_nm"] or [0.0])
        jv = max(r["joint_violation_rad"] or [0.0])
        lines.append(
            f"{r['method']:<{width}} {med if med is not None else float('nan'):>11.3f} "
            f"{p99 if p99 is not None else float('nan'):>11.3f} "
            f"{ratio if ratio is not None else float('nan'):>9.2f} "
            f"{p99_ratio if p99_ratio is not None else float('nan'):>6.2f} "
            f"{r['wall_s']['median'] or float('nan'):>10.3f} "
            f"{_joints(iae, '{:.3f}', sum, 'sum'):>16} "
            f"{_joints(peak, '{:.1f}', max, 'max'):>16} "
            f"{tv:>5.2g}/{jv:<6.2g}"
        )
        if budgeted:
            over = r.get("overrun_ms")
            text = "" if over is None else f"{r['overruns']} {over['p99.9']:.2f}/{over['max']:.2f}"
            lines[-1] += f" {text:>24} {r.get('held_steps', 0) if over else '':>6}"
    return "\n".join(lines)


def _joints(
    values: list[float], fmt: str, summary: Callable[[list[float]], float], how: str
) -> str:
    """Per-joint values for up to two joints, else one summary (``how``: its name)."""
    if len(values) <= 2:
        return ", ".join(fmt.format(v) for v in values)
    return f"{how} {fmt.format(summary(values))}"
