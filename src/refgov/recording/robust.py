"""The robust governor's part of a recording: what its uncertainty set predicted at each
update, next to the nominal model.

Per joint, ``governor/robust/<joint>/torque_hi`` and ``torque_lo`` are the highest and
lowest commanded torque (N m) any model of the set (the nominal and the member vertices
still in the rows) predicted over the applied sample (i = 0, the physics steps until the
next update), and ``torque_nominal_hi`` / ``torque_nominal_lo`` the nominal model's own;
the default layout draws them in the joint's torque plot, beside its torque limits. In
the joint's prediction plot (:mod:`refgov.recording.governor`'s frames),
``governor/prediction/<joint>/set_lo`` and ``set_hi`` are the set's lowest and highest
angle over each predicted sample, drawn as a step over the sample. Per update,
``governor/robust/inertia_estimate`` (factor, 1 = nominal),
``governor/robust/payload_estimate_kg`` (kg) and ``governor/robust/members`` (vertices
still in the rows). Updates without a prediction (NaN) are left out.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from refgov.recording.frames import PredictionFrame
from refgov.recording.style import (
    COLOR_AXES,
    COLOR_GOV_REF,
    COLOR_SET,
    COLOR_SET_NOMINAL,
    LINE_WIDTH_PX,
    SET_NOMINAL_WIDTH_PX,
    send_scalars,
    send_strips,
)
from refgov.recording.validation import FloatArray, Validated, ValidatedGovernor, ValidatedRobust

_STEP = rr.components.InterpolationMode.StepAfter


def _series(
    stream: rr.RecordingStream,
    path: str,
    t_s: FloatArray,
    values: FloatArray,
    *,
    name: str,
    color: tuple[int, ...],
    width: float,
) -> None:
    """A per-update scalar series held until the next update; non-finite values (an
    update without a prediction) are left out."""
    ok = np.isfinite(values)
    send_scalars(stream, path, np.ascontiguousarray(t_s[ok]), np.ascontiguousarray(values[ok]))
    stream.log(
        path,
        rr.SeriesLines(colors=[color], names=[name], widths=[width], interpolation_mode=_STEP),
        static=True,
        strict=True,
    )


def step_strips(
    frame: PredictionFrame, horizon_s: FloatArray, values_rad: FloatArray
) -> list[FloatArray]:
    """Per update, a 2D line strip of one joint's per-sample values (K, Np) held over
    each predicted sample: from the sample's start (the previous sample's end, or the
    update) to its end ``horizon_s`` (K, Np), s. NaN samples are skipped."""
    starts = np.concatenate([np.minimum(horizon_s[:, :1], 0.0), horizon_s[:, :-1]], axis=1)
    strips = []
    for k in range(horizon_s.shape[0]):
        ok = np.isfinite(values_rad[k])
        x = np.stack([starts[k, ok], horizon_s[k, ok]], axis=-1).reshape(-1)
        y = np.repeat(values_rad[k, ok], 2)
        strips.append(np.stack([frame.x(x), frame.y(y)], axis=-1).reshape(-1, 2))
    return strips


def log_robust(
    stream: rr.RecordingStream,
    v: Validated,
    gov: ValidatedGovernor,
    robust: ValidatedRobust,
    frame_list: list[PredictionFrame],
) -> None:
    """The robust governor's entities (see the module docstring)."""
    t_s = gov.t_s
    env = robust.envelope
    horizon = gov.predicted_t_s - t_s[:, None]  # (K, Np), s
    for j, (name, part) in enumerate(zip(v.names, v.parts, strict=True)):
        for key, label, color, width in (
            ("torque_hi_nm", "set: highest", COLOR_SET, LINE_WIDTH_PX),
            ("torque_lo_nm", "set: lowest", COLOR_SET, LINE_WIDTH_PX),
            ("torque_nominal_hi_nm", "nominal: highest", COLOR_SET_NOMINAL, SET_NOMINAL_WIDTH_PX),
            ("torque_nominal_lo_nm", "nominal: lowest", COLOR_SET_NOMINAL, SET_NOMINAL_WIDTH_PX),
        ):
            _series(
                stream,
                f"governor/robust/{part}/{key.removesuffix('_nm')}",
                t_s,
                np.ascontiguousarray(env[key][:, 0, j]),
                name=f"{label} predicted (applied sample)",
                color=color,
                width=width,
            )
        frame = frame_list[j]
        for key, side in (("q_lo_rad", "lo"), ("q_hi_rad", "hi")):
            send_strips(
                stream,
                f"governor/prediction/{part}/set_{side}",
                t_s,
                step_strips(frame, horizon, env[key][:, :, j]),
                color=(*COLOR_SET, 200),
                radius=1.0,
                label=f"{name} set {'lowest' if side == 'lo' else 'highest'} q",
            )
    for key, values, label in (
        ("inertia_estimate", robust.inertia_estimate, "estimated inertia factor"),
        ("payload_estimate_kg", robust.payload_estimate_kg, "estimated payload (kg)"),
        ("members", robust.members.astype(np.float64), "vertices in the rows"),
    ):
        _series(
            stream,
            f"governor/robust/{key}",
            t_s,
            np.ascontiguousarray(values, dtype=np.float64),
            name=label,
            color={"inertia_estimate": COLOR_SET, "members": COLOR_AXES}.get(key, COLOR_GOV_REF),
            width=LINE_WIDTH_PX,
        )
