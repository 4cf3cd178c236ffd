"""The governor's prediction plots: one 2D plot per joint of the prediction made at each
update, beside what actually happened.

Rerun has no time-series view of a curve that changes at every update, so each joint's
prediction is a 2D line strip per update (scrub the timeline to see the prediction made
at the latest update), drawn in a frame of its own: x = horizon after the update (s),
stretched to :data:`~refgov.recording.style.PREDICTION_ASPECT` times the angle span;
y = -q (rad), so that a larger angle is drawn higher in rerun's y-down 2D view. Each
frame has a left and a bottom axis with round ticks whose labels sit outside the axes,
the joint's limits (lower red, upper light red) when they are in view, and a key above
the plot: the prediction in the joint's colour, what happened in light gray (and the
robust set's bounds in brown, MPC-NSL's relinearisation points as gray dots).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from refgov.recording.frames import KEY_ROW, PredictionFrame, key_entries
from refgov.recording.style import (
    ACTUAL_RADIUS_UI,
    COLOR_ACTUAL,
    COLOR_AXES,
    COLOR_LIMIT_HI,
    COLOR_LIMIT_LO,
    STRIP_RADIUS_UI,
    joint_color,
    nice_ticks,
    send_strips,
    tick_label,
)
from refgov.recording.validation import FloatArray, Validated, ValidatedGovernor


def _dashed(x0: float, x1: float, y: float, n_dashes: int = 40) -> list[FloatArray]:
    edges = np.linspace(x0, x1, 2 * n_dashes + 1)
    return [np.array([[edges[2 * i], y], [edges[2 * i + 1], y]]) for i in range(n_dashes)]


def _labels(
    stream: rr.RecordingStream, path: str, pos: list[list[float]], text: list[str], color
) -> None:
    """Text at points (rerun draws a point's label centred just below it)."""
    stream.log(
        path,
        rr.Points2D(
            pos, radii=rr.Radius.ui_points(0.5), colors=[color], labels=text, show_labels=True
        ),
        static=True,
        strict=True,
    )


def log_prediction_frames(
    stream: rr.RecordingStream,
    v: Validated,
    gov: ValidatedGovernor,
    frame_list: list[PredictionFrame],
) -> None:
    """Static axes, ticks, captions, dashed joint limits and the key of each joint's
    plot, under ``governor/prediction/frame/<joint>/``."""
    for j, (frame, part) in enumerate(zip(frame_list, v.parts, strict=True)):
        base = f"governor/prediction/frame/{part}"
        w, h = frame.width, frame.height
        x0, x1 = float(frame.x(frame.h_lo)), float(frame.x(frame.h_hi))
        bottom, top = float(frame.y(frame.a_lo)), float(frame.y(frame.a_hi))
        a_ticks = nice_ticks(frame.a_lo, frame.a_hi, most=5)
        h_ticks = nice_ticks(frame.h_lo, frame.h_hi, most=6)
        strips = [np.array([[x0, top], [x0, bottom], [x1, bottom]])]
        strips += [np.array([[x0 - 0.025 * w, -a], [x0, -a]]) for a in a_ticks]
        strips += [
            np.array([[float(frame.x(t)), bottom], [float(frame.x(t)), bottom + 0.04 * h]])
            for t in h_ticks
        ]
        stream.log(
            f"{base}/axes",
            rr.LineStrips2D(strips, colors=[COLOR_AXES], radii=rr.Radius.ui_points(1.0)),
            static=True,
            strict=True,
        )
        # angle labels left of the axis (centred on their point, so a full label width
        # away), time labels below the bottom axis, captions at the ends
        pos = [[x0 - 0.13 * w, -a - 0.05 * h] for a in a_ticks]
        text = [tick_label(a) for a in a_ticks]
        pos += [[float(frame.x(t)), bottom + 0.05 * h] for t in h_ticks]
        text += [tick_label(t) for t in h_ticks]
        pos += [[x0 - 0.13 * w, top - 0.16 * h], [0.5 * (x0 + x1), bottom + 0.17 * h]]
        text += ["q (rad)", "horizon after the update (s)"]
        _labels(stream, f"{base}/ticks", pos, text, COLOR_AXES)
        limit_strips: list[FloatArray] = []
        colors: list[tuple[int, int, int]] = []
        label_pos: list[list[float]] = []
        label_txt: list[str] = []
        for side, value, color in (
            ("lower", v.joint_limits_rad[j, 0], COLOR_LIMIT_LO),
            ("upper", v.joint_limits_rad[j, 1], COLOR_LIMIT_HI),
        ):
            if np.isfinite(value) and frame.a_lo <= value <= frame.a_hi:
                dashes = _dashed(x0, x1, float(frame.y(value)))
                limit_strips += dashes
                colors += [color] * len(dashes)
                label_pos.append([x1 - 0.12 * w, float(frame.y(value))])
                label_txt.append(f"{side} limit {tick_label(float(value))}")
        if limit_strips:
            stream.log(
                f"{base}/limits",
                rr.LineStrips2D(limit_strips, colors=colors, radii=rr.Radius.ui_points(1.0)),
                static=True,
                strict=True,
            )
            _labels(stream, f"{base}/limits/labels", label_pos, label_txt, COLOR_AXES)
        if frame.key_rows:
            _log_key(stream, f"{base}/key", frame, key_entries(gov, j))


def _log_key(
    stream: rr.RecordingStream,
    path: str,
    frame: PredictionFrame,
    entries: list[tuple[str, tuple[int, ...]]],
) -> None:
    """The key above the plot: each entry's text in its curve's colour, two a row."""
    w, h = frame.width, frame.height
    pos = [
        [(0.3 + 0.5 * (i % 2)) * w, frame.key_top + KEY_ROW * h * (i // 2)]
        for i in range(len(entries))
    ]
    stream.log(
        path,
        rr.Points2D(
            pos,
            radii=rr.Radius.ui_points(0.5),
            colors=[color[:3] for _, color in entries],
            labels=[text for text, _ in entries],
            show_labels=True,
        ),
        static=True,
        strict=True,
    )


def log_predictions(
    stream: rr.RecordingStream,
    v: Validated,
    gov: ValidatedGovernor,
    frame_list: list[PredictionFrame],
) -> None:
    """Per joint and update, the predicted angle over the horizon
    (``governor/prediction/<joint>``) and the angle actually realised over the same
    horizon (``governor/prediction/<joint>/actual``, hindsight, for judging the
    prediction; samples beyond the end of the run are dropped)."""
    k = gov.t_s.shape[0]
    horizon = gov.predicted_t_s - gov.t_s[:, None]  # (K, Np), s
    in_run = gov.predicted_t_s <= v.t_s[-1]
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        frame = frame_list[j]
        x = frame.x(horizon)
        predicted = np.stack([x, frame.y(gov.predicted_q_rad[:, :, j])], axis=-1)
        send_strips(
            stream,
            f"governor/prediction/{part}",
            gov.t_s,
            predicted,
            color=joint_color(j),
            radius=STRIP_RADIUS_UI,
            label=f"{name} predicted q",
        )
        actual_q = np.interp(gov.predicted_t_s, v.t_s, v.q_rad[:, j])
        actual = [
            np.stack([x[i, in_run[i]], frame.y(actual_q[i, in_run[i]])], axis=-1) for i in range(k)
        ]
        send_strips(
            stream,
            f"governor/prediction/{part}/actual",
            gov.t_s,
            actual,
            color=COLOR_ACTUAL,
            radius=ACTUAL_RADIUS_UI,
            label=f"{name} actual q",
        )
