"""The views of a recording's default layout, one function each: a joint's angle and
torque plot, the tracking error, the prediction plots, the governor's status plots and
its fallback log (:mod:`refgov.recording.blueprint` arranges them).

The per-joint plots open on the transient window with unlinked time axes, each value
range from its data (a limit included when near it); the tracking error and the status
plots show the whole run on linked time axes, one unit per plot. A plot's legend, when
it has one, sits in the corner where it covers the least data
(:func:`~refgov.recording.ranges.legend_place`), for a plot of the size ``plot_px`` (ui
points) the layout gives it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from refgov.recording.data import ACTIVE_KINDS, ACTIVE_SIDES
from refgov.recording.frames import frames
from refgov.recording.governor import active_series
from refgov.recording.ranges import (
    LEGEND_PAD_PX,
    LEGEND_ROW_PX,
    Series,
    legend_place,
    value_range,
)
from refgov.recording.robust import torque_widening
from refgov.recording.style import TIMELINE, tick_label
from refgov.recording.validation import FloatArray, Validated, ValidatedGovernor

LEGEND_ENTRIES = 5
"""Most entries of a status plot's legend; a plot with more has none (the series' names
show on hover)."""

LEGEND_SHARE = 0.45
"""Most share of a plot's height a legend may take; a larger one is left out."""

Window = tuple[float, float]
Px = tuple[float, float]

_LINKED = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)


@dataclass(frozen=True)
class JointPlot:
    """A per-joint plot and the limits it leaves out of its range (for the keys)."""

    view: rrb.TimeSeriesView
    off_plot: list[str]


def time_axis(window: Window, whole: Window) -> rrb.TimeAxis:
    """Linked on the whole run; else unlinked, opening on ``window`` (rerun 0.41 shows a
    linked axis on the global range, whatever its own)."""
    if window == whole:
        return _LINKED
    boundary = rr.encodings.TimeRangeBoundary
    return rrb.TimeAxis(
        link=rrb.components.LinkAxis.Independent,
        view_range=rr.encodings.TimeRange(
            start=boundary.absolute(seconds=window[0]), end=boundary.absolute(seconds=window[1])
        ),
    )


def _whole(v: Validated) -> Window:
    return float(v.t_s[0]), float(v.t_s[-1])


def _plot(
    origin: str,
    contents: list[str],
    name: str,
    axis: rrb.TimeAxis,
    y_range: tuple[float, float],
    corner: str | None,
) -> rrb.TimeSeriesView:
    legend = (
        rrb.PlotLegend(visible=False)
        if corner is None
        else rrb.PlotLegend(corner=getattr(rrb.Corner2D, corner), visible=True)
    )
    return rrb.TimeSeriesView(
        origin=origin,
        contents=contents,
        name=name,
        axis_x=axis,
        axis_y=rrb.ScalarAxis(range=y_range),
        plot_legend=legend,
    )


def _placed(
    data: list[Series],
    lines: list[float],
    window: Window,
    y_range: tuple[float, float],
    entries: int,
    plot_px: Px | None,
) -> tuple[str | None, tuple[float, float]]:
    """The legend's corner (None: no legend: ``plot_px`` None, or a legend taller than
    LEGEND_SHARE of the plot) and the plot's value range."""
    if plot_px is None or legend_height(entries) > LEGEND_SHARE * plot_px[1]:
        return None, y_range
    finite = [x for x in lines if np.isfinite(x)]
    return legend_place(data, finite, window, y_range, entries, plot_px)


def legend_height(entries: int) -> float:
    """A legend's height (ui points)."""
    return LEGEND_PAD_PX + LEGEND_ROW_PX * entries


def _off(name: str, limits: list[tuple[str, float]], y_range: tuple[float, float]) -> list[str]:
    return [
        f"{name} {label} {tick_label(round(value, 3))}"
        for label, value in limits
        if np.isfinite(value) and not y_range[0] <= value <= y_range[1]
    ]


def _titled(title: str, off: list[str], long: bool) -> str:
    """A long title names the limits off the plot (a short one leaves them to the key)."""
    if not long or not off:
        return title
    return f"{title}; {', '.join(o.split(' ', 1)[1] for o in off)} off the plot"


