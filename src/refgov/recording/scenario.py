"""The recording's texts: the scenario (the run, its settings: the plant, the uncertainty
set; the joints' limits, the colours of every plot and how the plots open) and the key
cells of the layout for many joints (:data:`refgov.recording.blueprint.KEYS`)."""

from __future__ import annotations

from refgov.recording.blueprint import Layout
from refgov.recording.governor import fallback_summary
from refgov.recording.style import JOINT_COLOR_NAMES
from refgov.recording.validation import Validated

COLOR_KEY = (
    "Colours, the same in every joint's plots: q blue, PD reference orange, target gray, "
    "governor reference purple dots, joint limits red (lower) and light red (upper). "
    "Torque: commanded thin orange over applied wide translucent blue (one inside the "
    "other unless the plant saturates). Plots that hold every joint (tracking error, "
    "MPC-NSL, active rows) give each joint its colour."
)


def _window_text(window_s: tuple[float, float], whole_s: tuple[float, float]) -> str:
    if window_s == whole_s:
        return "The angle and torque plots open on the whole run."
    return (
        f"The angle and torque plots open on the transient, {window_s[0]:g} to "
        f"{window_s[1]:g} s of the {whole_s[1] - whole_s[0]:g} s run (each zooms on its own: "
        "scroll, or drag the time axis); the tracking-error and governor plots show the "
        "whole run."
    )


def _joint_colors(v: Validated) -> str:
    return ", ".join(
        f"{name} {JOINT_COLOR_NAMES[j % len(JOINT_COLOR_NAMES)]}" for j, name in enumerate(v.names)
    )


def key_markdown(v: Validated, layout: Layout, name: str) -> str:
    """The text of the key cell ``keys/<name>`` (``angles``, ``torques``, ``predictions``)."""
    if name == "angles":
        text = (
            "**Every angle plot** (rad): q blue, PD reference orange, target gray, governor "
            "reference purple dots, joint limits red (lower) and light red (upper)."
        )
        text += " Tracking error: " + _joint_colors(v) + "."
        off = _limits_off(v, layout)
    elif name == "torques":
        text = (
            "**Every torque plot** (N·m): commanded thin orange over applied wide "
            "translucent blue, ±τmax red / light red"
            + (", the set's band brown, the nominal's green." if _robust(v) else ".")
            + (" The plant saturates at ±τmax." if v.saturated else " No saturation.")
        )
        off = [o for o in layout.off_plot if "τmax" in o]
    else:
        text = (
            "**Prediction plots**: x horizon (s), y q (rad); joint colour: predicted at "
            "the latest update; light gray: actual"
            + ("; brown: the set's bounds" if _robust(v) else "")
            + "; gray dots: relinearised."
        )
        off = []
    lines = [text]
    if off:
        lines += ["", "Off the plots (far from the motion, see the scenario's table): "]
        lines[-1] += "; ".join(off) + "."
    if name != "predictions":
        lines += ["", _window_text(layout.window, (float(v.t_s[0]), float(v.t_s[-1])))]
    return "\n".join(lines)


def _limits_off(v: Validated, layout: Layout) -> list[str]:
    """The joints whose limits are off their angle plot, grouped by side."""
    sides: dict[str, list[str]] = {}
    for name in v.names:
        lower = any(o.startswith(f"{name} lower limit") for o in layout.off_plot)
        upper = any(o.startswith(f"{name} upper limit") for o in layout.off_plot)
        if lower or upper:
            side = "both limits" if lower and upper else "lower limit" if lower else "upper limit"
            sides.setdefault(side, []).append(name)
    return [f"{', '.join(names)} ({side})" for side, names in sides.items()]


def _robust(v: Validated) -> bool:
    return v.governor is not None and v.governor.robust is not None


def scenario_markdown(v: Validated, layout: Layout) -> str:
    """The static text of the ``scenario`` entity."""
    window_s = layout.window
    duration = float(v.t_s[-1] - v.t_s[0])
    lines = [
        f"# {v.scenario or '(unnamed scenario)'}",
        "",
        f"- physics steps: {v.t_s.shape[0]} over {duration:.3f} s",
        f"- torque saturation in the plant: {'yes' if v.saturated else 'no'}",
        *(f"- {line}" for line in v.run_settings),
        "",
        "| joint | q lo (rad) | q hi (rad) | τmax (N·m) |",
        "|---|---|---|---|",
    ]
    for j, name in enumerate(v.names):
        lo, hi = v.joint_limits_rad[j]
        lines.append(f"| {name} | {lo:.3f} | {hi:.3f} | {v.torque_limits_nm[j]:.3f} |")
    whole = (float(v.t_s[0]), float(v.t_s[-1]))
    lines += ["", COLOR_KEY, f"Joints: {_joint_colors(v)}.", "", _window_text(window_s, whole)]
    if layout.off_plot:
        lines += ["", "Off the plots (far from the motion): " + "; ".join(layout.off_plot) + "."]
    geoms = v.geoms
    if geoms is not None:
        frames_n = geoms.t_s.shape[0]
        step = f", every {geoms.t_s[1] - geoms.t_s[0]:.3g} s" if frames_n > 1 else ""
        lines += [
            "",
            f"3D: {len(geoms.kinds)} geoms as MuJoCo places them ({frames_n} frames{step})"
            + (f"; {geoms.skipped} geoms not drawn (meshes, planes)" if geoms.skipped else "")
            + ". The thin line joins the joint anchors and the tool sites; joints closer "
            "than a tenth of the arm's length share one label.",
        ]
    gov = v.governor
    if gov is None:
        lines += ["", "No reference governor in this run."]
        return "\n".join(lines)
    lines += [
        "",
        f"- governor updates: {gov.t_s.shape[0]}, "
        f"{gov.predicted_t_s.shape[1]} predicted samples each",
        f"- {fallback_summary(gov)}",
        "",
        "Prediction plots (one per joint): x = horizon after the update (s), "
        "y = joint angle (rad, up = larger; the raw plot coordinate is -q). The "
        "prediction made at the latest update in the joint's colour, what actually "
        "happened over the same horizon thin light gray.",
        "",
        "Active constraints: the count of the QP's active rows at each update"
        + (
            ", and per joint, kind (angle, torque, increment) and side: torque rows wide, "
            "angle rows thin, increment rows thinnest, in the joint's colour."
            if gov.active_rows is not None
            else " (this trace has no split by joint)."
        ),
    ]
    robust = gov.robust
    if robust is not None:
        widened = robust.coulomb_nm is not None
        lines += [
            "",
            "Robust governor: brown steps in the prediction plots are the lowest and "
            "highest angle any model of the uncertainty set predicts over each sample; "
            "the torque plots add the set's (brown) and the nominal model's (thin green) "
            "lowest and highest torque predicted over the applied sample, "
            + (
                "widened by the PD's Coulomb compensation fs"
                + (" and the noise's effect" if robust.noise_torque_nm is not None else "")
                + " (left out of the prediction, taken off the torque rows instead): "
                "the band the governor keeps the commanded torque in."
                if widened
                else "without the PD's Coulomb compensation fs sign(qdot), which the "
                "prediction leaves out (the torque rows are tightened by fs instead): "
                "the commanded torque may pass these lines by up to fs, and by the "
                "measurement noise's effect on a noisy run."
            ),
            "The plant estimate has a plot per unit: the inertia factor (1 = nominal), the "
            "payload (kg) and the vertices still kept in the rows (count).",
        ]
    return "\n".join(lines)
