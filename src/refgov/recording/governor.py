"""The governor's part of a recording: its reference samples, the prediction made at each
update (one 2D plot per joint), the active constraints and the fallback events (MPC-NSL's
entities here too, the robust governor's in :mod:`refgov.recording.robust`).

Prediction plots. Rerun has no time-series view of a curve that changes at every update,
so each joint's prediction is a 2D line strip per update (scrub the timeline to see the
prediction made at the latest update), drawn in a frame of its own: x = horizon after
the update (s), stretched to :data:`~refgov.recording.style.PREDICTION_ASPECT` times the
angle span; y = -q (rad), so that a larger angle is drawn higher in rerun's y-down 2D
view. Each frame has a left and a bottom axis with round ticks whose labels sit outside
the axes, and the joint's limits (lower red, upper light red) when they are in view.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from refgov.recording.frames import PredictionFrame, frames
from refgov.recording.robust import log_robust
from refgov.recording.style import (
    COLOR_AXES,
    COLOR_GOV_REF,
    COLOR_LIMIT_HI,
    COLOR_LIMIT_LO,
    FALLBACK_PALETTE,
    LINE_WIDTH_PX,
    STRIP_RADIUS_UI,
    joint_color,
    nice_ticks,
    send_columns,
    send_scalars,
    send_strips,
    tick_label,
)
from refgov.recording.validation import FloatArray, Validated, ValidatedGovernor, ValidatedNsl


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
    stream: rr.RecordingStream, v: Validated, frame_list: list[PredictionFrame]
) -> None:
    """Static axes, ticks, captions and dashed joint limits of each joint's plot, under
    ``governor/prediction/frame/<joint>/``."""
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


def log_governor(stream: rr.RecordingStream, v: Validated, gov: ValidatedGovernor) -> None:
    """The governor's entities (see :mod:`refgov.recording`)."""
    k = gov.t_s.shape[0]
    if k > 0:
        for j, part in enumerate(v.parts):
            path = f"governor/{part}/reference"
            send_scalars(stream, path, gov.t_s, np.ascontiguousarray(gov.reference_rad[:, j]))
            stream.log(
                path,
                rr.SeriesPoints(
                    colors=[COLOR_GOV_REF],
                    names=["governor reference"],
                    markers=["circle"],
                    marker_sizes=[2.5],
                ),
                static=True,
                strict=True,
            )
        path = "governor/active_constraints"
        send_scalars(stream, path, gov.t_s, gov.active_constraints.astype(np.float64))
        stream.log(
            path,
            rr.SeriesLines(
                colors=[COLOR_GOV_REF],
                names=["active constraints"],
                widths=[LINE_WIDTH_PX],
                interpolation_mode=rr.components.InterpolationMode.StepAfter,
            ),
            static=True,
            strict=True,
        )
        frame_list = frames(v, gov)
        log_prediction_frames(stream, v, frame_list)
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
            # What the plant actually did over the same horizon (hindsight), for
            # judging the prediction; samples beyond the end of the run are dropped.
            actual_q = np.interp(gov.predicted_t_s, v.t_s, v.q_rad[:, j])
            actual = [
                np.stack([x[i, in_run[i]], frame.y(actual_q[i, in_run[i]])], axis=-1)
                for i in range(k)
            ]
            send_strips(
                stream,
                f"governor/prediction/{part}/actual",
                gov.t_s,
                actual,
                color=(*joint_color(j), 110),
                radius=1.0,
                label=f"{name} actual q",
            )
        if gov.nsl is not None:
            _log_nsl(stream, v, gov, gov.nsl, frame_list)
        if gov.robust is not None:
            log_robust(stream, v, gov, gov.robust, frame_list)
    _log_fallbacks(stream, gov)


