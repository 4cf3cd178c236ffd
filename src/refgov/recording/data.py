"""What a recording holds: :class:`RecordingData`, :class:`GovernorTrace` (with its
optional :class:`NslTrace` and :class:`RobustTrace`), :class:`ArmGeoms`, their
validation, and :class:`RecordingError`.

Validation turns the user-facing dataclasses into float64, contiguous, checked arrays
(:class:`Validated`); nothing is written when it fails. Imports no other module of the
package.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import rerun as rr

from refgov.errors import RefgovError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Joint names that would collide with fixed entity paths under ``governor/``
#: (``governor/<name>/reference``) or ``governor/prediction/`` (``.../frame``).
RESERVED_JOINT_NAMES = frozenset(
    {"prediction", "active_constraints", "fallbacks", "fallback_marker", "frame", "nsl", "robust"}
)

#: The shapes :class:`ArmGeoms` can hold (MuJoCo's sphere is an ellipsoid here).
GEOM_KINDS = ("capsule", "cylinder", "box", "ellipsoid")


class RecordingError(RefgovError, ValueError):
    """Raised when the data handed to :func:`write_recording` is inconsistent.

    A :class:`ValueError` and a :class:`refgov.errors.RefgovError`, so the CLI
    reports it like any other validation failure.
    """


@dataclass(frozen=True, eq=False)
class GovernorTrace:
    """What the reference governor did during a run.

    ``K`` is the number of governor updates, ``Np`` the number of predicted
    samples per update, ``n`` the number of joints and ``E`` the number of
    fallback events.

    Attributes:
        t_s: ``(K,)`` governor update times, s (non-decreasing).
        reference_rad: ``(K, n)`` reference sent to the PD layer at each update, rad.
        predicted_t_s: ``(K, Np)`` absolute time of each predicted sample, s.
        predicted_q_rad: ``(K, Np, n)`` predicted joint angles at each update, rad.
        active_constraints: ``(K,)`` non-negative integer number of active
            constraints at each update.
        fallback_t_s: ``(E,)`` times of fallback events, s.
        fallback_kind: ``E`` labels of the fallback events, e.g. ``"soft"``,
            ``"shifted"``, ``"hold"``.
        nsl: what MPC-NSL added at each update (None for ``prediction="point"``).
        robust: the uncertainty set's predictions at each update (None for the
            nominal governor).
    """

    t_s: np.ndarray
    reference_rad: np.ndarray
    predicted_t_s: np.ndarray
    predicted_q_rad: np.ndarray
    active_constraints: np.ndarray
    fallback_t_s: np.ndarray
    fallback_kind: list[str]
    nsl: NslTrace | None = None
    robust: RobustTrace | None = None


@dataclass(frozen=True, eq=False)
class NslTrace:
    """What MPC-NSL's free response added at each governor update (``K`` updates,
    ``Np`` predicted samples, ``n`` joints).

    Attributes:
        point_gap_nm: ``(K, n)`` largest gap between the nonlinear free torque and the
            single-point linearisation's along the nominal plan, N m (what
            ``prediction="point"`` would have got wrong).
        correction_nm: ``(K, n)`` largest nonlinear correction the prediction carried,
            N m (how far its linearisations along the plan were from the nonlinear one).
        relinearized: ``(K, Np)`` whether the torque map was relinearised at the start
            of predicted sample i + 1 (the sample of ``predicted_q_rad[:, i]``).
        simulated: ``(K,)`` whether the applied sample was verified by simulating the
            nonlinear closed loop (it came near a bound).
    """

    point_gap_nm: np.ndarray
    correction_nm: np.ndarray
    relinearized: np.ndarray
    simulated: np.ndarray


@dataclass(frozen=True, eq=False)
class RobustTrace:
    """What the robust governor predicted for its uncertainty set at each update (``K``
    updates, ``Np`` predicted samples, ``n`` joints).

    The envelope arrays are over the applied plan's predicted samples i = 0..Np-1
    (sample i: the physics steps from ``predicted_t_s[:, i-1]``, or the update, to
    ``predicted_t_s[:, i]``); the "set" is the nominal model and the member vertices
    still in the rows. They are NaN where an update had no prediction.

    Attributes:
        q_lo_rad: ``(K, Np, n)`` lowest joint angle of any model of the set, rad.
        q_hi_rad: ``(K, Np, n)`` highest joint angle of any model of the set, rad.
        torque_lo_nm: ``(K, Np, n)`` lowest commanded torque of any model of the set, N m.
        torque_hi_nm: ``(K, Np, n)`` highest commanded torque of any model of the set, N m.
        torque_nominal_lo_nm: ``(K, Np, n)`` the nominal model's lowest commanded
            torque, N m.
        torque_nominal_hi_nm: ``(K, Np, n)`` the nominal model's highest commanded
            torque, N m.
        inertia_estimate: ``(K,)`` estimated inertia factor of the plant (1 = nominal).
        payload_estimate_kg: ``(K,)`` estimated payload of the plant, kg.
        members: ``(K,)`` non-negative integer number of vertices still in the rows.
    """

    q_lo_rad: np.ndarray
    q_hi_rad: np.ndarray
    torque_lo_nm: np.ndarray
    torque_hi_nm: np.ndarray
    torque_nominal_lo_nm: np.ndarray
    torque_nominal_hi_nm: np.ndarray
    inertia_estimate: np.ndarray
    payload_estimate_kg: np.ndarray
    members: np.ndarray


#: The envelope fields of :class:`RobustTrace`, each ``(K, Np, n)`` (NaN allowed).
ROBUST_ENVELOPE = (
    "q_lo_rad",
    "q_hi_rad",
    "torque_lo_nm",
    "torque_hi_nm",
    "torque_nominal_lo_nm",
    "torque_nominal_hi_nm",
)


@dataclass(frozen=True, eq=False)
class ArmGeoms:
    """The arm's primitive geoms as MuJoCo places them, at ``F`` frame times.

    ``G`` is the number of geoms drawn. Sizes follow MuJoCo's ``geom_size``: capsule and
    cylinder ``[radius, half-length, -]`` along the geom's z axis, box half-sizes,
    ellipsoid half-axes (a sphere repeats its radius).

    Attributes:
        names: ``G`` geom names (for the scenario text; may be empty strings).
        kinds: ``G`` entries of :data:`GEOM_KINDS`.
        sizes_m: ``(G, 3)`` sizes, m.
        colors: ``(G, 4)`` RGBA in [0, 1].
        t_s: ``(F,)`` frame times, s (non-decreasing).
        positions_m: ``(F, G, 3)`` geom centres in the world frame, m.
        quaternions_xyzw: ``(F, G, 4)`` geom orientations (x, y, z, w).
        skipped: geoms of the model not drawn (meshes, planes, height fields).
    """

    names: list[str]
    kinds: list[str]
    sizes_m: np.ndarray
    colors: np.ndarray
    t_s: np.ndarray
    positions_m: np.ndarray
    quaternions_xyzw: np.ndarray
    skipped: int = 0


@dataclass(frozen=True, eq=False)
class RecordingData:
    """Everything :func:`write_recording` puts into a recording.

    ``T`` is the number of physics steps, ``n`` the number of joints and ``P``
    the number of points of the kinematic chain.

    Attributes:
        scenario: Human-readable scenario name; also used as recording name.
        joint_names: ``n`` unique joint names, e.g. ``["shoulder", "elbow"]``.
        t_s: ``(T,)`` physics-step times, s (non-decreasing).
        q_rad: ``(T, n)`` joint angles, rad.
        q_ref_rad: ``(T, n)`` reference held by the PD layer, rad.
        target_rad: ``(T, n)`` user target, rad.
        tau_cmd_nm: ``(T, n)`` torque commanded by the PD layer, N·m.
        tau_applied_nm: ``(T, n)`` torque actually applied (after saturation), N·m.
        joint_limits_rad: ``(n, 2)`` joint limits ``[lo, hi]``, rad. ``-inf`` /
            ``+inf`` mark an unlimited side (its limit line is then omitted).
        torque_limits_nm: ``(n,)`` symmetric torque limit ``> 0``, N·m; ``+inf``
            means unlimited (limit lines omitted).
        saturated: Whether the plant saturates torque at ``torque_limits_nm``.
        arm_points_m: ``(T, P, 3)`` world positions of the kinematic chain
            (base, each joint origin, ..., tool tip), m; drawn as a line strip.
        governor: Optional trace of the reference governor.
        geoms: Optional geoms of the arm, drawn in 3D as MuJoCo places them.
    """

    scenario: str
    joint_names: list[str]
    t_s: np.ndarray
    q_rad: np.ndarray
    q_ref_rad: np.ndarray
    target_rad: np.ndarray
    tau_cmd_nm: np.ndarray
    tau_applied_nm: np.ndarray
    joint_limits_rad: np.ndarray
    torque_limits_nm: np.ndarray
    saturated: bool
    arm_points_m: np.ndarray
    governor: GovernorTrace | None = None
    geoms: ArmGeoms | None = None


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
    )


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
    return ValidatedRobust(
        envelope=envelope,
        inertia_estimate=inertia,
        payload_estimate_kg=payload,
        members=members.astype(np.int64),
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
