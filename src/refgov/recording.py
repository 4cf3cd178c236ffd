"""Rerun recorder: write one simulation run of the refgov testbed to an ``.rrd`` file.

The recording is written headless through a private :class:`rerun.RecordingStream`
(no viewer is spawned, nothing goes over the network, the process-global recording
is neither used nor modified) and comes with a default blueprint, so that opening
the file with ``rerun run.rrd`` shows a ready-made layout.

All quantities are SI: time in s, joint angles in rad, torques in N·m, positions
in m. Everything is logged on a single duration timeline called ``"time"``.

Entity paths (``<name>`` is a joint name, escaped for use in an entity path):

* ``joints/<name>/q``, ``joints/<name>/reference``, ``joints/<name>/target``,
  ``joints/<name>/limit_lo``, ``joints/<name>/limit_hi`` -- joint angles (rad).
* ``torques/<name>/commanded``, ``torques/<name>/applied``,
  ``torques/<name>/limit_lo``, ``torques/<name>/limit_hi`` -- torques (N·m).
* ``errors/<name>`` -- tracking error ``target - q`` (rad).
* ``arm`` (LineStrips3D, m) and ``arm/joints`` (Points3D, m) -- kinematic chain.
* ``scenario`` -- static markdown summary of the run.
* only with a :class:`GovernorTrace`:
  ``governor/<name>/reference`` (rad, at governor update times),
  ``governor/prediction/<name>`` and ``governor/prediction/<name>/actual``
  (LineStrips2D, the predicted and the actually realised angle over the
  prediction horizon, see :func:`write_recording`), ``governor/prediction/frame/**``
  (static axes, ticks and joint-limit lines of that 2D plot),
  ``governor/active_constraints`` (count), ``governor/fallbacks`` (TextLog, WARN)
  and ``governor/fallback_marker/<kind>`` (scatter markers at fallback times).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from refgov.errors import OutputError, RefgovError

__all__ = [
    "GovernorTrace",
    "RecordingData",
    "RecordingError",
    "write_recording",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Rgb = tuple[int, int, int]

#: Name of the (duration, seconds) timeline every temporal datum is logged on.
TIMELINE = "time"

#: Joint names that would collide with fixed entity paths under ``governor/``
#: (``governor/<name>/reference``) or ``governor/prediction/`` (``.../frame``).
RESERVED_JOINT_NAMES = frozenset(
    {"prediction", "active_constraints", "fallbacks", "fallback_marker", "frame"}
)

# Colors of the series inside one per-joint plot.
_COLOR_Q: Rgb = (31, 119, 180)  # blue: measured angle / applied torque
_COLOR_REF: Rgb = (255, 127, 14)  # orange: PD reference / commanded torque
_COLOR_TARGET: Rgb = (127, 127, 127)  # gray: user target
_COLOR_LIMIT: Rgb = (214, 39, 40)  # red: joint / torque limits
_COLOR_GOV_REF: Rgb = (148, 103, 189)  # purple: governor reference samples
_COLOR_AXES: Rgb = (150, 150, 150)
# One color per joint wherever joints share a plot (errors, prediction). No red.
_JOINT_PALETTE: tuple[Rgb, ...] = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (255, 127, 14),
    (23, 190, 207),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
)
# One color per fallback kind.
_FALLBACK_PALETTE: tuple[Rgb, ...] = (
    (214, 39, 40),
    (255, 127, 14),
    (227, 119, 194),
    (140, 86, 75),
)

_LINE_WIDTH_PX = 1.5  # ui points
_LIMIT_WIDTH_PX = 1.0  # ui points
_ARM_LINK_RADIUS_M = 0.012
_ARM_JOINT_RADIUS_M = 0.025
_STRIP_RADIUS_UI = 1.5  # ui points (2D prediction plot)
_PREDICTION_ASPECT = 2.0  # width / height of the 2D prediction plot
_FLUSH_TIMEOUT_S = 300.0


class RecordingError(RefgovError, ValueError):
    """Raised when the data handed to :func:`write_recording` is inconsistent.

    A :class:`ValueError` and a :class:`refgov.errors.RefgovError`, so the CLI
    reports it like any other validation failure.
    """


@dataclass(frozen=True, eq=False)
class GovernorTrace:
    """What the reference governor did during a run.

    ``K`` is the number of governor updates, ``Np`` the number of predicted
    samples per update, ``n`` the number of joints and ``E`` the number of
    fallback events.

    Attributes:
        t_s: ``(K,)`` governor update times, s (non-decreasing).
        reference_rad: ``(K, n)`` reference sent to the PD layer at each update, rad.
        predicted_t_s: ``(K, Np)`` absolute time of each predicted sample, s.
        predicted_q_rad: ``(K, Np, n)`` predicted joint angles at each update, rad.
        active_constraints: ``(K,)`` non-negative integer number of active
            constraints at each update.
        fallback_t_s: ``(E,)`` times of fallback events, s.
        fallback_kind: ``E`` labels of the fallback events, e.g. ``"soft"``,
            ``"shifted"``, ``"hold"``.
    """

    t_s: np.ndarray
    reference_rad: np.ndarray
    predicted_t_s: np.ndarray
    predicted_q_rad: np.ndarray
    active_constraints: np.ndarray
    fallback_t_s: np.ndarray
    fallback_kind: list[str]


@dataclass(frozen=True, eq=False)
class RecordingData:
    """Everything :func:`write_recording` puts into a recording.

    ``T`` is the number of physics steps, ``n`` the number of joints and ``P``
    the number of points of the kinematic chain.

    Attributes:
        scenario: Human-readable scenario name; also used as recording name.
        joint_names: ``n`` unique joint names, e.g. ``["shoulder", "elbow"]``.
        t_s: ``(T,)`` physics-step times, s (non-decreasing).
        q_rad: ``(T, n)`` joint angles, rad.
        q_ref_rad: ``(T, n)`` reference held by the PD layer, rad.
        target_rad: ``(T, n)`` user target, rad.
        tau_cmd_nm: ``(T, n)`` torque commanded by the PD layer, N·m.
        tau_applied_nm: ``(T, n)`` torque actually applied (after saturation), N·m.
        joint_limits_rad: ``(n, 2)`` joint limits ``[lo, hi]``, rad. ``-inf`` /
            ``+inf`` mark an unlimited side (its limit line is then omitted).
        torque_limits_nm: ``(n,)`` symmetric torque limit ``> 0``, N·m; ``+inf``
            means unlimited (limit lines omitted).
        saturated: Whether the plant saturates torque at ``torque_limits_nm``.
        arm_points_m: ``(T, P, 3)`` world positions of the kinematic chain
            (base, each joint origin, ..., tool tip), m; drawn as a line strip.
        governor: Optional trace of the reference governor.
    """

    scenario: str
    joint_names: list[str]
    t_s: np.ndarray
    q_rad: np.ndarray
    q_ref_rad: np.ndarray
    target_rad: np.ndarray
    tau_cmd_nm: np.ndarray
    tau_applied_nm: np.ndarray
    joint_limits_rad: np.ndarray
    torque_limits_nm: np.ndarray
    saturated: bool
    arm_points_m: np.ndarray
    governor: GovernorTrace | None = None


# --------------------------------------------------------------------------- #
# Validation
# --------------------------------------------------------------------------- #


@dataclass(frozen=True, eq=False)
class _Governor:
    t_s: FloatArray
    reference_rad: FloatArray
    predicted_t_s: FloatArray
    predicted_q_rad: FloatArray
    active_constraints: IntArray
    fallback_t_s: FloatArray
    fallback_kind: list[str]


@dataclass(frozen=True, eq=False)
class _Validated:
    scenario: str
    names: list[str]
    parts: list[str]  # entity-path-escaped joint names
    t_s: FloatArray
    q_rad: FloatArray
    q_ref_rad: FloatArray
    target_rad: FloatArray
    tau_cmd_nm: FloatArray
    tau_applied_nm: FloatArray
    joint_limits_rad: FloatArray
    torque_limits_nm: FloatArray
    saturated: bool
    arm_points_m: FloatArray
    governor: _Governor | None


def _float_array(
    name: str,
    value: object,
    shape: Sequence[int | None],
    labels: Sequence[str],
    *,
    allow_inf: bool = False,
) -> FloatArray:
    """Convert ``value`` to a float64 array and check its shape and finiteness.

    ``shape`` entries of ``None`` accept any size; ``labels`` name each axis in
    error messages (e.g. ``"T"``, ``"n"``).
    """
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"{name} must be a numeric array: {exc}") from exc
    shown = tuple("?" if d is None else d for d in shape)
    expected = (
        "("
        + ", ".join(f"{lab}={d}" if lab else str(d) for d, lab in zip(shown, labels, strict=True))
        + ("," if len(shape) == 1 else "")
        + ")"
    )
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        raise RecordingError(f"{name} has shape {arr.shape}, expected {expected}")
    if np.isnan(arr).any():
        raise RecordingError(f"{name} (shape {arr.shape}) contains NaN")
    if not allow_inf and not np.isfinite(arr).all():
        raise RecordingError(f"{name} (shape {arr.shape}) contains non-finite values")
    return np.ascontiguousarray(arr)


def _check_monotonic(name: str, t: FloatArray) -> None:
    if t.size > 1 and bool(np.any(np.diff(t) < 0.0)):
        first = int(np.argmax(np.diff(t) < 0.0))
        raise RecordingError(
            f"{name} (shape {t.shape}) must be non-decreasing; "
            f"{name}[{first + 1}]={t[first + 1]!r} < {name}[{first}]={t[first]!r}"
        )


def _validate_names(joint_names: object) -> tuple[list[str], list[str]]:
    if isinstance(joint_names, str) or not isinstance(joint_names, Sequence):
        raise RecordingError(f"joint_names must be a list of str, got {type(joint_names).__name__}")
    names = list(joint_names)
    if not names:
        raise RecordingError("joint_names has length 0, expected at least one joint")
    for i, name in enumerate(names):
        if not isinstance(name, str) or not name.strip():
            raise RecordingError(f"joint_names[{i}]={name!r} must be a non-empty str")
        if name in RESERVED_JOINT_NAMES:
            raise RecordingError(
                f"joint_names[{i}]={name!r} is reserved (would collide with an entity "
                f"path); reserved: {sorted(RESERVED_JOINT_NAMES)}"
            )
    if len(set(names)) != len(names):
        raise RecordingError(f"joint_names must be unique, got {names}")
    return names, [rr.escape_entity_path_part(name) for name in names]


def _validate_governor(gov: GovernorTrace, n: int) -> _Governor:
    if not isinstance(gov, GovernorTrace):
        raise RecordingError(f"governor must be a GovernorTrace or None, got {type(gov).__name__}")
    t_s = _float_array("governor.t_s", gov.t_s, (None,), ("K",))
    k = t_s.shape[0]
    _check_monotonic("governor.t_s", t_s)
    reference = _float_array("governor.reference_rad", gov.reference_rad, (k, n), ("K", "n"))
    predicted_t = _float_array("governor.predicted_t_s", gov.predicted_t_s, (k, None), ("K", "Np"))
    n_pred = predicted_t.shape[1]
    if k > 0 and n_pred == 0:
        raise RecordingError(
            f"governor.predicted_t_s has shape {predicted_t.shape}, expected (K={k}, Np>=1)"
        )
    predicted_q = _float_array(
        "governor.predicted_q_rad", gov.predicted_q_rad, (k, n_pred, n), ("K", "Np", "n")
    )
    active = _float_array("governor.active_constraints", gov.active_constraints, (k,), ("K",))
    if bool(np.any(active < 0)) or bool(np.any(active != np.round(active))):
        raise RecordingError(
            f"governor.active_constraints (shape {active.shape}) must hold non-negative integers"
        )
    fallback_t = _float_array("governor.fallback_t_s", gov.fallback_t_s, (None,), ("E",))
    e = fallback_t.shape[0]
    kinds = gov.fallback_kind
    if isinstance(kinds, str) or not isinstance(kinds, Sequence):
        raise RecordingError(
            f"governor.fallback_kind must be a list of str, got {type(kinds).__name__}"
        )
    if len(kinds) != e:
        raise RecordingError(
            f"governor.fallback_kind has length {len(kinds)}, expected (E={e},) "
            "to match governor.fallback_t_s"
        )
    for i, kind in enumerate(kinds):
        if not isinstance(kind, str) or not kind:
            raise RecordingError(f"governor.fallback_kind[{i}]={kind!r} must be a non-empty str")
    return _Governor(
        t_s=t_s,
        reference_rad=reference,
        predicted_t_s=predicted_t,
        predicted_q_rad=predicted_q,
        active_constraints=active.astype(np.int64),
        fallback_t_s=fallback_t,
        fallback_kind=list(kinds),
    )


def _validate(data: RecordingData) -> _Validated:
    if not isinstance(data, RecordingData):
        raise RecordingError(f"data must be a RecordingData, got {type(data).__name__}")
    if not isinstance(data.scenario, str):
        raise RecordingError(f"scenario must be a str, got {type(data.scenario).__name__}")
    names, parts = _validate_names(data.joint_names)
    n = len(names)
    t_s = _float_array("t_s", data.t_s, (None,), ("T",))
    t = t_s.shape[0]
    if t == 0:
        raise RecordingError("t_s has shape (0,), expected at least one physics step")
    _check_monotonic("t_s", t_s)
    tn = ("T", "n")
    q = _float_array("q_rad", data.q_rad, (t, n), tn)
    q_ref = _float_array("q_ref_rad", data.q_ref_rad, (t, n), tn)
    target = _float_array("target_rad", data.target_rad, (t, n), tn)
    tau_cmd = _float_array("tau_cmd_nm", data.tau_cmd_nm, (t, n), tn)
    tau_app = _float_array("tau_applied_nm", data.tau_applied_nm, (t, n), tn)
    limits = _float_array(
        "joint_limits_rad", data.joint_limits_rad, (n, 2), ("n", ""), allow_inf=True
    )
    if bool(np.any(limits[:, 0] > limits[:, 1])):
        bad = int(np.argmax(limits[:, 0] > limits[:, 1]))
        raise RecordingError(
            f"joint_limits_rad (shape {limits.shape}) row {bad} ({names[bad]}) has "
            f"lo={limits[bad, 0]!r} > hi={limits[bad, 1]!r}"
        )
    if bool(np.any(limits[:, 0] == np.inf)) or bool(np.any(limits[:, 1] == -np.inf)):
        raise RecordingError(f"joint_limits_rad (shape {limits.shape}) has lo=+inf or hi=-inf")
    tau_lim = _float_array("torque_limits_nm", data.torque_limits_nm, (n,), ("n",), allow_inf=True)
    if bool(np.any(tau_lim <= 0.0)):
        raise RecordingError(
            f"torque_limits_nm (shape {tau_lim.shape}) must be > 0, got {tau_lim.tolist()}"
        )
    arm = _float_array("arm_points_m", data.arm_points_m, (t, None, 3), ("T", "P", ""))
    if arm.shape[1] < 2:
        raise RecordingError(f"arm_points_m has shape {arm.shape}, expected (T={t}, P>=2, 3)")
    governor = None if data.governor is None else _validate_governor(data.governor, n)
    return _Validated(
        scenario=data.scenario,
        names=names,
        parts=parts,
        t_s=t_s,
        q_rad=q,
        q_ref_rad=q_ref,
        target_rad=target,
        tau_cmd_nm=tau_cmd,
        tau_applied_nm=tau_app,
        joint_limits_rad=limits,
        torque_limits_nm=tau_lim,
        saturated=bool(data.saturated),
        arm_points_m=arm,
        governor=governor,
    )


# --------------------------------------------------------------------------- #
# Logging helpers
# --------------------------------------------------------------------------- #


def _joint_color(j: int) -> Rgb:
    return _JOINT_PALETTE[j % len(_JOINT_PALETTE)]


def _time(t_s: FloatArray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=t_s)


def _columns(stream: rr.RecordingStream, path: str, t_s: FloatArray, columns: Any) -> None:
    """Send ``columns`` (one row per time of ``t_s``) to ``path`` on the time line."""
    rr.send_columns(path, indexes=[_time(t_s)], columns=columns, recording=stream, strict=True)


def _scalars(stream: rr.RecordingStream, path: str, t_s: FloatArray, values: FloatArray) -> None:
    """Send one scalar series ``values`` (same length as ``t_s``) as columns."""
    _columns(stream, path, t_s, rr.Scalars.columns(scalars=values))


def _send_strips(
    stream: rr.RecordingStream,
    path: str,
    t_s: np.ndarray,
    strips: Any,
    *,
    color: tuple[int, ...],
    radius: float,
    label: str,
) -> None:
    """A static style for ``path``, then one 2D line strip per time of ``t_s`` (columns)."""
    stream.log(
        path,
        rr.LineStrips2D.from_fields(
            colors=[color],
            radii=rr.Radius.ui_points(radius),
            labels=[label],
            show_labels=False,
        ),
        static=True,
        strict=True,
    )
    _columns(stream, path, t_s, rr.LineStrips2D.columns(strips=strips))


def _line_style(
    stream: rr.RecordingStream, path: str, name: str, color: Rgb, width: float = _LINE_WIDTH_PX
) -> None:
    stream.log(
        path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True, strict=True
    )


def _limit_line(
    stream: rr.RecordingStream, path: str, name: str, value: float, t_span: FloatArray
) -> None:
    """A horizontal line at ``value``: two samples at the first and last step time."""
    if not np.isfinite(value):
        return
    _scalars(stream, path, t_span, np.full(t_span.shape, value))
    _line_style(stream, path, name, _COLOR_LIMIT, _LIMIT_WIDTH_PX)


def _log_joint_series(stream: rr.RecordingStream, v: _Validated) -> None:
    t_span = np.array([v.t_s[0], v.t_s[-1]])
    error = v.target_rad - v.q_rad
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        base = f"joints/{part}"
        for leaf, values, label, color in (
            ("q", v.q_rad[:, j], "q (rad)", _COLOR_Q),
            ("reference", v.q_ref_rad[:, j], "PD reference (rad)", _COLOR_REF),
            ("target", v.target_rad[:, j], "target (rad)", _COLOR_TARGET),
        ):
            _scalars(stream, f"{base}/{leaf}", v.t_s, np.ascontiguousarray(values))
            _line_style(stream, f"{base}/{leaf}", f"{name} {label}", color)
        lo, hi = v.joint_limits_rad[j]
        _limit_line(stream, f"{base}/limit_lo", f"{name} lower limit (rad)", float(lo), t_span)
        _limit_line(stream, f"{base}/limit_hi", f"{name} upper limit (rad)", float(hi), t_span)

        tbase = f"torques/{part}"
        _scalars(stream, f"{tbase}/commanded", v.t_s, np.ascontiguousarray(v.tau_cmd_nm[:, j]))
        _line_style(stream, f"{tbase}/commanded", f"{name} commanded τ (N·m)", _COLOR_REF)
        _scalars(stream, f"{tbase}/applied", v.t_s, np.ascontiguousarray(v.tau_applied_nm[:, j]))
        _line_style(stream, f"{tbase}/applied", f"{name} applied τ (N·m)", _COLOR_Q)
        tau_max = float(v.torque_limits_nm[j])
        kind = "saturation" if v.saturated else "limit, not enforced"
        _limit_line(stream, f"{tbase}/limit_lo", f"{name} −τmax {kind} (N·m)", -tau_max, t_span)
        _limit_line(stream, f"{tbase}/limit_hi", f"{name} +τmax {kind} (N·m)", tau_max, t_span)

        _scalars(stream, f"errors/{part}", v.t_s, np.ascontiguousarray(error[:, j]))
        _line_style(stream, f"errors/{part}", f"{name} error target−q (rad)", _joint_color(j))


def _arm_labels(names: list[str], n_points: int) -> list[str] | None:
    if n_points == len(names) + 2:
        return ["base", *names, "tip"]
    if n_points == len(names) + 1:
        return [*names, "tip"]
    return None


def _log_arm(stream: rr.RecordingStream, v: _Validated) -> None:
    n_steps, n_points, _ = v.arm_points_m.shape
    stream.log("arm", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, strict=True)
    stream.log(
        "arm",
        rr.LineStrips3D.from_fields(radii=[_ARM_LINK_RADIUS_M], colors=[(170, 170, 180)]),
        static=True,
        strict=True,
    )
    _columns(stream, "arm", v.t_s, rr.LineStrips3D.columns(strips=v.arm_points_m))
    colors = [(255, 160, 40)] * n_points
    colors[0] = (90, 90, 90)
    colors[-1] = (44, 160, 44)
    labels = _arm_labels(v.names, n_points)
    stream.log(
        "arm/joints",
        rr.Points3D.from_fields(radii=[_ARM_JOINT_RADIUS_M], colors=colors, labels=labels),
        static=True,
        strict=True,
    )
    _columns(
        stream,
        "arm/joints",
        v.t_s,
        rr.Points3D.columns(positions=v.arm_points_m.reshape(-1, 3)).partition(
            np.full(n_steps, n_points)
        ),
    )


@dataclass(frozen=True)
class _PredictionFrame:
    """Maps (horizon s, angle rad) to the 2D plot used for the governor prediction.

    Plot coordinates: ``x = (horizon - h_lo) * sx`` with ``horizon = t_pred - t_update``
    (s), and ``y = -angle`` (rad), so that a larger angle is drawn higher in rerun's
    y-down 2D view. ``sx`` stretches the horizon to ``_PREDICTION_ASPECT`` times
    the angle range so the plot is readable whatever the horizon length.
    """

    h_lo: float
    h_hi: float
    a_lo: float
    a_hi: float
    sx: float

    @classmethod
    def from_data(cls, v: _Validated, gov: _Governor) -> _PredictionFrame:
        horizon = gov.predicted_t_s - gov.t_s[:, None]
        h_lo = min(0.0, float(horizon.min()))
        h_hi = max(float(horizon.max()), h_lo + 1e-6)
        finite_limits = v.joint_limits_rad[np.isfinite(v.joint_limits_rad)]
        angles = np.concatenate(
            [finite_limits, gov.predicted_q_rad.ravel(), gov.reference_rad.ravel(), [0.0]]
        )
        a_lo, a_hi = float(angles.min()), float(angles.max())
        pad = 0.05 * max(a_hi - a_lo, 1e-3)
        a_lo, a_hi = a_lo - pad, a_hi + pad
        sx = _PREDICTION_ASPECT * (a_hi - a_lo) / (h_hi - h_lo)
        return cls(h_lo=h_lo, h_hi=h_hi, a_lo=a_lo, a_hi=a_hi, sx=sx)

    def x(self, horizon_s: npt.ArrayLike) -> FloatArray:
        return (np.asarray(horizon_s, dtype=np.float64) - self.h_lo) * self.sx

    @staticmethod
    def y(angle_rad: npt.ArrayLike) -> FloatArray:
        return -np.asarray(angle_rad, dtype=np.float64)

    @property
    def x_range(self) -> tuple[float, float]:
        width = (self.h_hi - self.h_lo) * self.sx
        return (-0.12 * width, 1.12 * width)

    @property
    def y_range(self) -> tuple[float, float]:
        pad = 0.08 * (self.a_hi - self.a_lo)
        return (-self.a_hi - pad, -self.a_lo + pad)


def _dashed(x0: float, x1: float, y: float, n_dashes: int = 40) -> list[FloatArray]:
    edges = np.linspace(x0, x1, 2 * n_dashes + 1)
    return [np.array([[edges[2 * i], y], [edges[2 * i + 1], y]]) for i in range(n_dashes)]


def _log_prediction_frame(
    stream: rr.RecordingStream, v: _Validated, frame: _PredictionFrame
) -> None:
    """Static axes, ticks and dashed joint-limit lines of the 2D prediction plot."""
    x0, x1 = float(frame.x(frame.h_lo)), float(frame.x(frame.h_hi))
    y_axis = 0.0 if frame.a_lo <= 0.0 <= frame.a_hi else frame.a_lo
    x_now = float(frame.x(0.0))
    stream.log(
        "governor/prediction/frame/axes",
        rr.LineStrips2D(
            [
                [[x0, frame.y(y_axis)], [x1, frame.y(y_axis)]],
                [[x_now, frame.y(frame.a_lo)], [x_now, frame.y(frame.a_hi)]],
            ],
            colors=[_COLOR_AXES],
            radii=rr.Radius.ui_points(1.0),
            labels=[f"{y_axis:.2f} rad", "update time (horizon 0 s)"],
            show_labels=False,
        ),
        static=True,
        strict=True,
    )
    h_ticks = np.linspace(frame.h_lo, frame.h_hi, 5)
    a_ticks = np.linspace(frame.a_lo, frame.a_hi, 5)
    tick_pos = [[float(frame.x(h)), float(frame.y(y_axis))] for h in h_ticks]
    tick_pos += [[x0, float(frame.y(a))] for a in a_ticks]
    tick_labels = [f"{h:+.3g} s" for h in h_ticks] + [f"{a:.2f} rad" for a in a_ticks]
    stream.log(
        "governor/prediction/frame/ticks",
        rr.Points2D(
            tick_pos,
            radii=rr.Radius.ui_points(2.5),
            colors=[_COLOR_AXES],
            labels=tick_labels,
            show_labels=True,
        ),
        static=True,
        strict=True,
    )
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        strips: list[FloatArray] = []
        label_pos: list[list[float]] = []
        label_txt: list[str] = []
        for side, value in (("lo", v.joint_limits_rad[j, 0]), ("hi", v.joint_limits_rad[j, 1])):
            if np.isfinite(value):
                strips += _dashed(x0, x1, float(frame.y(value)))
                label_pos.append([x1, float(frame.y(value))])
                label_txt.append(f"{name} limit {side} {value:.2f} rad")
        if not strips:
            continue
        stream.log(
            f"governor/prediction/frame/limits/{part}",
            rr.LineStrips2D(strips, colors=[_joint_color(j)], radii=rr.Radius.ui_points(1.0)),
            static=True,
            strict=True,
        )
        stream.log(
            f"governor/prediction/frame/limits/{part}/labels",
            rr.Points2D(
                label_pos,
                radii=rr.Radius.ui_points(2.0),
                colors=[_joint_color(j)],
                labels=label_txt,
                show_labels=True,
            ),
            static=True,
            strict=True,
        )


def _log_governor(stream: rr.RecordingStream, v: _Validated, gov: _Governor) -> None:
    k = gov.t_s.shape[0]
    if k > 0:
        for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
            path = f"governor/{part}/reference"
            _scalars(stream, path, gov.t_s, np.ascontiguousarray(gov.reference_rad[:, j]))
            stream.log(
                path,
                rr.SeriesPoints(
                    colors=[_COLOR_GOV_REF],
                    names=[f"{name} governor reference (rad)"],
                    markers=["circle"],
                    marker_sizes=[2.5],
                ),
                static=True,
                strict=True,
            )

        path = "governor/active_constraints"
        _scalars(stream, path, gov.t_s, gov.active_constraints.astype(np.float64))
        stream.log(
            path,
            rr.SeriesLines(
                colors=[_COLOR_GOV_REF],
                names=["active constraints (count)"],
                widths=[_LINE_WIDTH_PX],
                interpolation_mode=rr.components.InterpolationMode.StepAfter,
            ),
            static=True,
            strict=True,
        )

        frame = _PredictionFrame.from_data(v, gov)
        _log_prediction_frame(stream, v, frame)
        horizon = gov.predicted_t_s - gov.t_s[:, None]  # (K, Np), s
        x = frame.x(horizon)
        in_run = gov.predicted_t_s <= v.t_s[-1]
        for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
            predicted = np.stack([x, frame.y(gov.predicted_q_rad[:, :, j])], axis=-1)
            _send_strips(
                stream,
                f"governor/prediction/{part}",
                gov.t_s,
                predicted,
                color=_joint_color(j),
                radius=_STRIP_RADIUS_UI,
                label=f"{name} predicted q",
            )
            # What the plant actually did over the same horizon (hindsight), for
            # judging the prediction; samples beyond the end of the run are dropped.
            actual_q = np.interp(gov.predicted_t_s, v.t_s, v.q_rad[:, j])
            actual = [
                np.stack([x[i, in_run[i]], frame.y(actual_q[i, in_run[i]])], axis=-1)
                for i in range(k)
            ]
            _send_strips(
                stream,
                f"governor/prediction/{part}/actual",
                gov.t_s,
                actual,
                color=(*_joint_color(j), 110),
                radius=1.0,
                label=f"{name} actual q",
            )

    e = gov.fallback_t_s.shape[0]
    if e > 0:
        kinds = sorted(set(gov.fallback_kind))
        color_of = {
            kind: _FALLBACK_PALETTE[i % len(_FALLBACK_PALETTE)] for i, kind in enumerate(kinds)
        }
        _columns(
            stream,
            "governor/fallbacks",
            gov.fallback_t_s,
            rr.TextLog.columns(
                text=[
                    f"governor fallback '{kind}' at t = {t:.4f} s"
                    for t, kind in zip(gov.fallback_t_s, gov.fallback_kind, strict=True)
                ],
                level=[rr.TextLogLevel.WARN] * e,
                color=[color_of[kind] for kind in gov.fallback_kind],
            ),
        )
        # Scatter markers in the active-constraints plot, at the active-constraint
        # count of the latest update (0 before the first one).
        if k > 0:
            idx = np.searchsorted(gov.t_s, gov.fallback_t_s, side="right") - 1
            level = np.where(idx >= 0, gov.active_constraints[np.clip(idx, 0, None)], 0)
        else:
            level = np.zeros(e, dtype=np.int64)
        kind_arr = np.array(gov.fallback_kind, dtype=object)
        for kind in kinds:
            mask = kind_arr == kind
            path = f"governor/fallback_marker/{rr.escape_entity_path_part(kind)}"
            _scalars(stream, path, gov.fallback_t_s[mask], level[mask].astype(np.float64))
            stream.log(
                path,
                rr.SeriesPoints(
                    colors=[color_of[kind]],
                    names=[f"fallback: {kind}"],
                    markers=["cross"],
                    marker_sizes=[5.0],
                ),
                static=True,
                strict=True,
            )


def _scenario_markdown(v: _Validated) -> str:
    duration = float(v.t_s[-1] - v.t_s[0])
    lines = [
        f"# {v.scenario or '(unnamed scenario)'}",
        "",
        f"- physics steps: {v.t_s.shape[0]} over {duration:.3f} s",
        f"- torque saturation in the plant: {'yes' if v.saturated else 'no'}",
        "",
        "| joint | q lo (rad) | q hi (rad) | τmax (N·m) |",
        "|---|---|---|---|",
    ]
    for j, name in enumerate(v.names):
        lo, hi = v.joint_limits_rad[j]
        lines.append(f"| {name} | {lo:.3f} | {hi:.3f} | {v.torque_limits_nm[j]:.3f} |")
    gov = v.governor
    if gov is None:
        lines += ["", "No reference governor in this run."]
    else:
        counts = {kind: gov.fallback_kind.count(kind) for kind in sorted(set(gov.fallback_kind))}
        fallbacks = ", ".join(f"{kind}: {c}" for kind, c in counts.items()) or "none"
        lines += [
            "",
            f"- governor updates: {gov.t_s.shape[0]}, "
            f"{gov.predicted_t_s.shape[1]} predicted samples each",
            f"- fallbacks: {fallbacks}",
            "",
            "Prediction plot: x = horizon after the update (tick labels in s, "
            "stretched to fit), y = joint angle (up = larger, tick labels in rad; "
            "raw plot coordinate is -q). Thin faded lines: what actually happened.",
        ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- #
# Blueprint
# --------------------------------------------------------------------------- #


def _build_blueprint(v: _Validated) -> rrb.Blueprint:
    """Default layout: time series on the left, 3D arm and governor on the right."""
    linked = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    legend = rrb.PlotLegend(corner=rrb.Corner2D.RightBottom)
    has_gov = v.governor is not None
    per_joint: list[rrb.View] = []
    for name, part in zip(v.names, v.parts, strict=True):
        contents = [f"+ /joints/{part}/**"]
        if has_gov:
            contents.append(f"+ /governor/{part}/reference")
        per_joint.append(
            rrb.TimeSeriesView(
                origin=f"/joints/{part}",
                contents=contents,
                name=f"{name}: angle q, reference, target, limits (rad)",
                axis_x=linked,
                plot_legend=legend,
            )
        )
        sat = "plant saturates at ±τmax" if v.saturated else "no saturation"
        per_joint.append(
            rrb.TimeSeriesView(
                origin=f"/torques/{part}",
                name=f"{name}: torque commanded vs applied (N·m), {sat}",
                axis_x=linked,
                plot_legend=legend,
            )
        )
    errors = rrb.TimeSeriesView(
        origin="/errors",
        name="tracking error target − q (rad)",
        axis_x=linked,
        plot_legend=legend,
    )
    left = rrb.Vertical(
        rrb.Grid(*per_joint, grid_columns=2),
        errors,
        row_shares=[float(len(v.names)), 1.0],
    )
    arm = rrb.Spatial3DView(origin="/arm", name="arm (m, Z up)")
    info = rrb.TextDocumentView(origin="/scenario", name="scenario")
    right_parts: list[rrb.Container | rrb.View] = [rrb.Tabs(arm, info, active_tab=0)]
    shares = [3.0]
    if v.governor is not None:
        gov = v.governor
        frame = None if gov.t_s.shape[0] == 0 else _PredictionFrame.from_data(v, gov)
        bounds = (
            None
            if frame is None
            else rrb.VisualBounds2D(x_range=frame.x_range, y_range=frame.y_range)
        )
        right_parts.append(
            rrb.Spatial2DView(
                origin="/governor/prediction",
                name="governor prediction at the current update (x: horizon s, y: q rad)",
                visual_bounds=bounds,
            )
        )
        right_parts.append(
            rrb.Horizontal(
                rrb.TimeSeriesView(
                    origin="/governor",
                    contents=["+ /governor/active_constraints", "+ /governor/fallback_marker/**"],
                    name="active constraints & fallbacks",
                    axis_x=linked,
                    plot_legend=legend,
                ),
                rrb.TextLogView(origin="/governor/fallbacks", name="governor fallbacks"),
            )
        )
        shares += [2.5, 1.5]
    right = rrb.Vertical(*right_parts, row_shares=shares)
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3.0, 2.0]),
        collapse_panels=False,
    )


# --------------------------------------------------------------------------- #
# Public entry point
# --------------------------------------------------------------------------- #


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
    paths. The governor prediction is shown in a 2D view: at every governor
    update the predicted angle of each joint is a line strip over the horizon
    (x: time after the update, y: angle, larger drawn higher), next to the
    angle actually realised over the same horizon, so scrubbing the timeline
    shows the prediction made at the latest update.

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
    v = _validate(data)
    blueprint = _build_blueprint(v)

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
        stream.send_blueprint(blueprint, make_active=True, make_default=True)
        stream.log(
            "scenario",
            rr.TextDocument(_scenario_markdown(v), media_type=rr.MediaType.MARKDOWN),
            static=True,
            strict=True,
        )
        _log_joint_series(stream, v)
        _log_arm(stream, v)
        if v.governor is not None:
            _log_governor(stream, v, v.governor)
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
