"""``refgov compare``: the paper's study on one plant, with honest baselines and hard cases.

Every (case, method) pair is one ordinary run, saved as a run directory under
``DIR/runs/<case>/<method>/``. The report (``DIR/report.md``) and the figures
(``DIR/figures/*.png``) are then built *from those files only*: each table value is read
back from a run's ``metrics.json``, so no number is typed into the report.

Methods (all on the same plant; "saturated" plants clamp torque at the limits):

============================ ==================================================== =========
method                       layer above the PD                                   plant
============================ ==================================================== =========
``pd-unconstrained``         none (the step itself), paper 5.1                    no limit
``pd-saturated``             none, paper 5.2                                      saturated
``governor-unconstrained``   integrated MPC-NSL governor, no constraints, 5.3     no limit
``governor-constrained``     integrated MPC-NSL governor, constrained, 5.4        saturated
``conventional``             same MPC, layers independent (:mod:`refgov.baselines`) saturated
``scalar``                   scalar reference governor (Bemporad 1998)            saturated
``governor-point``           the constrained governor with one linearisation at   saturated
                             the current state for the whole horizon (not MPC-NSL)
``governor-robust``          the constrained governor keeping its limits for every saturated
                             plant of :data:`ROBUST_SET` (2-link cases only)
``erg``                      explicit reference governor (Nicotra and Garone      saturated
                             2018), closed form (scenario ``erg``)
``governor-realtime``        the constrained governor with a work budget of       saturated
                             :data:`REALTIME_UNITS` per step
============================ ==================================================== =========

Cases: the paper's step; a target outside the joint range; a target near the q2 limit;
an elbow swing from one side of its range to the other (where the single-point
linearisation breaks the torque limit and MPC-NSL does not); the plant's inertia +-30 %
against the nominal model used by the PD layer and the governors; a 1 kg payload at the
tip; measurement noise on q and qdot (seeded); and the shipped 6- and 7-DOF arms (gravity,
Menagerie parameters) on a move from ``home`` that drives their shoulders into their
torque limits.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from refgov.arm import Arm, load_arm
from refgov.config import RunConfig
from refgov.errors import OutputError
from refgov.rundir import METRICS_FILE, TRAJECTORY_FILE, save
from refgov.simulation import run
from refgov.supervisors import SupervisorFactory


@dataclass(frozen=True)
class Case:
    """A comparison case: a name, a one-line description, and settings on the paper's case."""

    name: str
    description: str
    settings: dict[str, Any]
    nominal: bool  # the governor's model is exact (no mismatch, no noise)


CASES: tuple[Case, ...] = (
    Case("paper", "the paper's step to q_d = [1, 1] rad from rest at 0", {}, True),
    Case(
        "outside-range",
        "target q1 = 1.3 rad (74.5 deg) beyond the 60 deg limit",
        {"target_rad": (1.3, 1.0)},
        True,
    ),
    Case(
        "near-q2-limit",
        "target q2 = -2.9 rad (-166 deg), 4 deg inside the -170 deg limit",
        {"target_rad": (0.5, -2.9)},
        True,
    ),
    Case(
        "elbow-swing",
        "elbow swing from -149 deg to beyond its +170 deg limit, shoulder 0.655 -> 0.49 rad",
        {"target_rad": (0.49, 3.248), "initial_rad": (0.655, -2.601)},
        True,
    ),
    Case(
        "inertia+30",
        "plant link inertias +30 % vs the nominal model",
        {"plant_inertia_scale": 1.3},
        False,
    ),
    Case(
        "inertia-30",
        "plant link inertias -30 % vs the nominal model",
        {"plant_inertia_scale": 0.7},
        False,
    ),
    Case("payload", "1 kg point payload at the tool tip (plant only)", {"payload_kg": 1.0}, False),
    Case(
        "ur5e",
        "UR5e-class 6-DOF arm with gravity, from home: pan 2 rad and lift the shoulder to -3 rad",
        {"model": "ur5e", "keyframe": "home", "target_rad": (2.0, -3.0, 0.5, -1.571, -1.571, 0.0)},
        True,
    ),
    Case(
        "panda",
        "Franka-Panda-class 7-DOF arm with gravity, from home: reach out (joints 1, 2 to 2.5, 1.5)",
        {
            "model": "panda",
            "keyframe": "home",
            "target_rad": (2.5, 1.5, 0.0, -1.0, 0.0, 1.571, -0.785),
        },
        True,
    ),
    Case(
        "noise",
        "Gaussian noise on the governor's q (1 mrad) and qdot (10 mrad/s), seed 1",
        {"noise_q_rad": 1e-3, "noise_qd_rad_s": 1e-2, "seed": 1},
        False,
    ),
)


