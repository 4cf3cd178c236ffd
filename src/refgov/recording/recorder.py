"""Write one simulation run of the refgov testbed to an ``.rrd`` file.

The recording is written headless through a private :class:`rerun.RecordingStream`
(no viewer is spawned, nothing goes over the network, the process-global recording
is neither used nor modified) and comes with a default blueprint
(:mod:`refgov.recording.blueprint`), so that opening the file with ``rerun run.rrd``
shows a ready-made layout.

All quantities are SI: time in s, joint angles in rad, torques in N·m, positions
in m. Everything is logged on a single duration timeline called ``"time"``.

Entity paths (``<name>`` is a joint name, escaped for use in an entity path):

* ``joints/<name>/q``, ``joints/<name>/reference``, ``joints/<name>/target``,
  ``joints/<name>/limit_lo``, ``joints/<name>/limit_hi`` -- joint angles (rad).
* ``torques/<name>/commanded``, ``torques/<name>/applied``,
  ``torques/<name>/limit_lo``, ``torques/<name>/limit_hi`` -- torques (N·m).
* ``errors/<name>`` -- tracking error ``target - q`` (rad).
* ``arm`` (LineStrips3D, m) and ``arm/joints`` (Points3D, m) -- kinematic chain; with
  :class:`ArmGeoms`, ``arm/geoms/capsules``, ``arm/geoms/cylinders``, ``arm/geoms/boxes``
  and ``arm/geoms/ellipsoids`` -- the arm's geoms, placed as MuJoCo places them.
* ``scenario`` -- static markdown summary of the run; ``keys/angles``, ``keys/torques``
  and, with a governor, ``keys/predictions`` -- static markdown keys of the plots (shown
  as cells of the layout for more than three joints).
* only with a :class:`GovernorTrace`:
  ``governor/<name>/reference`` (rad, at governor update times),
  ``governor/prediction/<name>`` and ``governor/prediction/<name>/actual``
  (LineStrips2D, the predicted and the actually realised angle over the
  prediction horizon, see :mod:`refgov.recording.prediction`),
  ``governor/prediction/frame/<name>/**`` (static axes, ticks, joint-limit lines and key
  of that joint's 2D plot), ``governor/active_constraints`` (count of active rows) and,
  when the trace has ``active_rows``, ``governor/active_constraints/<name>/<kind>_<side>``
  (count of that joint's active rows of that kind, ``angle``, ``torque`` or
  ``increment``, and side, ``lower`` or ``upper``; only those ever active),
  ``governor/fallbacks`` (TextLog, WARN, one entry per fallback),
  ``governor/fallbacks/summary`` (TextLog, INFO, one row at the run's first time: how
  many fallbacks, or none) and ``governor/fallback_marker/<kind>`` (scatter markers at
  fallback times; only when there were fallbacks).
* only with a robust governor (:class:`RobustTrace`, see :mod:`refgov.recording.robust`):
  ``governor/robust/<name>/torque_hi``, ``.../torque_lo``, ``.../torque_nominal_hi``,
  ``.../torque_nominal_lo`` (N·m, the set's and the nominal's predicted torque of the
  applied sample, widened by the trace's Coulomb level and noise effect when it has
  them), ``governor/prediction/<name>/set_lo`` and ``.../set_hi`` (the set's angle
  envelope over the horizon), ``governor/robust/inertia_estimate``,
  ``governor/robust/payload_estimate_kg`` (kg) and ``governor/robust/members``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr

from refgov.errors import OutputError
from refgov.recording.blueprint import KEYS, build_layout
from refgov.recording.data import ArmGeoms, RecordingData, RecordingError
from refgov.recording.governor import log_governor
from refgov.recording.scenario import key_markdown, scenario_markdown
from refgov.recording.style import (
    ARM_JOINT_RADIUS_M,
    ARM_LINK_RADIUS_M,
    COLOR_LIMIT_HI,
    COLOR_LIMIT_LO,
    COLOR_Q,
    COLOR_REF,
    COLOR_TARGET,
    COLOR_TAU_APPLIED,
    COLOR_TAU_CMD,
    TAU_APPLIED_WIDTH_PX,
    TAU_CMD_WIDTH_PX,
    joint_color,
    limit_line,
    line_style,
    send_columns,
    send_scalars,
)
from refgov.recording.validation import Validated, validate

__all__ = ["write_recording"]

_FLUSH_TIMEOUT_S = 300.0
_COINCIDENT_M = 1e-6

LABEL_SHARE = 0.1
"""A chain point that stays within this share of the arm's length of the labelled point
before it (over the whole run) adds its name to that label and shows none of its own:
two labels that close are drawn over each other."""


def _log_joint_series(stream: rr.RecordingStream, v: Validated) -> None:
    """Angles, torques and errors. Series names are short (the plot's title names the
    joint and the unit), so that legends stay small."""
    t_span = np.array([v.t_s[0], v.t_s[-1]])
    error = v.target_rad - v.q_rad
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        base = f"joints/{part}"
        for leaf, values, label, color in (
            ("q", v.q_rad[:, j], "q", COLOR_Q),
            ("reference", v.q_ref_rad[:, j], "PD reference", COLOR_REF),
            ("target", v.target_rad[:, j], "target", COLOR_TARGET),
        ):
            send_scalars(stream, f"{base}/{leaf}", v.t_s, np.ascontiguousarray(values))
            line_style(stream, f"{base}/{leaf}", label, color)
        lo, hi = v.joint_limits_rad[j]
        # one name for both limits: one legend entry (the colours tell them apart)
        limit_line(stream, f"{base}/limit_lo", "joint limits", float(lo), t_span, COLOR_LIMIT_LO)
        limit_line(stream, f"{base}/limit_hi", "joint limits", float(hi), t_span, COLOR_LIMIT_HI)

        tbase = f"torques/{part}"
        # applied: wide and translucent, commanded: thin on top; when they coincide (no
        # saturation) the commanded line is seen inside the applied band, not hidden
        send_scalars(
            stream, f"{tbase}/applied", v.t_s, np.ascontiguousarray(v.tau_applied_nm[:, j])
        )
        line_style(stream, f"{tbase}/applied", "applied", COLOR_TAU_APPLIED, TAU_APPLIED_WIDTH_PX)
        send_scalars(stream, f"{tbase}/commanded", v.t_s, np.ascontiguousarray(v.tau_cmd_nm[:, j]))
        line_style(stream, f"{tbase}/commanded", "commanded", COLOR_TAU_CMD, TAU_CMD_WIDTH_PX)
        tau_max = float(v.torque_limits_nm[j])
        label = f"±τmax ({'saturation' if v.saturated else 'not enforced'})"
        limit_line(stream, f"{tbase}/limit_lo", label, -tau_max, t_span, COLOR_LIMIT_LO)
        limit_line(stream, f"{tbase}/limit_hi", label, tau_max, t_span, COLOR_LIMIT_HI)

        send_scalars(stream, f"errors/{part}", v.t_s, np.ascontiguousarray(error[:, j]))
        line_style(stream, f"errors/{part}", name, joint_color(j))


def _chain_labels(names: list[str], n_points: int) -> list[str]:
    if n_points == len(names) + 2:
        return ["base", *names, "tip"]
    if n_points == len(names) + 1:
        return [*names, "tip"]
    return [f"p{i}" for i in range(n_points)]


def _merged_points(points: np.ndarray, labels: list[str]) -> tuple[np.ndarray, list[str]]:
    """Drop chain points that coincide with the previous one over the whole run (a base
    and the first joint's anchor, two joints with one origin) and join their labels, so
    that no two labels are drawn on top of each other."""
    keep = [0]
    merged = [labels[0]]
    for p in range(1, points.shape[1]):
        if np.abs(points[:, p] - points[:, keep[-1]]).max() <= _COINCIDENT_M:
            merged[-1] = f"{merged[-1]} · {labels[p]}"
        else:
            keep.append(p)
            merged.append(labels[p])
    return points[:, keep], merged


def _shared_labels(points: np.ndarray, labels: list[str]) -> list[str]:
    """The labels of the chain ``points`` (T, P, 3): a point within LABEL_SHARE of the
    arm's length of the labelled point before it, at every step, joins that label and
    gets an empty one (rerun draws no box for an empty label)."""
    length = float(np.linalg.norm(np.diff(points[0], axis=0), axis=1).sum())
    out = list(labels)
    head = 0
    for p in range(1, points.shape[1]):
        if np.linalg.norm(points[:, p] - points[:, head], axis=-1).max() <= LABEL_SHARE * length:
            out[head] = f"{out[head]} · {labels[p]}"
            out[p] = ""
        else:
            head = p
    return out


def _log_arm(stream: rr.RecordingStream, v: Validated) -> None:
    stream.log("arm", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, strict=True)
    stream.log(
        "arm",
        rr.LineStrips3D.from_fields(radii=[ARM_LINK_RADIUS_M], colors=[(170, 170, 180)]),
        static=True,
        strict=True,
    )
    # rerun takes the (frames, points, 3) array; its annotation names sequences only
    strips = rr.LineStrips3D.columns(strips=v.arm_points_m)  # type: ignore[arg-type]
    send_columns(stream, "arm", v.t_s, strips)
    points, labels = _merged_points(v.arm_points_m, _chain_labels(v.names, v.arm_points_m.shape[1]))
    labels = _shared_labels(points, labels)
    n_steps, n_points, _ = points.shape
    colors = [(255, 160, 40)] * n_points
    colors[0] = (90, 90, 90)
    colors[-1] = (44, 160, 44)
    stream.log(
        "arm/joints",
        rr.Points3D.from_fields(radii=[ARM_JOINT_RADIUS_M], colors=colors, labels=labels),
        static=True,
        strict=True,
    )
    send_columns(
        stream,
        "arm/joints",
        v.t_s,
        rr.Points3D.columns(positions=np.ascontiguousarray(points).reshape(-1, 3)).partition(
            np.full(n_steps, n_points)
        ),
    )
    if v.geoms is not None:
        _log_geoms(stream, v.geoms)


def _rotate_z(quat_xyzw: np.ndarray) -> np.ndarray:
    """The local z axis of each rotation (..., 4) -> (..., 3)."""
    x, y, z, w = np.moveaxis(quat_xyzw, -1, 0)
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def _log_geoms(stream: rr.RecordingStream, geoms: ArmGeoms) -> None:
    """One entity per kind of shape: static sizes and colours, then per frame the pose of
    every geom of that kind (instance poses, sent as columns)."""
    kinds = np.array(geoms.kinds)
    frames_n = geoms.t_s.shape[0]
    solid = rr.components.FillMode.Solid
    for kind, path in (
        ("capsule", "arm/geoms/capsules"),
        ("cylinder", "arm/geoms/cylinders"),
        ("box", "arm/geoms/boxes"),
        ("ellipsoid", "arm/geoms/ellipsoids"),
    ):
        idx = np.nonzero(kinds == kind)[0]
        if not idx.size:
            continue
        size = geoms.sizes_m[idx]
        colors = np.round(geoms.colors[idx] * 255).astype(np.uint8)
        pos = geoms.positions_m[:, idx]
        quat = geoms.quaternions_xyzw[:, idx]
        parts = np.full(frames_n, idx.size)
        flat_q = quat.reshape(-1, 4)
        static: rr.Capsules3D | rr.Cylinders3D | rr.Boxes3D | rr.Ellipsoids3D
        if kind == "capsule":
            # rerun's capsule runs from its origin along +z; MuJoCo's is centred
            start = pos - _rotate_z(quat) * size[None, :, 1:2]
            static = rr.Capsules3D.from_fields(
                lengths=2 * size[:, 1], radii=size[:, 0], colors=colors, fill_mode=solid
            )
            columns = rr.Capsules3D.columns(
                translations=start.reshape(-1, 3), quaternions=flat_q
            ).partition(parts)
        elif kind == "cylinder":
            static = rr.Cylinders3D.from_fields(
                lengths=2 * size[:, 1], radii=size[:, 0], colors=colors, fill_mode=solid
            )
            columns = rr.Cylinders3D.columns(
                centers=pos.reshape(-1, 3), quaternions=flat_q
            ).partition(parts)
        elif kind == "box":
            static = rr.Boxes3D.from_fields(half_sizes=size, colors=colors, fill_mode=solid)
            columns = rr.Boxes3D.columns(centers=pos.reshape(-1, 3), quaternions=flat_q).partition(
                parts
            )
        else:
            static = rr.Ellipsoids3D.from_fields(half_sizes=size, colors=colors, fill_mode=solid)
            columns = rr.Ellipsoids3D.columns(
                centers=pos.reshape(-1, 3), quaternions=flat_q
            ).partition(parts)
        stream.log(path, static, static=True, strict=True)
        send_columns(stream, path, geoms.t_s, columns)


def write_recording(
    path: Path,
    data: RecordingData,
    *,
    application_id: str = "refgov",
    recording_id: str | None = None,
) -> None:
    """Write ``data`` with a default blueprint to the ``.rrd`` file ``path``.

    The data is validated first; nothing is written if it is inconsistent. The
    file is written to a temporary sibling and renamed into place, so ``path``
    either holds a complete recording (footer included) when this returns or is
    left untouched. Parent directories are created as needed.

    Per-physics-step data is sent with columnar ``rr.send_columns`` on the
    duration timeline ``"time"`` (s); see the module docstring for the entity
    paths. The governor prediction is shown in one 2D view per joint: at every
    governor update the predicted angle is a line strip over the horizon (x: time
    after the update, y: angle, larger drawn higher), next to the angle actually
    realised over the same horizon, so scrubbing the timeline shows the prediction
    made at the latest update.

    Args:
        path: Output file; must end in ``.rrd``.
        data: The run to record.
        application_id: Rerun application id (the viewer keys blueprints by it).
        recording_id: Rerun recording id; random if ``None``.

    Raises:
        RecordingError: If ``path`` is not an ``.rrd`` path or ``data`` has
            inconsistent shapes or non-finite values; the message names the array,
            its shape and the expected shape.
        refgov.errors.OutputError: If the directory or file cannot be written.
    """
    path = Path(path)
    if path.suffix.lower() != ".rrd":
        raise RecordingError(f"path {str(path)!r} must end in '.rrd'")
    if not isinstance(application_id, str) or not application_id:
        raise RecordingError("application_id must be a non-empty str")
    v = validate(data)
    layout = build_layout(v)

    # Telemetry: in rerun 0.41 usage analytics are recorded by the Viewer and the
    # `rerun` CLI only; an SDK RecordingStream writing to a file sink records none
    # (checked: no analytics event is written). There is no opt-out environment
    # variable (FORCE_RERUN_ANALYTICS only forces it *on*; the presence of `CI`
    # turns it off but would also change other tools, e.g. hypothesis profiles),
    # and `rerun analytics disable` edits the user's global config. So the
    # recorder deliberately leaves os.environ and the user config alone.

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create directory {str(path.parent)!r}: {exc}") from exc
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    # A private stream: make_default/make_thread_default stay False, so the
    # process-global and thread-local recordings are neither used nor replaced.
    stream = rr.RecordingStream(application_id, recording_id=recording_id)
    done = False
    try:
        stream.save(tmp)
        stream.send_recording_name(v.scenario or "refgov run")
        # make_active: opening the file switches to this layout even if the viewer
        # remembers another blueprint for the same application id.
        stream.send_blueprint(layout.blueprint, make_active=True, make_default=True)
        stream.log(
            "scenario",
            rr.TextDocument(scenario_markdown(v, layout), media_type=rr.MediaType.MARKDOWN),
            static=True,
            strict=True,
        )
        for key in KEYS:
            if key == "predictions" and v.governor is None:
                continue
            stream.log(
                f"keys/{key}",
                rr.TextDocument(key_markdown(v, layout, key), media_type=rr.MediaType.MARKDOWN),
                static=True,
                strict=True,
            )
        _log_joint_series(stream, v)
        _log_arm(stream, v)
        if v.governor is not None:
            log_governor(stream, v, v.governor)
        stream.flush(timeout_sec=_FLUSH_TIMEOUT_S)
        stream.disconnect()  # closes the file sink and writes the footer
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise OutputError(f"cannot write recording {str(path)!r}: {exc}") from exc
        done = True
    finally:
        if not done:
            stream.disconnect()
            tmp.unlink(missing_ok=True)
