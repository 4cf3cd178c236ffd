"""The governor's part of a recording: its reference samples, the active constraints (by
joint, kind and side when the trace has them), MPC-NSL's entities and the fallback
events; the prediction plots are :mod:`refgov.recording.prediction`'s, the robust
governor's entities :mod:`refgov.recording.robust`'s.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from refgov.recording.data import ACTIVE_KINDS, ACTIVE_SIDES
from refgov.recording.frames import PredictionFrame, frames
from refgov.recording.prediction import log_prediction_frames, log_predictions
from refgov.recording.robust import log_robust
from refgov.recording.style import (
    COLOR_AXES,
    COLOR_GOV_REF,
    COLOR_TOTAL,
    FALLBACK_PALETTE,
    LINE_WIDTH_PX,
    joint_color,
    send_columns,
    send_scalars,
)
from refgov.recording.validation import Validated, ValidatedGovernor, ValidatedNsl

_STEP = rr.components.InterpolationMode.StepAfter

#: Line width of a per-row active count, by kind of row (ui points): torque rows wide.
ACTIVE_WIDTHS = {"angle": 1.25, "torque": 2.5, "increment": 0.75}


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
        _log_active(stream, v, gov)
        frame_list = frames(v, gov)
        log_prediction_frames(stream, v, gov, frame_list)
        log_predictions(stream, v, gov, frame_list)
        if gov.nsl is not None:
            _log_nsl(stream, v, gov, gov.nsl, frame_list)
        if gov.robust is not None:
            log_robust(stream, v, gov, gov.robust, frame_list)
    _log_fallbacks(stream, v, gov)


def active_series(v: Validated, gov: ValidatedGovernor) -> list[tuple[int, str, str]]:
    """The (joint, kind, side) whose rows were active at some update (none without
    ``active_rows``), in joint, kind, side order."""
    rows = gov.active_rows
    if rows is None:
        return []
    return [
        (j, kind, side)
        for j in range(len(v.names))
        for ki, kind in enumerate(ACTIVE_KINDS)
        for si, side in enumerate(ACTIVE_SIDES)
        if rows[:, j, ki, si].any()
    ]


def _log_active(stream: rr.RecordingStream, v: Validated, gov: ValidatedGovernor) -> None:
    """``governor/active_constraints``: the count of every active row per update; with
    ``active_rows``, ``governor/active_constraints/<joint>/<kind>_<side>`` the count of
    that joint's rows of that kind and side, for those ever active."""
    path = "governor/active_constraints"
    send_scalars(stream, path, gov.t_s, gov.active_constraints.astype(np.float64))
    stream.log(
        path,
        rr.SeriesLines(
            colors=[COLOR_TOTAL],
            names=["all active rows"],
            widths=[LINE_WIDTH_PX],
            interpolation_mode=_STEP,
        ),
        static=True,
        strict=True,
    )
    rows = gov.active_rows
    if rows is None:
        return
    for j, kind, side in active_series(v, gov):
        counts = rows[:, j, ACTIVE_KINDS.index(kind), ACTIVE_SIDES.index(side)]
        leaf = f"{path}/{v.parts[j]}/{kind}_{side}"
        send_scalars(stream, leaf, gov.t_s, counts.astype(np.float64))
        stream.log(
            leaf,
            rr.SeriesLines(
                colors=[joint_color(j)],
                names=[f"{v.names[j]} {kind} {side}"],
                widths=[ACTIVE_WIDTHS[kind]],
                interpolation_mode=_STEP,
            ),
            static=True,
            strict=True,
        )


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
            ("point_gap", nsl.point_gap_nm, "single point", LINE_WIDTH_PX),
            ("correction", nsl.correction_nm, "linearised", 0.75),
        ):
            path = f"governor/nsl/{part}/{key}"
            send_scalars(stream, path, gov.t_s, np.ascontiguousarray(values[:, j]))
            stream.log(
                path,
                rr.SeriesLines(
                    colors=[joint_color(j)],
                    names=[f"{name}: {label}"],
                    widths=[width],
                    interpolation_mode=_STEP,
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
                colors=[COLOR_AXES],
                radii=rr.Radius.ui_points(3.0),
                labels=["relinearised"],
                show_labels=False,  # the plot's key says what the dots are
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


def _log_fallbacks(stream: rr.RecordingStream, v: Validated, gov: ValidatedGovernor) -> None:
    # the summary at the run's first time: rerun's time-based log view leaves static rows
    # out, and a log without a row would not say that there was no fallback
    send_columns(
        stream,
        "governor/fallbacks/summary",
        v.t_s[:1],
        rr.TextLog.columns(text=[fallback_summary(gov)], level=[rr.TextLogLevel.INFO]),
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
