"""The recording's default layout (a rerun blueprint) of :mod:`refgov.recording.views`.

Every view is on screen when the file opens (the scenario text is a tab beside the 3D
arm of a governor run):

- up to :data:`~refgov.recording.style.COMPACT_JOINTS` joints, a row of two plots
  (angle, torque) per joint and the tracking error below them; beside, the 3D arm, the
  prediction plots side by side and the governor's status plots. The first angle and
  the first torque plot show a legend (every joint's plot uses the same colours, listed
  in the scenario text);
- more joints, a grid of the angle plots beside a grid of the torque plots (two columns
  each, a key cell of text closing each grid instead of legends) and the tracking error
  below; beside, the 3D arm, a grid of the prediction plots (and its key cell) and the
  governor's status plots.

The side panels start collapsed (the time panel to its scrubber), so that the views
have the screen.
"""

from __future__ import annotations

from dataclasses import dataclass

import rerun.blueprint as rrb

from refgov.recording.ranges import transient_window_s
from refgov.recording.style import COMPACT_JOINTS
from refgov.recording.validation import Validated
from refgov.recording.views import (
    Px,
    Window,
    angle_plot,
    arm_view,
    errors_plot,
    prediction_views,
    status_count,
    status_views,
    torque_plot,
)

__all__ = ["COMPACT_JOINTS", "KEYS", "Layout", "build_blueprint", "build_layout", "opening_window"]

VIEWER_PX = (1920.0, 1000.0)
"""The views' area of a 1920 x 1080 viewer window with the side panels collapsed (ui
points): the share of a plot that its legend covers is estimated for it."""

KEYS = ("angles", "torques", "predictions")
"""The key cells of text (``keys/<name>``) of the layout for more than COMPACT_JOINTS."""

_TITLE_PX = 24.0  # a view's title bar
_RIGHT_SHARES = (2.2, 2.0, 2.0)  # arm, predictions, status (governor runs)
_GRID_STATUS_SHARE = 3.0  # status, when its views need two rows (more than three)
_ACTIVE_SHARE = 1.3  # the active rows' column beside the other status views' two
_ERRORS_SHARE = 1.4  # the tracking error in the right column (more than COMPACT_JOINTS)


@dataclass(frozen=True)
class Layout:
    """The blueprint, the time window its per-joint plots open on, and the limits they
    leave out of their ranges (for the keys and the scenario text)."""

    blueprint: rrb.Blueprint
    window: Window
    off_plot: tuple[str, ...]
    compact: bool


def opening_window(v: Validated) -> Window:
    """The time window the per-joint plots open on: the joint angles' transient (the
    torques are left out: under measurement noise they never settle)."""
    return transient_window_s(v.t_s, [v.q_rad])


def _joint_px(n: int) -> Px:
    """Estimated size of a per-joint plot."""
    w, h = VIEWER_PX
    if n <= COMPACT_JOINTS:
        return 0.3 * w, h / (n + 1) - _TITLE_PX
    return 0.15 * w, h / -(-(n + 1) // 2) - _TITLE_PX


def _right_shares(n: int, status_views: int) -> list[float]:
    """Row shares of the right column of a governor run: the arm, the predictions, (more
    than COMPACT_JOINTS joints: the tracking error,) the status views."""
    arm, predictions, status = _RIGHT_SHARES
    status = status if status_views <= 3 else _GRID_STATUS_SHARE
    if n <= COMPACT_JOINTS:
        return [arm, predictions, status]
    return [arm, predictions, _ERRORS_SHARE, status]


def _errors_px(n: int, status_views: int | None) -> Px:
    """Estimated size of the tracking-error plot (``status_views`` None: no governor)."""
    w, h = VIEWER_PX
    if n <= COMPACT_JOINTS:
        return 0.6 * w, h / (n + 1) - _TITLE_PX
    shares = [3.0, 2.0, 2.0] if status_views is None else _right_shares(n, status_views)
    return 0.4 * w, h * shares[-2 if status_views is not None else 1] / sum(shares) - _TITLE_PX


def _status_px(n: int, views: int) -> Px:
    """Estimated size of the active-rows plot: one of a row of ``views``, or (more than
    three) the tall first column beside a two-column grid of the others."""
    w, h = VIEWER_PX
    shares = _right_shares(n, views)
    height = h * shares[-1] / sum(shares) - _TITLE_PX
    if views <= 3:
        return 0.4 * w / views, height
    return 0.4 * w * _ACTIVE_SHARE / (_ACTIVE_SHARE + 2.0), height


def _status(views: list[rrb.View]) -> rrb.Container:
    """The status views in a row; more than three: the active rows (the first) tall
    beside a grid of the others, two columns."""
    if len(views) <= 3:
        return rrb.Horizontal(*views)
    return rrb.Horizontal(
        views[0], rrb.Grid(*views[1:], grid_columns=2), column_shares=[_ACTIVE_SHARE, 2.0]
    )


def _key(name: str) -> rrb.View:
    return rrb.TextDocumentView(origin=f"/keys/{name}", name=f"key: {name}")


def build_layout(v: Validated) -> Layout:
    """The default layout (see the module docstring)."""
    n = len(v.names)
    compact = n <= COMPACT_JOINTS
    window = opening_window(v)
    px = _joint_px(n)
    angles = [
        angle_plot(v, j, window, px if compact and j == 0 else None, compact) for j in range(n)
    ]
    torques = [
        torque_plot(v, j, window, px if compact and j == 0 else None, compact) for j in range(n)
    ]
    gov = v.governor
    count = None if gov is None else status_count(gov)
    errors = errors_plot(v, _errors_px(n, count))
    arm = arm_view(v)
    info = rrb.TextDocumentView(origin="/scenario", name="scenario")
    if compact:
        rows = [plot.view for pair in zip(angles, torques, strict=True) for plot in pair]
        left: rrb.Container = rrb.Vertical(
            rrb.Grid(*rows, grid_columns=2), errors, row_shares=[float(n), 1.0]
        )
    else:  # full-height grids: the tracking error goes to the right column
        left = rrb.Horizontal(
            rrb.Grid(*(p.view for p in angles), _key("angles"), grid_columns=2),
            rrb.Grid(*(p.view for p in torques), _key("torques"), grid_columns=2),
        )
    if gov is None or count is None:
        parts: list[rrb.View | rrb.Container] = [arm, info] if compact else [arm, errors, info]
        right: rrb.Container = rrb.Vertical(*parts, row_shares=[3.0, 2.0, 2.0][: len(parts)])
    else:
        predictions = prediction_views(v, gov, compact)
        shown: rrb.Container = (
            rrb.Horizontal(*predictions)
            if compact
            else rrb.Grid(*predictions, _key("predictions"), grid_columns=4)
        )
        status = _status(status_views(v, gov, _status_px(n, count)))
        tabs = rrb.Tabs(arm, info, active_tab=0)
        parts = [tabs, shown, status] if compact else [tabs, shown, errors, status]
        right = rrb.Vertical(*parts, row_shares=_right_shares(n, count))
    blueprint = rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3.0, 2.0]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )
    off = tuple(o for plot in (*angles, *torques) for o in plot.off_plot)
    return Layout(blueprint=blueprint, window=window, off_plot=off, compact=compact)


def build_blueprint(v: Validated) -> rrb.Blueprint:
    """:func:`build_layout`'s blueprint."""
    return build_layout(v).blueprint