def _baseline(name: str) -> SupervisorFactory:
    from refgov import baselines

    return getattr(baselines, name)


@dataclass(frozen=True)
class Method:
    """A compared method: its label, scenario (plant + built-in layer), optional factory,
    and settings of its own (``RunConfig`` fields, applied before the case's)."""

    name: str
    scenario: str
    factory: Callable[[], SupervisorFactory] | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    only: tuple[str, ...] | None = None  # the cases it runs on (None: every case)

    def runs_on(self, case: Case) -> bool:
        return self.only is None or case.name in self.only


REALTIME_UNITS = 20
"""The work budget per step of ``governor-realtime`` (a QP solve, a simulated sample or a
linearisation each count one): the real-time governor's planning spread over steps, in
counted units so that the report stays deterministic (:mod:`refgov.governor.budget`)."""

ROBUST_SET = "inertia=0.7:1.3,payload=0:1,noise_q=1e-3,noise_qd=1e-2"
"""The uncertainty set of ``governor-robust``: it holds every mismatch case's plant (the
inertia +-30 % cases at its corners, the payload case on an edge) and the noise case's
noise."""


METHODS: tuple[Method, ...] = (
    Method("pd-unconstrained", "pd-unconstrained"),
    Method("pd-saturated", "pd-saturated"),
    Method("governor-unconstrained", "governor-unconstrained"),
    Method("governor-constrained", "governor-constrained"),
    Method("conventional", "governor-constrained", lambda: _baseline("conventional")),
    Method("scalar", "governor-constrained", lambda: _baseline("scalar")),
    Method("governor-point", "governor-constrained", settings={"prediction": "point"}),
    Method(
        "governor-robust",
        "governor-constrained",
        settings={"robust": ROBUST_SET},
        only=(
            "paper",
            "outside-range",
            "near-q2-limit",
            "elbow-swing",
            "inertia+30",
            "inertia-30",
            "payload",
            "noise",
        ),
    ),
    Method("erg", "erg"),
    Method("governor-realtime", "governor-constrained", settings={"work_budget": REALTIME_UNITS}),
)


def run_dir(out: Path, case: str, method: str) -> Path:
    """Where one run of the comparison lives."""
    return Path(out) / "runs" / case / method


def run_all(
    out: Path,
    *,
    cases: tuple[Case, ...] = CASES,
    methods: tuple[Method, ...] = METHODS,
    duration_s: float = 5.0,
    recording: bool = True,
    progress: Callable[[str], None] | None = None,
    arm: Arm | None = None,
) -> list[tuple[Case, Method]]:
    """Run every (case, method) and save each run directory; returns what ran."""
    paper = arm if arm is not None else load_arm()
    arms: dict[str, Arm] = {}
    done: list[tuple[Case, Method]] = []
    total = sum(method.runs_on(case) for case in cases for method in methods)
    k = 0
    for case in cases:
        model = case.settings.get("model")
        case_arm = paper if model is None else arms.setdefault(model, load_arm(model))
        for method in methods:
            if not method.runs_on(case):
                continue
            k += 1
            start = time.perf_counter()
            # one constructor call: an arm's own defaults fill what neither sets
            config = RunConfig(
                method.scenario, duration_s=duration_s, **{**method.settings, **case.settings}
            )
            factory = method.factory() if method.factory is not None else None
            result = run(config, case_arm, supervisor=factory, label=method.name)
            save(result, run_dir(out, case.name, method.name), recording=recording)
            done.append((case, method))
            if progress is not None:
                progress(
                    f"[{k:>2}/{total}] {case.name:<14} {method.name:<23} "
                    f"{time.perf_counter() - start:5.2f} s"
                )
    return done


