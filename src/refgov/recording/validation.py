"""The validation of what a recording holds: :func:`validate` turns the user-facing
dataclasses of :mod:`refgov.recording.data` into float64, contiguous, checked arrays
(:class:`Validated`, with :class:`ValidatedGovernor`, :class:`ValidatedNsl` and
:class:`ValidatedRobust`); nothing is written when it fails (:class:`RecordingError`).
Also the checks it is built of: :func:`float_array`, :func:`check_monotonic` and the
``validate_*`` functions. Imports no other module of the package but
:mod:`refgov.recording.data`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import rerun as rr

from refgov.recording.data import (
    ACTIVE_KINDS,
    ACTIVE_SIDES,
    GEOM_KINDS,
    RESERVED_JOINT_NAMES,
    ROBUST_ENVELOPE,
    ArmGeoms,
    GovernorTrace,
    NslTrace,
    RecordingData,
    RecordingError,
    RobustTrace,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class ValidatedGovernor:
    t_s: FloatArray
    reference_rad: FloatArray
    predicted_t_s: FloatArray
    predicted_q_rad: FloatArray
    active_constraints: IntArray
    fallback_t_s: FloatArray
    fallback_kind: list[str]
    nsl: ValidatedNsl | None = None
    robust: ValidatedRobust | None = None
    active_rows: IntArray | None = None  # (K, n, kinds, sides)


@dataclass(frozen=True, eq=False)
class ValidatedNsl:
    point_gap_nm: FloatArray
    correction_nm: FloatArray
    relinearized: npt.NDArray[np.bool_]
    simulated: npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class ValidatedRobust:
    envelope: dict[str, FloatArray]  # ROBUST_ENVELOPE field -> (K, Np, n), NaN allowed
    inertia_estimate: FloatArray
    payload_estimate_kg: FloatArray
    members: IntArray
    coulomb_nm: FloatArray | None = None  # (n,)
    noise_torque_nm: FloatArray | None = None  # (K, n)


@dataclass(frozen=True, eq=False)
class Validated:
    scenario: str
    names: list[str]
    parts: list[str]  # entity-path-escaped joint names
    t_s: FloatArray
    q_rad: FloatArray
    q_ref_rad: FloatArray
    target_rad: FloatArray
    tau_cmd_nm: FloatArray
    tau_applied_nm: FloatArray
    joint_limits_rad: FloatArray
    torque_limits_nm: FloatArray
    saturated: bool
    arm_points_m: FloatArray
    governor: ValidatedGovernor | None
    geoms: ArmGeoms | None = None
    run_settings: tuple[str, ...] = ()


def float_array(
    name: str,
    value: object,
    shape: Sequence[int | None],
    labels: Sequence[str],
    *,
    allow_inf: bool = False,
    allow_nan: bool = False,
) -> FloatArray:
    """Convert ``value`` to a float64 array and check its shape and finiteness.

    ``shape`` entries of ``None`` accept any size; ``labels`` name each axis in
    error messages (e.g. ``"T"``, ``"n"``); ``allow_nan`` lets NaN mark missing values.
    """
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"{name} must be a numeric array: {exc}") from exc
    shown = tuple("?" if d is None else d for d in shape)
    expected = (
        "("
        + ", ".join(f"{lab}={d}" if lab else str(d) for d, lab in zip(shown, labels, strict=True))
        + ("," if len(shape) == 1 else "")
        + ")"
    )
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        raise RecordingError(f"{name} has shape {arr.shape}, expected {expected}")
    if not allow_nan and np.isnan(arr).any():
        raise RecordingError(f"{name} (shape {arr.shape}) contains NaN")
    if not allow_inf and np.isinf(arr).any():
        raise RecordingError(f"{name} (shape {arr.shape}) contains non-finite values")
    return np.ascontiguousarray(arr)


def check_monotonic(name: str, t: FloatArray) -> None:
    if t.size > 1 and bool(np.any(np.diff(t) < 0.0)):
        first = int(np.argmax(np.diff(t) < 0.0))
        raise RecordingError(
            f"{name} (shape {t.shape}) must be non-decreasing; "
            f"{name}[{first + 1}]={t[first + 1]!r} < {name}[{first}]={t[first]!r}"
        )


def validate_names(joint_names: object) -> tuple[list[str], list[str]]:
    if isinstance(joint_names, str) or not isinstance(joint_names, Sequence):
        raise RecordingError(f"joint_names must be a list of str, got {type(joint_names).__name__}")
    names = list(joint_names)
    if not names:
        raise RecordingError("joint_names has length 0, expected at least one joint")
    for i, name in enumerate(names):
        if not isinstance(name, str) or not name.strip():
            raise RecordingError(f"joint_names[{i}]={name!r} must be a non-empty str")
        if name in RESERVED_JOINT_NAMES:
            raise RecordingError(
                f"joint_names[{i}]={name!r} is reserved (would collide with an entity "
                f"path); reserved: {sorted(RESERVED_JOINT_NAMES)}"
            )
    if len(set(names)) != len(names):
        raise RecordingError(f"joint_names must be unique, got {names}")
    return names, [rr.escape_entity_path_part(name) for name in names]


def validate_governor(gov: GovernorTrace, n: int) -> ValidatedGovernor:
    if not isinstance(gov, GovernorTrace):
        raise RecordingError(f"governor must be a GovernorTrace or None, got {type(gov).__name__}")
    t_s = float_array("governor.t_s", gov.t_s, (None,), ("K",))
    k = t_s.shape[0]
    check_monotonic("governor.t_s", t_s)
    reference = float_array("governor.reference_rad", gov.reference_rad, (k, n), ("K", "n"))
    predicted_t = float_array("governor.predicted_t_s", gov.predicted_t_s, (k, None), ("K", "Np"))
    n_pred = predicted_t.shape[1]
    if k > 0 and n_pred == 0:
        raise RecordingError(
            f"governor.predicted_t_s has shape {predicted_t.shape}, expected (K={k}, Np>=1)"
        )
    predicted_q = float_array(
        "governor.predicted_q_rad", gov.predicted_q_rad, (k, n_pred, n), ("K", "Np", "n")
    )
    active = float_array("governor.active_constraints", gov.active_constraints, (k,), ("K",))
    if bool(np.any(active < 0)) or bool(np.any(active != np.round(active))):
        raise RecordingError(
            f"governor.active_constraints (shape {active.shape}) must hold non-negative integers"
        )
    fallback_t = float_array("governor.fallback_t_s", gov.fallback_t_s, (None,), ("E",))
    e = fallback_t.shape[0]
    kinds = gov.fallback_kind
    if isinstance(kinds, str) or not isinstance(kinds, Sequence):
        raise RecordingError(
            f"governor.fallback_kind must be a list of str, got {type(kinds).__name__}"
        )
    if len(kinds) != e:
        raise RecordingError(
            f"governor.fallback_kind has length {len(kinds)}, expected (E={e},) "
            "to match governor.fallback_t_s"
        )
    for i, kind in enumerate(kinds):
        if not isinstance(kind, str) or not kind:
            raise RecordingError(f"governor.fallback_kind[{i}]={kind!r} must be a non-empty str")
    return ValidatedGovernor(
        t_s=t_s,
        reference_rad=reference,
        predicted_t_s=predicted_t,
        predicted_q_rad=predicted_q,
        active_constraints=active.astype(np.int64),
        fallback_t_s=fallback_t,
        fallback_kind=list(kinds),
        nsl=None if gov.nsl is None else validate_nsl(gov.nsl, k, n_pred, n),
        robust=None if gov.robust is None else validate_robust(gov.robust, k, n_pred, n),
        active_rows=None
        if gov.active_rows is None
        else validate_active_rows(gov.active_rows, active.astype(np.int64), n),
    )


def validate_active_rows(value: object, active: IntArray, n: int) -> IntArray:
    """(K, n, kinds, sides) non-negative integers summing to ``active`` per update."""
    shape = (active.shape[0], n, len(ACTIVE_KINDS), len(ACTIVE_SIDES))
    rows = float_array("governor.active_rows", value, shape, ("K", "n", "kinds", "sides"))
    if bool(np.any(rows < 0)) or bool(np.any(rows != np.round(rows))):
        raise RecordingError(
            f"governor.active_rows (shape {rows.shape}) must hold non-negative integers"
        )
    total = rows.sum(axis=(1, 2, 3)).astype(np.int64)
    if not np.array_equal(total, active):
        k = int(np.argmax(total != active))
        raise RecordingError(
            f"governor.active_rows[{k}] sums to {total[k]}, expected "
            f"governor.active_constraints[{k}]={active[k]}"
        )
    return rows.astype(np.int64)


def validate_nsl(nsl: NslTrace, k: int, n_pred: int, n: int) -> ValidatedNsl:
    if not isinstance(nsl, NslTrace):
        raise RecordingError(f"governor.nsl must be an NslTrace or None, got {type(nsl).__name__}")
    gap = float_array("governor.nsl.point_gap_nm", nsl.point_gap_nm, (k, n), ("K", "n"))
    corr = float_array("governor.nsl.correction_nm", nsl.correction_nm, (k, n), ("K", "n"))
    flags = []
    for name, value, shape, dims in (
        ("relinearized", nsl.relinearized, (k, n_pred), ("K", "Np")),
        ("simulated", nsl.simulated, (k,), ("K",)),
    ):
        arr = np.asarray(value)
        if arr.dtype != np.bool_:
            raise RecordingError(f"governor.nsl.{name} has dtype {arr.dtype}, expected bool")
        float_array(f"governor.nsl.{name}", arr.astype(np.float64), shape, dims)
        flags.append(np.ascontiguousarray(arr))
    return ValidatedNsl(
        point_gap_nm=gap, correction_nm=corr, relinearized=flags[0], simulated=flags[1]
    )


def validate_robust(robust: RobustTrace, k: int, n_pred: int, n: int) -> ValidatedRobust:
    """Checked copies of ``robust``: the envelope (K, Np, n), finite or NaN; the
    estimates (K,), finite; ``members`` (K,) non-negative integers."""
    if not isinstance(robust, RobustTrace):
        raise RecordingError(
            f"governor.robust must be a RobustTrace or None, got {type(robust).__name__}"
        )
    envelope = {
        name: float_array(
            f"governor.robust.{name}",
            getattr(robust, name),
            (k, n_pred, n),
            ("K", "Np", "n"),
            allow_nan=True,
        )
        for name in ROBUST_ENVELOPE
    }
    inertia, payload, members = (
        float_array(f"governor.robust.{name}", getattr(robust, name), (k,), ("K",))
        for name in ("inertia_estimate", "payload_estimate_kg", "members")
    )
    if bool(np.any(members < 0)) or bool(np.any(members != np.round(members))):
        raise RecordingError(
            f"governor.robust.members (shape {members.shape}) must hold non-negative integers"
        )
    coulomb = noise = None
    if robust.coulomb_nm is not None:
        coulomb = float_array("governor.robust.coulomb_nm", robust.coulomb_nm, (n,), ("n",))
    if robust.noise_torque_nm is not None:
        noise = float_array(
            "governor.robust.noise_torque_nm", robust.noise_torque_nm, (k, n), ("K", "n")
        )
    for name, arr in (("coulomb_nm", coulomb), ("noise_torque_nm", noise)):
        if arr is not None and bool(np.any(arr < 0)):
            raise RecordingError(f"governor.robust.{name} (shape {arr.shape}) must be >= 0")
    return ValidatedRobust(
        envelope=envelope,
        inertia_estimate=inertia,
        payload_estimate_kg=payload,
        members=members.astype(np.int64),
        coulomb_nm=coulomb,
        noise_torque_nm=noise,
    )


def validate(data: RecordingData) -> Validated:
    if not isinstance(data, RecordingData):
        raise RecordingError(f"data must be a RecordingData, got {type(data).__name__}")
    if not isinstance(data.scenario, str):
        raise RecordingError(f"scenario must be a str, got {type(data.scenario).__name__}")
    names, parts = validate_names(data.joint_names)
    n = len(names)
    t_s = float_array("t_s", data.t_s, (None,), ("T",))
    t = t_s.shape[0]
    if t == 0:
        raise RecordingError("t_s has shape (0,), expected at least one physics step")
    check_monotonic("t_s", t_s)
    tn = ("T", "n")
    q = float_array("q_rad", data.q_rad, (t, n), tn)
    q_ref = float_array("q_ref_rad", data.q_ref_rad, (t, n), tn)
    target = float_array("target_rad", data.target_rad, (t, n), tn)
    tau_cmd = float_array("tau_cmd_nm", data.tau_cmd_nm, (t, n), tn)
    tau_app = float_array("tau_applied_nm", data.tau_applied_nm, (t, n), tn)
    limits = float_array(
        "joint_limits_rad", data.joint_limits_rad, (n, 2), ("n", ""), allow_inf=True
    )
    if bool(np.any(limits[:, 0] > limits[:, 1])):
        bad = int(np.argmax(limits[:, 0] > limits[:, 1]))
        raise RecordingError(
            f"joint_limits_rad (shape {limits.shape}) row {bad} ({names[bad]}) has "
            f"lo={limits[bad, 0]!r} > hi={limits[bad, 1]!r}"
        )
    if bool(np.any(limits[:, 0] == np.inf)) or bool(np.any(limits[:, 1] == -np.inf)):
        raise RecordingError(f"joint_limits_rad (shape {limits.shape}) has lo=+inf or hi=-inf")
    tau_lim = float_array("torque_limits_nm", data.torque_limits_nm, (n,), ("n",), allow_inf=True)
    if bool(np.any(tau_lim <= 0.0)):
        raise RecordingError(
            f"torque_limits_nm (shape {tau_lim.shape}) must be > 0, got {tau_lim.tolist()}"
        )
    arm = float_array("arm_points_m", data.arm_points_m, (t, None, 3), ("T", "P", ""))
    if arm.shape[1] < 2:
        raise RecordingError(f"arm_points_m has shape {arm.shape}, expected (T={t}, P>=2, 3)")
    governor = None if data.governor is None else validate_governor(data.governor, n)
    geoms = None if data.geoms is None else validate_geoms(data.geoms)
    settings = data.run_settings
    if (
        isinstance(settings, str)
        or not isinstance(settings, Sequence)
        or not all(isinstance(line, str) for line in settings)
    ):
        raise RecordingError(f"run_settings must be a sequence of str, got {settings!r}")
    return Validated(
        scenario=data.scenario,
        names=names,
        parts=parts,
        t_s=t_s,
        q_rad=q,
        q_ref_rad=q_ref,
        target_rad=target,
        tau_cmd_nm=tau_cmd,
        tau_applied_nm=tau_app,
        joint_limits_rad=limits,
        torque_limits_nm=tau_lim,
        saturated=bool(data.saturated),
        arm_points_m=arm,
        governor=governor,
        geoms=geoms,
        run_settings=tuple(settings),
    )


def validate_geoms(geoms: ArmGeoms) -> ArmGeoms:
    """Checked float64 copies of ``geoms``; raises :class:`RecordingError`."""
    if not isinstance(geoms, ArmGeoms):
        raise RecordingError(f"geoms must be an ArmGeoms or None, got {type(geoms).__name__}")
    kinds = list(geoms.kinds)
    g = len(kinds)
    bad = [k for k in kinds if k not in GEOM_KINDS]
    if bad:
        raise RecordingError(f"geoms.kinds has {bad[0]!r}: expected one of {list(GEOM_KINDS)}")
    if len(geoms.names) != g:
        raise RecordingError(f"geoms.names has length {len(geoms.names)}, expected (G={g},)")
    sizes = float_array("geoms.sizes_m", geoms.sizes_m, (g, 3), ("G", ""))
    if bool(np.any(sizes < 0)):
        raise RecordingError("geoms.sizes_m must be >= 0")
    colors = float_array("geoms.colors", geoms.colors, (g, 4), ("G", ""))
    if bool(np.any((colors < 0) | (colors > 1))):
        raise RecordingError("geoms.colors must be RGBA in [0, 1]")
    t_s = float_array("geoms.t_s", geoms.t_s, (None,), ("F",))
    check_monotonic("geoms.t_s", t_s)
    f = t_s.shape[0]
    pos = float_array("geoms.positions_m", geoms.positions_m, (f, g, 3), ("F", "G", ""))
    quat = float_array("geoms.quaternions_xyzw", geoms.quaternions_xyzw, (f, g, 4), ("F", "G", ""))
    if f and g and not np.allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-6):
        raise RecordingError("geoms.quaternions_xyzw must be unit quaternions")
    return ArmGeoms(
        names=[str(name) for name in geoms.names],
        kinds=kinds,
        sizes_m=sizes,
        colors=colors,
        t_s=t_s,
        positions_m=pos,
        quaternions_xyzw=quat,
        skipped=int(geoms.skipped),
    )
