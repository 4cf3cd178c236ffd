"""The recording's default layout (a rerun blueprint) and its scenario text.

Up to :data:`COMPACT_JOINTS` joints, each joint has a row of two plots (angle, torque)
beside the 3D arm and the governor's views (the prediction plots side by side). More
joints go into tabs, each a grid of two columns: joint angles, torques, tracking errors
and, for governor runs, the predictions; only the first plot of a grid shows its legend
(every joint's plot uses the same colours, listed in the scenario text), so that no
legend covers a small plot.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from refgov.recording.governor import fallback_summary, frames
from refgov.recording.validation import Validated, ValidatedGovernor

COMPACT_JOINTS = 3
"""Most joints laid out as rows of plots; more go into tabs of two-column grids."""

COLOR_KEY = (
    "Colours, the same in every joint's plots: q blue, PD reference orange, target gray, "
    "governor reference purple dots, lower limit red, upper limit light red. Torque: "
    "commanded thin orange over applied wide translucent blue (one inside the other "
    "unless the plant saturates)."
)


def _legend(visible: bool) -> rrb.PlotLegend:
    return rrb.PlotLegend(corner=rrb.Corner2D.RightBottom, visible=visible)


def _series_views(v: Validated) -> tuple[list[rrb.View], list[rrb.View], rrb.View]:
    """Per joint: the angle and the torque plot; and the tracking-error plot."""
    linked = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    compact = len(v.names) <= COMPACT_JOINTS
    sat = "plant saturates at ±τmax" if v.saturated else "no saturation"
    angles: list[rrb.View] = []
    torques: list[rrb.View] = []
    robust = v.governor is not None and v.governor.robust is not None
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        contents = [f"+ /joints/{part}/**"]
        if v.governor is not None:
            contents.append(f"+ /governor/{part}/reference")
        angles.append(
            rrb.TimeSeriesView(
                origin=f"/joints/{part}",
                contents=contents,
                name=f"{name}: angle (rad)",
                axis_x=linked,
                plot_legend=_legend(compact or j == 0),
            )
        )
        torques.append(
            rrb.TimeSeriesView(
                origin=f"/torques/{part}",
                # the robust set's predicted torques beside the joint's torque limits
                contents=[f"+ /torques/{part}/**"]
                + ([f"+ /governor/robust/{part}/**"] if robust else []),
                name=f"{name}: torque (N·m), {sat}"
                + (", predicted by the set (brown) and the nominal (green)" if robust else ""),
                axis_x=linked,
                plot_legend=_legend(compact or j == 0),
            )
        )
    errors = rrb.TimeSeriesView(
        origin="/errors",
        name="tracking error target − q (rad)",
        axis_x=linked,
        plot_legend=_legend(True),
    )
    return angles, torques, errors


def _prediction_views(v: Validated) -> list[rrb.View]:
    gov = v.governor
    if gov is None:
        return []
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
                name=f"{name}: prediction at the latest update (faded: what happened)",
                visual_bounds=bounds,
            )
        )
    return views


def _governor_status(gov: ValidatedGovernor) -> rrb.Container:
    linked = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    contents = ["+ /governor/active_constraints"]
    if gov.fallback_t_s.shape[0]:  # the markers exist only when there were fallbacks
        contents.append("+ /governor/fallback_marker/**")
    views: list[rrb.View] = [
        rrb.TimeSeriesView(
            origin="/governor",
            contents=contents,
            name="active constraints"
            + (" & fallbacks (crosses)" if gov.fallback_t_s.shape[0] else ""),
            axis_x=linked,
            plot_legend=_legend(True),
        ),
        rrb.TextLogView(origin="/governor/fallbacks", name="governor fallbacks (log)"),
    ]
    if gov.robust is not None:
        views.insert(
            1,
            rrb.TimeSeriesView(
                origin="/governor/robust",
                contents=[
                    "+ /governor/robust/inertia_estimate",
                    "+ /governor/robust/payload_estimate_kg",
                    "+ /governor/robust/members",
                ],
                name="robust: plant estimate (inertia factor, payload kg) & members",
                axis_x=linked,
                plot_legend=_legend(True),
            ),
        )
    if gov.nsl is not None:
        views.insert(
            1,
            rrb.TimeSeriesView(
                origin="/governor/nsl",
                contents=["+ /governor/nsl/*/point_gap", "+ /governor/nsl/*/correction"],
                name="MPC-NSL: linear vs nonlinear free torque (N m)",
                axis_x=linked,
                plot_legend=_legend(True),
            ),
        )
    return rrb.Horizontal(*views)


def build_blueprint(v: Validated) -> rrb.Blueprint:
    """The default layout (see the module docstring)."""
    n = len(v.names)
    angles, torques, errors = _series_views(v)
    predictions = _prediction_views(v)
    arm = rrb.Spatial3DView(origin="/arm", name="arm (m, Z up)")
    info = rrb.TextDocumentView(origin="/scenario", name="scenario")
    top_right = rrb.Tabs(arm, info, active_tab=0)
    if n <= COMPACT_JOINTS:
        rows = [view for pair in zip(angles, torques, strict=True) for view in pair]
        left: rrb.Container = rrb.Vertical(
            rrb.Grid(*rows, grid_columns=2), errors, row_shares=[float(n), 1.0]
        )
        right_parts: list[rrb.Container | rrb.View] = [top_right]
        shares = [3.0]
        if v.governor is not None:
            # side by side: each plot keeps about the frame's 1.7:1 aspect
            right_parts += [rrb.Horizontal(*predictions), _governor_status(v.governor)]
            shares = [2.5, 2.0, 1.5]
    else:
        tabs: list[rrb.Container | rrb.View] = [
            rrb.Grid(*angles, grid_columns=2, name="joint angles"),
            rrb.Grid(*torques, grid_columns=2, name="torques"),
            errors,
        ]
        if predictions:
            tabs.append(rrb.Grid(*predictions, grid_columns=2, name="governor prediction"))
        left = rrb.Tabs(*tabs, active_tab=0)
        right_parts = [top_right]
        shares = [3.0]
        if v.governor is not None:
            right_parts.append(_governor_status(v.governor))
            shares.append(1.5)
    right = rrb.Vertical(*right_parts, row_shares=shares)
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3.0, 2.0]),
        collapse_panels=False,
    )


def scenario_markdown(v: Validated) -> str:
    """The static text of the ``scenario`` entity."""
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
    lines += ["", COLOR_KEY]
    geoms = v.geoms
    if geoms is not None:
        frames_n = geoms.t_s.shape[0]
        step = f", every {geoms.t_s[1] - geoms.t_s[0]:.3g} s" if frames_n > 1 else ""
        lines += [
            "",
            f"3D: {len(geoms.kinds)} geoms as MuJoCo places them ({frames_n} frames{step})"
            + (f"; {geoms.skipped} geoms not drawn (meshes, planes)" if geoms.skipped else "")
            + ". The thin line joins the joint anchors and the tool sites.",
        ]
    gov = v.governor
    if gov is None:
        lines += ["", "No reference governor in this run."]
    else:
        lines += [
            "",
            f"- governor updates: {gov.t_s.shape[0]}, "
            f"{gov.predicted_t_s.shape[1]} predicted samples each",
            f"- {fallback_summary(gov)}",
            "",
            "Prediction plots (one per joint): x = horizon after the update (s), "
            "y = joint angle (rad, up = larger; the raw plot coordinate is -q). "
            "Thin faded line: what actually happened.",
        ]
        if gov.robust is not None:
            lines += [
                "",
                "Robust governor: brown steps in the prediction plots are the lowest and "
                "highest angle any model of the uncertainty set predicts over each sample; "
                "the torque plots add the set's (brown) and the nominal model's (thin green) "
                "lowest and highest predicted torque of the applied sample.",
            ]
    return "\n".join(lines)