def _log_nsl(
    stream: rr.RecordingStream,
    v: Validated,
    gov: ValidatedGovernor,
    nsl: ValidatedNsl,
    frame_list: list[PredictionFrame],
) -> None:
    """MPC-NSL's own entities: per joint, how far the single-point linearisation and
    the per-segment linearisations were from the nonlinear free response (N m); per
    update, the relinearisation points (markers on the prediction plots) and whether
    the applied sample was simulated."""
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        for key, values, label, width in (
            ("point_gap", nsl.point_gap_nm, "single point off by", LINE_WIDTH_PX),
            ("correction", nsl.correction_nm, "linearised off by", 1.0),
        ):
            path = f"governor/nsl/{part}/{key}"
            send_scalars(stream, path, gov.t_s, np.ascontiguousarray(values[:, j]))
            stream.log(
                path,
                rr.SeriesLines(
                    colors=[joint_color(j) if key == "point_gap" else COLOR_GOV_REF],
                    names=[f"{name}: {label}"],
                    widths=[width],
                    interpolation_mode=rr.components.InterpolationMode.StepAfter,
                ),
                static=True,
                strict=True,
            )
        frame = frame_list[j]
        horizon = gov.predicted_t_s - gov.t_s[:, None]
        points = [
            np.stack(
                [
                    frame.x(horizon[i, nsl.relinearized[i]]),
                    frame.y(gov.predicted_q_rad[i, nsl.relinearized[i], j]),
                ],
                axis=-1,
            )
            for i in range(gov.t_s.shape[0])
        ]
        path = f"governor/prediction/{part}/relinearized"
        stream.log(
            path,
            rr.Points2D.from_fields(
                colors=[COLOR_AXES], radii=rr.Radius.ui_points(3.0), labels=["relinearised"]
            ),
            static=True,
            strict=True,
        )
        counts = [len(p) for p in points]
        flat = np.concatenate(points) if sum(counts) else np.zeros((0, 2))
        send_columns(stream, path, gov.t_s, rr.Points2D.columns(positions=flat).partition(counts))
    for key, values, label in (
        ("segments", 1.0 + nsl.relinearized.sum(axis=1), "torque linearisations"),
        ("simulated", nsl.simulated.astype(np.float64), "applied sample simulated (1)"),
    ):
        path = f"governor/nsl/{key}"
        send_scalars(stream, path, gov.t_s, np.ascontiguousarray(values, dtype=np.float64))
        stream.log(
            path,
            rr.SeriesPoints(
                colors=[COLOR_AXES], names=[label], markers=["circle"], marker_sizes=[2.0]
            ),
            static=True,
            strict=True,
        )


def fallback_summary(gov: ValidatedGovernor) -> str:
    """One line: how many fallbacks of which kind, or that there were none."""
    k, e = gov.t_s.shape[0], gov.fallback_t_s.shape[0]
    if e == 0:
        return (
            f"no fallback in this run: each of the {k} governor updates applied a plan "
            "it solved for (closed form or QP)"
        )
    counts = {kind: gov.fallback_kind.count(kind) for kind in sorted(set(gov.fallback_kind))}
    listed = ", ".join(f"{kind}: {c}" for kind, c in counts.items())
    plural = "s" if e > 1 else ""
    return f"{e} fallback{plural} in {k} governor updates ({listed}), each logged at its time"


def _log_fallbacks(stream: rr.RecordingStream, gov: ValidatedGovernor) -> None:
    # a static summary, so the text log is never empty without a word of why
    stream.log(
        "governor/fallbacks/summary",
        rr.TextLog(fallback_summary(gov), level=rr.TextLogLevel.INFO),
        static=True,
        strict=True,
    )
    e = gov.fallback_t_s.shape[0]
    if e == 0:
        return
    k = gov.t_s.shape[0]
    kinds = sorted(set(gov.fallback_kind))
    color_of = {kind: FALLBACK_PALETTE[i % len(FALLBACK_PALETTE)] for i, kind in enumerate(kinds)}
    send_columns(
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
    # Scatter markers in the active-constraints plot, at the active-constraint count of
    # the latest update (0 before the first one).
    if k > 0:
        idx = np.searchsorted(gov.t_s, gov.fallback_t_s, side="right") - 1
        level = np.where(idx >= 0, gov.active_constraints[np.clip(idx, 0, None)], 0)
    else:
        level = np.zeros(e, dtype=np.int64)
    kind_arr = np.array(gov.fallback_kind, dtype=object)
    for kind in kinds:
        mask = kind_arr == kind
        path = f"governor/fallback_marker/{rr.escape_entity_path_part(kind)}"
        send_scalars(stream, path, gov.fallback_t_s[mask], level[mask].astype(np.float64))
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