# --------------------------------------------------------------------------- report
COLUMNS: tuple[tuple[str, str, str], ...] = (
    # (metrics key, header, format)
    ("peak_commanded_torque_nm", "peak tau cmd [N m]", "{:.1f}"),
    ("torque_violation_nm", "tau violation [N m]", "{:.3g}"),
    ("joint_violation_rad", "joint violation [rad]", "{:.3g}"),
    ("overshoot_deg", "overshoot [deg]", "{:.2f}"),
    ("settling_time_s", "settling 2 % [s]", "{:.3f}"),
    ("final_error_rad", "final error [rad]", "{:.4f}"),
    ("final_admissible_error_rad", "error to admissible [rad]", "{:.4f}"),
    ("iae_rad_s", "IAE [rad s]", "{:.3f}"),
)


def format_value(value: Any, fmt: str) -> str:
    """One table cell: per-joint lists joined with ' / ', None as '-'."""
    if value is None:
        return "-"
    if isinstance(value, list):
        return " / ".join(format_value(v, fmt) for v in value)
    return fmt.format(value)


def load_metrics(out: Path, case: str, method: str) -> dict[str, Any]:
    """A run's ``metrics.json``."""
    return json.loads((run_dir(out, case, method) / METRICS_FILE).read_text())


def step_ms(metrics: dict[str, Any]) -> str:
    gov = metrics.get("governor")
    if not gov or not gov.get("step_ms") or gov["step_ms"].get("median") is None:
        return "-"
    return f"{gov['step_ms']['median']:.3f}"


def table(out: Path, case: Case, methods: tuple[Method, ...]) -> list[str]:
    """Markdown table of one case, every cell read from the runs' metrics.json."""
    header = "| method | " + " | ".join(h for _, h, _ in COLUMNS) + " | step median [ms] |"
    sep = "|" + "---|" * (len(COLUMNS) + 2)
    lines = [header, sep]
    for method in methods:
        if not method.runs_on(case):
            continue
        m = load_metrics(out, case.name, method.name)
        cells = [format_value(m[key], fmt) for key, _, fmt in COLUMNS]
        lines.append(f"| {method.name} | " + " | ".join(cells) + f" | {step_ms(m)} |")
    return lines


def write_report(
    out: Path,
    *,
    cases: tuple[Case, ...] = CASES,
    methods: tuple[Method, ...] = METHODS,
    figures: list[Path] | None = None,
) -> Path:
    """Write ``DIR/report.md`` from the run directories under ``DIR/runs``."""
    out = Path(out)
    lines = [
        "# refgov compare",
        "",
        "Generated by `refgov compare`. Every value below is read from the run's",
        "`metrics.json` under `runs/<case>/<method>/`. Lists are per joint (joint 1 / joint 2).",
        "Violations: torque = max over physics steps of |commanded| - limit (0 = saturation",
        "never acted); joint = largest exceedance of the joint limits.",
        "Governor step times are wall-clock and differ from run to run; all else is",
        "deterministic.",
        "",
        "Methods: " + ", ".join(f"`{m.name}`" for m in methods) + " (see the README).",
        "",
    ]
    for case in cases:
        lines += [f"## {case.name}", "", case.description + ".", ""]
        lines += table(out, case, methods)
        lines.append("")
    if figures:
        lines += ["## Figures", ""]
        for fig in figures:
            rel = fig.relative_to(out)
            lines.append(f"![{fig.stem}]({rel.as_posix()})")
        lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


