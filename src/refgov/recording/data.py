"""What a recording holds: :class:`RecordingData`, :class:`GovernorTrace` (with its
optional :class:`NslTrace` and :class:`RobustTrace`), :class:`ArmGeoms`, and
:class:`RecordingError`.

Their validation is :mod:`refgov.recording.validation`. Imports no other module of the
package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from refgov.errors import RefgovError

#: Joint names that would collide with fixed entity paths under ``governor/``
#: (``governor/<name>/reference``) or ``governor/prediction/`` (``.../frame``).
RESERVED_JOINT_NAMES = frozenset(
    {"prediction", "active_constraints", "fallbacks", "fallback_marker", "frame", "nsl", "robust"}
)

#: The kinds of constraint row in :attr:`GovernorTrace.active_rows` (axis 2): the joint
#: angle, the PD's commanded torque, the increment box on the reference moves.
ACTIVE_KINDS = ("angle", "torque", "increment")

#: The sides of a row in :attr:`GovernorTrace.active_rows` (axis 3).
ACTIVE_SIDES = ("lower", "upper")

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
        active_rows: ``(K, n, 3, 2)`` non-negative integers or None: the active rows of
            each update by joint, by kind (:data:`ACTIVE_KINDS`: angle, torque, increment)
            and by side (:data:`ACTIVE_SIDES`: lower, upper), summed over the predicted
            samples, physics steps and models; summed over joints, kinds and sides they
            are ``active_constraints``. None: only the count is recorded.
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
    active_rows: np.ndarray | None = None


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
        coulomb_nm: ``(n,)`` or None: the PD's Coulomb compensation level fs (N m, >= 0),
            which the predicted torques leave out (the torque rows are tightened by it
            instead): the commanded torque is the predicted one plus fs sign(qdot).
        noise_torque_nm: ``(K, n)`` or None: how far the measurement noise can move each
            update's predicted torque (N m, >= 0; the noise's tightening of the torque
            rows): the prediction starts from the measured state, the PD from the true one.

    With ``coulomb_nm`` and ``noise_torque_nm`` the recording draws the torque envelope
    widened by both: the band the rows keep the commanded torque in.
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
    coulomb_nm: np.ndarray | None = None
    noise_torque_nm: np.ndarray | None = None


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
        run_settings: Lines (markdown, one list item each) the scenario text lists about
            the run's settings: the plant against the controller's model, the uncertainty
            set, the measurement noise.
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
    run_settings: tuple[str, ...] = ()