def angle_plot(v: Validated, j: int, window: Window, plot_px: Px | None, long: bool) -> JointPlot:
    """Joint ``j``'s angle, PD reference, target, governor reference and limits (rad)."""
    name, part = v.names[j], v.parts[j]
    lo, hi = (float(x) for x in v.joint_limits_rad[j])
    values = [v.q_rad[:, j], v.q_ref_rad[:, j], v.target_rad[:, j]]
    data: list[Series] = [(v.t_s, a) for a in values]
    contents = [f"+ /joints/{part}/**"]
    gov = v.governor
    if gov is not None and gov.t_s.shape[0]:
        values.append(gov.reference_rad[:, j])
        data.append((gov.t_s, gov.reference_rad[:, j]))
        contents.append(f"+ /governor/{part}/reference")
    y_range = value_range(values, near=(lo, hi), min_span=0.05)
    entries = len(contents) + 2 + int(np.isfinite(lo) or np.isfinite(hi))
    corner, y_range = _placed(data, [lo, hi], window, y_range, entries, plot_px)
    off = _off(name, [("lower limit", lo), ("upper limit", hi)], y_range)
    title = _titled(f"{name}: angle (rad)", off, long)
    axis = time_axis(window, _whole(v))
    return JointPlot(_plot(f"/joints/{part}", contents, title, axis, y_range, corner), off)


def torque_plot(v: Validated, j: int, window: Window, plot_px: Px | None, long: bool) -> JointPlot:
    """Joint ``j``'s commanded and applied torque, its limits and, for a robust governor,
    the set's and the nominal's predicted band (N m)."""
    name, part = v.names[j], v.parts[j]
    tau_max = float(v.torque_limits_nm[j])
    values: list[FloatArray] = [v.tau_cmd_nm[:, j], v.tau_applied_nm[:, j]]
    data: list[Series] = [(v.t_s, a) for a in values]
    contents = [f"+ /torques/{part}/**"]
    gov = v.governor
    robust = None if gov is None else gov.robust
    if gov is not None and robust is not None:
        widen, _ = torque_widening(robust, gov.t_s.shape[0], len(v.names))
        for key, sign in (("torque_hi_nm", 1.0), ("torque_lo_nm", -1.0)):
            band = robust.envelope[key][:, 0, j] + sign * widen[:, j]
            values.append(band)
            data.append((gov.t_s, band))
        contents.append(f"+ /governor/robust/{part}/**")
    scale = tau_max if np.isfinite(tau_max) else float(np.abs(values[0]).max())
    y_range = value_range(values, near=(-tau_max, tau_max), min_span=max(0.02 * scale, 1e-3))
    entries = 2 + int(np.isfinite(tau_max)) + (2 if robust is not None else 0)
    corner, y_range = _placed(data, [-tau_max, tau_max], window, y_range, entries, plot_px)
    sat = "plant saturates at ±τmax" if v.saturated else "no saturation"
    off = _off(name, [("±τmax", tau_max)], y_range)
    title = _titled(f"{name}: torque (N·m), {sat}" if long else f"{name}: torque (N·m)", off, long)
    axis = time_axis(window, _whole(v))
    return JointPlot(_plot(f"/torques/{part}", contents, title, axis, y_range, corner), off)


def errors_plot(v: Validated, plot_px: Px) -> rrb.View:
    """Every joint's tracking error over the whole run, in the joints' colours."""
    error = v.target_rad - v.q_rad
    y_range = value_range([error], min_span=0.01)
    data = [(v.t_s, error[:, j]) for j in range(error.shape[1])]
    corner, y_range = _placed(data, [], _whole(v), y_range, len(v.names), plot_px)
    title = "tracking error target − q (rad), whole run"
    return _plot("/errors", ["$origin/**"], title, _LINKED, y_range, corner)


def prediction_views(v: Validated, gov: ValidatedGovernor, long: bool) -> list[rrb.View]:
    """One 2D plot per joint of the prediction at the latest update."""
    frame_list = frames(v, gov)
    views: list[rrb.View] = []
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        bounds = (
            rrb.VisualBounds2D(x_range=frame_list[j].x_range, y_range=frame_list[j].y_range)
            if frame_list
            else None
        )
        views.append(
            rrb.Spatial2DView(
                origin="/governor/prediction",
                contents=[
                    f"+ /governor/prediction/{part}/**",
                    f"+ /governor/prediction/frame/{part}/**",
                ],
                name=f"{name}: prediction at the latest update" if long else f"{name} prediction",
                visual_bounds=bounds,
            )
        )
    return views


EYE_ELEVATION = 0.45
"""The 3D camera's rise over the horizontal, per unit of horizontal distance."""


