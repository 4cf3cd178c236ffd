"""Where the time plots of a recording open: the time window of the transient, each plot's
value range from its data, and the corner of its legend.

Rerun 0.41 takes a plot's own visible time range only when its time axis is not linked
to the global one (a linked axis shows the shared global range and ignores its own), so
the plots that open on the transient have unlinked time axes: each zooms on its own.

Pure functions of the data (no rerun); imports no other module of the package.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Series = tuple[FloatArray, FloatArray]  # (times s, values), one value per time

SETTLE_FRACTION = 0.02
"""A series has settled once it stays within this fraction of its span of its final value."""

WINDOW_FACTOR = 1.5
"""The transient window is this many times the time the last series settles."""

NEAR_SHARE = 0.5
"""A limit line is kept in a plot's range when within this share of the data's span of it."""

PAD_SHARE = 0.06
"""Room above and below the data, as a share of the range."""

LEGEND_WIDTH_PX = 190.0
"""Width of a legend (an entry of about 20 characters), ui points."""

LEGEND_ROW_PX = 23.0
"""Height of one legend entry, ui points (plus LEGEND_PAD_PX for the legend's frame)."""

LEGEND_PAD_PX = 12.0

CORNERS = ("LeftTop", "RightTop", "LeftBottom", "RightBottom")
"""Rerun's Corner2D names, in the order ties are broken."""

_SAMPLES = 400  # resampled points per series when counting what a legend covers


def round_up(x: float) -> float:
    """The smallest multiple of the leading power of ten of ``x`` (> 0) not below it:
    0.53 -> 0.6, 2.3 -> 3, 0.05 -> 0.05."""
    step = 10.0 ** np.floor(np.log10(x))
    return float(np.ceil(x / step - 1e-9) * step)


def settle_time_s(t_s: FloatArray, values: FloatArray) -> float | None:
    """The first time after which every column of ``values`` (T,) or (T, c) stays within
    SETTLE_FRACTION of its span of its final value; None when none of them moves."""
    v = np.asarray(values, dtype=np.float64).reshape(t_s.shape[0], -1)
    span = v.max(axis=0) - v.min(axis=0)
    moving = span > 0
    if not moving.any():
        return None
    off = np.abs(v[:, moving] - v[-1, moving]) > SETTLE_FRACTION * span[moving]
    rows = np.flatnonzero(off.any(axis=1))
    return float(t_s[min(rows[-1] + 1, t_s.shape[0] - 1)]) if rows.size else float(t_s[0])


def transient_window_s(t_s: FloatArray, series: Sequence[FloatArray]) -> tuple[float, float]:
    """The time window the per-joint plots open on: from the run's start to WINDOW_FACTOR
    times the time the last of ``series`` (each (T,) or (T, c), on ``t_s``) settles,
    rounded up (:func:`round_up`), at most the whole run; the whole run when nothing
    moves or nothing settles before the end."""
    t0, t1 = float(t_s[0]), float(t_s[-1])
    if t1 <= t0:
        return t0, t1
    settles = [s for s in (settle_time_s(t_s, v) for v in series) if s is not None]
    if not settles:
        return t0, t1
    length = WINDOW_FACTOR * (max(settles) - t0)
    shortest = 10.0 * float(np.median(np.diff(t_s)))
    end = t0 + round_up(max(length, shortest))
    return (t0, t1) if end >= t1 else (t0, end)


def value_range(
    values: Sequence[FloatArray], near: Sequence[float] = (), min_span: float = 1e-3
) -> tuple[float, float]:
    """[lo, hi] of a plot: every finite value of ``values``, and each finite value of
    ``near`` (limit lines) within NEAR_SHARE of the data's span of them (a far limit
    would squash the curves), padded by PAD_SHARE; at least ``min_span`` wide."""
    data = np.concatenate([np.ravel(np.asarray(v, dtype=np.float64)) for v in values])
    data = data[np.isfinite(data)]
    if not data.size:
        return -0.5 * min_span, 0.5 * min_span
    lo, hi = float(data.min()), float(data.max())
    reach = NEAR_SHARE * max(hi - lo, min_span)
    for value in near:
        if np.isfinite(value) and lo - reach <= value <= hi + reach:
            lo, hi = min(lo, float(value)), max(hi, float(value))
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * min_span, mid + 0.5 * min_span
    pad = PAD_SHARE * (hi - lo)
    return labelled(lo - pad, hi + pad)


def labelled(lo: float, hi: float) -> tuple[float, float]:
    """[lo, hi], or, when it holds only one multiple of the largest power of ten below
    its span, widened on the nearer side to the next one: rerun's plots put their
    labelled ticks at powers of ten, and a range of -90 to 90 (in a small plot) labels
    only its 0."""
    for _ in range(3):  # a widened span may reach the next power of ten
        step = 10.0 ** np.floor(np.log10(hi - lo))
        first, last = np.ceil(lo / step - 1e-9), np.floor(hi / step + 1e-9)
        if last - first >= 1:
            break
        below, above = (first - 1) * step, (first + 1) * step  # the ticks around the one
        if lo - below <= above - hi:
            lo = float(below)
        else:
            hi = float(above)
    return lo, hi


def _covered(
    series: Sequence[Series], window: tuple[float, float], y_range: tuple[float, float]
) -> FloatArray:
    """(N, 2) points of every series in plot coordinates [0, 1]^2 (x right, y up),
    resampled evenly over ``window``; points outside the plot are dropped."""
    t0, t1 = window
    lo, hi = y_range
    grid = np.linspace(t0, t1, _SAMPLES)
    points = []
    for t, v in series:
        t, v = np.asarray(t, dtype=np.float64), np.asarray(v, dtype=np.float64)
        ok = np.isfinite(v)
        if not ok.any():
            continue
        t, v = t[ok], v[ok]
        inside = (grid >= t[0]) & (grid <= t[-1])
        y = np.interp(grid[inside], t, v)
        points.append(np.stack([(grid[inside] - t0) / (t1 - t0), (y - lo) / (hi - lo)], axis=1))
    if not points:
        return np.zeros((0, 2))
    xy = np.concatenate(points)
    return xy[np.all((xy >= 0.0) & (xy <= 1.0), axis=1)]


def legend_place(
    data: Sequence[Series],
    lines: Sequence[float],
    window: tuple[float, float],
    y_range: tuple[float, float],
    entries: int,
    plot_px: tuple[float, float],
) -> tuple[str, tuple[float, float]]:
    """The legend's corner and the plot's value range.

    The corner is the one whose legend (``entries`` rows; the plot ``plot_px`` (width,
    height) ui points) covers the fewest points of the ``data`` series (time, value) over
    ``window``, then of the horizontal ``lines`` (limits: a line the legend covers in
    part still shows beside it). When even that corner covers data, ``y_range`` is
    stretched on the legend's side so that the legend sits above (or below) all of it.
    """
    width = min(0.9, LEGEND_WIDTH_PX / plot_px[0])
    height = min(0.8, (LEGEND_PAD_PX + LEGEND_ROW_PX * entries) / plot_px[1])
    t_span = np.asarray(window, dtype=np.float64)
    on_data = _covered(data, window, y_range)
    on_lines = _covered([(t_span, np.full(2, y)) for y in lines], window, y_range)
    counts = []
    for corner in CORNERS:
        count = []
        for xy in (on_data, on_lines):
            in_x = xy[:, 0] <= width if corner.startswith("Left") else xy[:, 0] >= 1.0 - width
            in_y = xy[:, 1] >= 1.0 - height if corner.endswith("Top") else xy[:, 1] <= height
            count.append(int(np.sum(in_x & in_y)))
        counts.append(tuple(count))
    best = min(range(len(CORNERS)), key=lambda i: counts[i])
    corner = CORNERS[best]
    if counts[best][0] == 0:
        return corner, y_range
    lo, hi = y_range
    span = (hi - lo) / (1.0 - height)
    return corner, ((lo, lo + span) if corner.endswith("Top") else (hi - span, hi))