# -------------------------------------------------------------------------- figures
def write_figures(
    out: Path, *, cases: tuple[Case, ...] = CASES, methods: tuple[Method, ...] = METHODS
) -> list[Path]:
    """PNG figures mirroring the paper's Figs 4-9, from the saved trajectories."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(out) / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for case in cases:
        runs = {}
        for method in methods:
            if not method.runs_on(case):
                continue
            path = run_dir(out, case.name, method.name)
            with np.load(path / TRAJECTORY_FILE) as npz:
                runs[method.name] = {k: npz[k] for k in npz.files}
            runs[method.name]["config"] = json.loads((path / "config.json").read_text())
        any_cfg = next(iter(runs.values()))["config"]
        # an unlimited side is null in config.json: nan here, and no line drawn
        limits = np.array(
            [[np.nan if v is None else v for v in row] for row in any_cfg["joint_limits_rad"]]
        )
        tau_lim = np.asarray(any_cfg["torque_limits_nm"])
        names = any_cfg["joint_names"]
        n = len(names)
        fig, axes = plt.subplots(4, n, figsize=(min(6 * n, 28), 13), sharex=True, squeeze=False)
        for k, (name, data) in enumerate(runs.items()):
            t = data["t"]
            color = f"C{k}"
            for j in range(n):
                axes[0, j].plot(t, np.degrees(data["q"][:, j]), label=name, lw=1.2, color=color)
                axes[1, j].plot(
                    t, np.degrees(data["target"][:, j] - data["q"][:, j]), lw=1.0, color=color
                )
                axes[2, j].plot(t, data["tau_cmd"][:, j], lw=1.0, color=color)
                if name not in ("pd-unconstrained", "pd-saturated"):
                    axes[3, j].plot(t, np.degrees(data["q_ref"][:, j]), lw=1.0, color=color)
        for j in range(n):
            first = next(iter(runs.values()))
            axes[0, j].plot(
                first["t"], np.degrees(first["target"][:, j]), "k--", lw=0.8, label="target"
            )
            for lim in limits[j][np.isfinite(limits[j])]:
                axes[0, j].axhline(np.degrees(lim), color="r", lw=0.8, ls=":")
                axes[3, j].axhline(np.degrees(lim), color="r", lw=0.8, ls=":")
            for sign in (-1, 1):
                axes[2, j].axhline(sign * tau_lim[j], color="r", lw=0.8, ls=":")
            axes[2, j].set_ylim(-3 * tau_lim[j], 3 * tau_lim[j])
            axes[0, j].set_title(f"{names[j]}: joint position [deg] (limits dotted)")
            axes[1, j].set_title(f"{names[j]}: position error [deg]")
            axes[2, j].set_title(
                f"{names[j]}: commanded torque [N m] (limits dotted, clipped view)"
            )
            axes[3, j].set_title(f"{names[j]}: reference sent to the PD [deg]")
            axes[3, j].set_xlabel("time [s]")
            for ax in axes[:, j]:
                ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=8, loc="best")
        fig.suptitle(f"refgov compare: {case.name} ({case.description})")
        fig.tight_layout()
        path = folder / f"{case.name}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        written.append(path)
    return written


def compare(
    out: Path,
    *,
    cases: tuple[Case, ...] = CASES,
    methods: tuple[Method, ...] = METHODS,
    duration_s: float = 5.0,
    recording: bool = True,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Run the whole study into ``out`` and return the report's path."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {str(out)!r} exists and is not a directory")
    try:  # fail before any simulation if the folder cannot be made
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {str(out)!r} is not writable: {exc.strerror or exc}") from exc
    if (out / "runs").exists():
        shutil.rmtree(out / "runs")
    run_all(
        out,
        cases=cases,
        methods=methods,
        duration_s=duration_s,
        recording=recording,
        progress=progress,
    )
    figures = write_figures(out, cases=cases, methods=methods)
    return write_report(out, cases=cases, methods=methods, figures=figures)
