"""The run directory: the files a run leaves behind (a contract other tools read).

``DIR/metrics.json``, ``DIR/trajectory.npz``, ``DIR/config.json`` and, unless disabled,
``DIR/recording.rrd``. A run is written into a hidden staging directory beside ``DIR``
and renamed into place only when every file is complete, so a failure never leaves a
half-written run directory.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from refgov.errors import OutputError
from refgov.metrics import limits_json
from refgov.simulation import RunResult

METRICS_FILE = "metrics.json"
TRAJECTORY_FILE = "trajectory.npz"
CONFIG_FILE = "config.json"
RECORDING_FILE = "recording.rrd"


def versions() -> dict[str, str]:
    """Versions of refgov and the packages whose behaviour a run depends on."""
    out: dict[str, str] = {"python": platform.python_version()}
    for dist in ("refgov", "mujoco", "rerun-sdk", "numpy", "qpsolvers", "clarabel"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


@contextmanager
def staged(out: Path) -> Iterator[Path]:
    """A staging directory for the run directory ``out``; fails early if unwritable.

    Inside the block, write the files and call :func:`commit`. If the block raises, the
    staging directory and any parent folders this created are removed, so a failed run
    leaves nothing behind.

    Raises:
        OutputError: ``out`` is an existing file, or its parent cannot be created or
            written.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {str(out)!r} exists and is not a directory")
    created: list[Path] = []
    parent = out.parent.absolute()
    while not parent.exists():
        created.append(parent)
        parent = parent.parent
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    except OSError as exc:
        _remove_empty(created)
        raise OutputError(f"--out {str(out)!r} is not writable: {exc.strerror or exc}") from exc
    try:
        yield staging
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        _remove_empty(created)
        raise


def _remove_empty(folders: list[Path]) -> None:
    for folder in folders:  # deepest first
        try:
            folder.rmdir()
        except OSError:
            return


def resolved_config(result: RunResult) -> dict[str, Any]:
    """``config.json``: the settings as resolved, the arm's facts, and the versions."""
    arm = result.arm
    return {
        **result.config.to_dict(),
        "model_path": str(arm.path),
        "joint_names": list(arm.joint_names),
        "physics_timestep_s": arm.timestep_s,
        "torque_saturation": result.config.scenario_spec.saturate,
        "governor": result.config.scenario_spec.governor,
        "joint_limits_rad": limits_json(arm.joint_limits_rad),
        "joint_limits_enforced": arm.joint_limits_enforced.tolist(),
        "passive_joint_names": list(arm.passive_joint_names),
        "model_notes": list(arm.notes),
        "torque_limits_nm": arm.torque_limits_nm.tolist(),
        "torque_limit_sources": list(arm.torque_limit_sources),
        "model_torque_limits_nm": [
            s.nm if np.isfinite(s.nm) else None for s in arm.stated_torque_limits
        ],
        "versions": versions(),
    }


def run_settings(config: Any) -> tuple[str, ...]:
    """The scenario text's lines about the plant, the measurement noise and the
    uncertainty set of a run's (resolved) config."""
    scale, payload = float(config.plant_inertia_scale), float(config.payload_kg)
    if scale == 1.0 and payload == 0.0:
        lines = ["plant: the controller's nominal model (inertia x1, no payload)"]
    else:
        lines = [
            f"plant: inertia x{scale:g}, payload {payload:g} kg, against the controller's "
            "nominal model (x1, no payload)"
        ]
    q, qd = float(config.noise_q_rad), float(config.noise_qd_rad_s)
    if q > 0 or qd > 0:
        lines.append(
            f"measurement noise on the governor's state: {q * 1e3:g} mrad, "
            f"{qd * 1e3:g} mrad/s (one standard deviation, seed {config.seed})"
        )
    robust = config.robust
    if robust is not None:
        (ilo, ihi), (plo, phi) = robust.inertia, robust.payload_kg
        noise = (
            f", measurement noise {robust.noise_q_rad * 1e3:g} mrad, "
            f"{robust.noise_qd_rad_s * 1e3:g} mrad/s"
            if robust.noise_q_rad or robust.noise_qd_rad_s
            else ", no measurement noise"
        )
        lines.append(
            f"uncertainty set (the governor keeps the limits for every plant in it): "
            f"inertia x{ilo:g} to x{ihi:g}, payload {plo:g} to {phi:g} kg{noise}"
        )
    return tuple(lines)


def recording_data(result: RunResult) -> Any:
    """The rerun recording's input, built from a result."""
    from dataclasses import asdict

    from refgov.geometry import geom_frames
    from refgov.recording import ArmGeoms, RecordingData
    from refgov.recording.traces import trace_of

    geoms = geom_frames(result.arm, result.t, result.q)
    return RecordingData(
        scenario=result.config.scenario,
        joint_names=list(result.arm.joint_names),
        t_s=result.t,
        q_rad=result.q,
        q_ref_rad=result.q_ref,
        target_rad=result.target,
        tau_cmd_nm=result.tau_cmd,
        tau_applied_nm=result.tau_applied,
        joint_limits_rad=result.arm.joint_limits_rad,
        torque_limits_nm=result.arm.torque_limits_nm,
        saturated=result.config.scenario_spec.saturate,
        arm_points_m=result.arm.chain_points(result.q),
        governor=trace_of(result.supervisor),
        geoms=ArmGeoms(**asdict(geoms)) if geoms.kinds else None,
        run_settings=run_settings(result.config),
    )


def write_files(result: RunResult, folder: Path, *, recording: bool = True) -> None:
    """Write the run's files into ``folder`` (which must exist)."""
    (folder / METRICS_FILE).write_text(json.dumps(result.metrics, indent=2) + "\n")
    (folder / CONFIG_FILE).write_text(json.dumps(resolved_config(result), indent=2) + "\n")
    arrays: dict[str, Any] = result.arrays()  # names: arrays (not numpy's keyword options)
    np.savez_compressed(folder / TRAJECTORY_FILE, **arrays)
    if recording:
        from refgov.recording import write_recording

        write_recording(folder / RECORDING_FILE, recording_data(result))


def commit(staging: Path, out: Path) -> None:
    """Move a complete staging directory to ``out``, replacing an older run there."""
    out = Path(out)
    old: Path | None = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        out.rename(old)
    staging.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def save(result: RunResult, out: Path, *, recording: bool = True) -> Path:
    """Write ``result`` to the run directory ``out`` atomically; returns ``out``."""
    with staged(out) as staging:
        write_files(result, staging, recording=recording)
        commit(staging, Path(out))
    return Path(out)
