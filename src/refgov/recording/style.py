"""Colours, widths and the small send helpers every view of a recording uses.

Imports no other module of the package.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

FloatArray = npt.NDArray[np.float64]
Rgb = tuple[int, int, int]
Rgba = tuple[int, int, int, int]

#: Name of the (duration, seconds) timeline every temporal datum is logged on.
TIMELINE = "time"

#: Most joints laid out as rows of plots, each with its legend and prediction key; more
#: go into grids of small plots with a key cell of text instead.
COMPACT_JOINTS = 3

# Colours of the series inside one per-joint plot (the same in every joint's plot).
COLOR_Q: Rgb = (31, 119, 180)  # blue: measured angle
COLOR_REF: Rgb = (255, 127, 14)  # orange: PD reference
COLOR_TARGET: Rgb = (160, 160, 160)  # gray: user target
COLOR_LIMIT_LO: Rgb = (214, 39, 40)  # red: lower joint / torque limit
COLOR_LIMIT_HI: Rgb = (255, 152, 150)  # light red: upper joint / torque limit
COLOR_GOV_REF: Rgb = (148, 103, 189)  # purple: governor reference samples
COLOR_TAU_CMD: Rgb = (255, 127, 14)  # orange, thin, on top: commanded torque
COLOR_TAU_APPLIED: Rgba = (31, 119, 180, 150)  # translucent blue, wide, below: applied
COLOR_AXES: Rgb = (150, 150, 150)
COLOR_SET: Rgb = (140, 86, 75)  # brown: the robust governor's uncertainty-set envelope
COLOR_SET_NOMINAL: Rgb = (44, 160, 44)  # green, thin: the nominal model inside the set
COLOR_ACTUAL: Rgb = (215, 215, 215)  # light gray, thin: what happened (prediction plots)
COLOR_TOTAL: Rgb = (150, 150, 150)  # gray: a total over joints (active rows)

# One colour per joint wherever joints share a plot (errors) or stand for a joint
# (prediction strips). No red (the limits are red).
JOINT_PALETTE: tuple[Rgb, ...] = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (255, 127, 14),
    (23, 190, 207),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
)
#: The names of JOINT_PALETTE's colours, for the keys.
JOINT_COLOR_NAMES = ("blue", "green", "purple", "orange", "cyan", "brown", "pink", "olive")

# One colour per fallback kind.
FALLBACK_PALETTE: tuple[Rgb, ...] = (
    (214, 39, 40),
    (255, 127, 14),
    (227, 119, 194),
    (140, 86, 75),
)

LINE_WIDTH_PX = 1.5  # ui points
LIMIT_WIDTH_PX = 1.0  # ui points
TAU_CMD_WIDTH_PX = 1.25  # ui points: thin, so the wide applied torque shows around it
TAU_APPLIED_WIDTH_PX = 4.5  # ui points
SET_NOMINAL_WIDTH_PX = 1.0  # ui points: the nominal's torque, thinner than the set's
ARM_LINK_RADIUS_M = 0.006
ARM_JOINT_RADIUS_M = 0.02
STRIP_RADIUS_UI = 1.5  # ui points (2D prediction plot)
ACTUAL_RADIUS_UI = 0.75  # ui points: what happened, thin over the prediction
PREDICTION_ASPECT = 2.0  # width / height of each 2D prediction plot


def joint_color(j: int) -> Rgb:
    return JOINT_PALETTE[j % len(JOINT_PALETTE)]


def time_column(t_s: FloatArray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=t_s)


def send_columns(stream: rr.RecordingStream, path: str, t_s: FloatArray, columns: Any) -> None:
    """Send ``columns`` (one row per time of ``t_s``) to ``path`` on the time line."""
    rr.send_columns(
        path, indexes=[time_column(t_s)], columns=columns, recording=stream, strict=True
    )


def send_scalars(
    stream: rr.RecordingStream, path: str, t_s: FloatArray, values: FloatArray
) -> None:
    """Send one scalar series ``values`` (same length as ``t_s``) as columns."""
    send_columns(stream, path, t_s, rr.Scalars.columns(scalars=values))


def send_strips(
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
    send_columns(stream, path, t_s, rr.LineStrips2D.columns(strips=strips))


def line_style(
    stream: rr.RecordingStream,
    path: str,
    name: str,
    color: tuple[int, ...],
    width: float = LINE_WIDTH_PX,
) -> None:
    stream.log(
        path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True, strict=True
    )


def limit_line(
    stream: rr.RecordingStream,
    path: str,
    name: str,
    value: float,
    t_span: FloatArray,
    color: Rgb,
) -> None:
    """A horizontal line at ``value``: two samples at the first and last step time."""
    if not np.isfinite(value):
        return
    send_scalars(stream, path, t_span, np.full(t_span.shape, value))
    line_style(stream, path, name, color, LIMIT_WIDTH_PX)


def nice_ticks(lo: float, hi: float, most: int = 6) -> FloatArray:
    """Round tick values inside [lo, hi]: a step of 1, 2, 2.5 or 5 times a power of ten,
    the smallest that gives at most ``most`` ticks (at least two when the span allows)."""
    span = max(hi - lo, 1e-9)
    magnitude = 10.0 ** np.floor(np.log10(span / most))
    for factor in (1.0, 2.0, 2.5, 5.0, 10.0, 20.0):
        step = factor * magnitude
        first = np.ceil(lo / step - 1e-9) * step
        ticks = np.arange(first, hi + 1e-9 * step, step)
        if ticks.size <= most:
            break
    ticks = np.round(ticks / step) * step  # exact multiples (no -0.0, no 0.30000000004)
    return ticks + 0.0


def tick_label(value: float) -> str:
    """A tick value without trailing zeros: 1.5, -2, 0.25."""
    return f"{value:.3f}".rstrip("0").rstrip(".") if value else "0"