def arm_view(v: Validated) -> rrb.View:
    """The 3D arm, seen across the plane its chain moves in most (its points' smallest
    principal axis), from a little above; from above when that plane is horizontal
    (the labels of joints then stand apart on the screen)."""
    points = v.arm_points_m.reshape(-1, 3)
    lo, hi = points.min(axis=0), points.max(axis=0)
    center = 0.5 * (lo + hi)
    extent = max(float(np.linalg.norm(hi - lo)), 0.1)
    centred = points - points.mean(axis=0)
    normal = np.linalg.eigh(centred.T @ centred)[1][:, 0]
    flat = np.array([normal[0], normal[1], 0.0])
    if np.linalg.norm(flat) < 0.5:  # a horizontal plane: from above, tilted to -y
        direction = np.array([0.0, -0.6, 1.0])
    else:
        flat /= np.linalg.norm(flat)
        flat *= -1.0 if flat[1] > 0 else 1.0  # from the -y side
        direction = flat + np.array([0.0, 0.0, EYE_ELEVATION])
    direction /= np.linalg.norm(direction)
    eye = rrb.EyeControls3D(
        position=center + 1.3 * extent * direction, look_target=center, eye_up=(0.0, 0.0, 1.0)
    )
    return rrb.Spatial3DView(origin="/arm", name="arm (m, Z up)", eye_controls=eye)


def _count_range(counts: FloatArray) -> tuple[float, float]:
    top = max(float(np.max(counts)) if counts.size else 0.0, 1.0)
    return -0.06 * top, 1.06 * top


def status_count(gov: ValidatedGovernor) -> int:
    """How many status views :func:`status_views` makes."""
    return 2 + (gov.nsl is not None) + 3 * (gov.robust is not None)


def status_views(v: Validated, gov: ValidatedGovernor, plot_px: Px) -> list[rrb.View]:
    """The governor's plots over the whole run, one unit each, and its fallback log."""
    events = gov.fallback_t_s.shape[0]
    contents = ["+ /governor/active_constraints/**"]
    if events:  # the markers exist only when there were fallbacks
        contents.append("+ /governor/fallback_marker/**")
    rows = active_series(v, gov)
    data: list[Series] = [(gov.t_s, gov.active_constraints.astype(np.float64))]
    if gov.active_rows is not None:
        data += [
            (
                gov.t_s,
                gov.active_rows[:, j, ACTIVE_KINDS.index(kind), ACTIVE_SIDES.index(side)].astype(
                    np.float64
                ),
            )
            for j, kind, side in rows
        ]
    entries = 1 + len(rows) + len(set(gov.fallback_kind))
    corner, y_range = _placed(
        data,
        [],
        _whole(v),
        _count_range(data[0][1]),
        entries,
        plot_px if entries <= LEGEND_ENTRIES else None,
    )
    title = "active rows" + (" & fallbacks (×)" if events else "")
    views: list[rrb.View] = [_plot("/governor", contents, title, _LINKED, y_range, corner)]
    if gov.nsl is not None:
        gaps = [gov.nsl.point_gap_nm, gov.nsl.correction_nm]
        queries = [
            f"+ /governor/nsl/{part}/{key}"
            for part in v.parts
            for key in ("point_gap", "correction")
        ]
        span = value_range(gaps, min_span=0.1)
        views.append(_plot("/governor/nsl", queries, "NSL gap (N m)", _LINKED, span, None))
    robust = gov.robust
    if robust is not None:
        for leaf, values, title in (
            ("inertia_estimate", robust.inertia_estimate, "inertia est. (×)"),
            ("payload_estimate_kg", robust.payload_estimate_kg, "payload est. (kg)"),
            ("members", robust.members.astype(np.float64), "vertices kept"),
        ):
            span = (
                _count_range(values) if leaf == "members" else value_range([values], min_span=0.1)
            )
            query = [f"+ /governor/robust/{leaf}"]
            views.append(_plot("/governor/robust", query, title, _LINKED, span, None))
    column = rrb.encodings.TextLogColumn
    views.append(
        rrb.TextLogView(
            origin="/governor/fallbacks",
            name=f"fallbacks: {events if events else 'none'}",
            # the time and the text: a narrow view has no room for the level and the path
            columns=rrb.archetypes.TextLogColumns(
                timeline_columns=[rrb.encodings.TimelineColumn(TIMELINE)],
                text_log_columns=[
                    column("Body"),
                    column("LogLevel", visible=False),
                    column("EntityPath", visible=False),
                ],
            ),
        )
    )
    return views
