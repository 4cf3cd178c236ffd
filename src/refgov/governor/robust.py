"""The uncertainty set inside the governor: :class:`RobustModels`.

With ``robust`` set (:class:`refgov.governor.uncertainty.UncertaintySet`) the governor
keeps its rows for every corner of the set as well as for the nominal model: each corner
is a :class:`Vertex`, that plant under the governor's PD law, with its own linearisation
and its own nonlinear sample check. :class:`RobustModels` holds them and what the
governor asks of them each step:

- which vertices keep rows (:meth:`RobustModels.update_members`, from the estimate of
  the plant, :class:`refgov.governor.uncertainty.PlantEstimate`; MEMBER_FITS,
  MEMBER_SHARE), and which of those the "likely" stage keeps hard
  (:meth:`RobustModels.likely`, LIKELY_SHARE);
- every vertex's prediction (:meth:`RobustModels.vertex_predictions`), the nominal and
  the member vertices seen as one model (:meth:`RobustModels.view`), and the check of
  each member's first samples (VERTEX_SAMPLES) on its nonlinear plant
  (:meth:`RobustModels.verify_vertices`);
- what the cost takes from the set: the vertex it predicts with
  (:meth:`RobustModels.cost_vertex`), the desired angles within the rows
  (:meth:`RobustModels.admissible`) and the plan's continuity (PLAN_CONTINUITY,
  :meth:`RobustModels.continuity`);
- the measurement noise's tightening of the rows (:func:`shrink`), and what the
  recording shows (:meth:`RobustModels.record`, :meth:`RobustModels.envelope`).

The governor owns one (``Governor.robust_models``) when its set has corners other than
the nominal; None for the nominal governor.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from refgov.arm import Arm, varied_arm
from refgov.governor.constraints import JOINT_MARGIN_RAD
from refgov.governor.free_response import RELINEARIZE_Q_RAD
from refgov.governor.linearization import Linearization, Linearizer
from refgov.governor.prediction import Prediction, predict
from refgov.governor.settings import GovernorSettings
from refgov.governor.simulate import SampleSimulator
from refgov.governor.uncertainty import SIGMAS, MultiPrediction, PlantEstimate
from refgov.pd import PDGains, PDMode

LIKELY_SHARE = 0.2
"""The "likely" stage keeps hard the rows of the models the estimate weighs at least this
share of its heaviest weight (:data:`refgov.governor.fallback.ROBUST_STAGES`)."""

PLAN_CONTINUITY = 20.0
"""While vertices keep rows, the cost also weighs the change from the previous plan (one
sample on) by this many times lambda^2. Re-planned from scratch each sample, the plan
flips between mirror images near a limit whose vertex rows bound it (a period-2 cycle
short of the limit); a much larger weight slows the approach (see M-053)."""

VERTEX_SAMPLES = 2
"""Samples of each member vertex checked on its plant's nonlinear closed loop, from the
applied one, while the arm moves (the nominal free response is not the linearisation's)
or the plan moves a reference by more than RELINEARIZE_Q_RAD; else the applied one only
(:meth:`RobustModels.verify_vertices`). The moves' effect on a vertex is linearised at
the current state: from rest it cannot see the centrifugal reaction of a fast elbow
swing on the heavy plant's shoulder, which the check of the next sample catches
(see M-052; the number of samples: M-051)."""

AHEAD_CHECKS = 2
"""Verifications per step whose later vertex samples (after the applied one) may force
a re-solve."""

MEMBER_FITS = 3
MEMBER_SHARE = 0.05
"""A vertex keeps its rows while the estimate weighs it at least this share of its
heaviest weight, once it has fitted MEMBER_FITS informative samples
(:meth:`RobustModels.update_members`)."""


Envelope = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]
"""One step's predicted outputs over the set (:meth:`RobustModels.envelope`): the lowest
and highest angle, the lowest and highest torque, the nominal's lowest and highest torque
(Np, n) each, and the member count."""


@dataclass
class Vertex:
    """A corner of the uncertainty set: that plant under the governor's PD law."""

    inertia: float
    payload_kg: float
    plant: Arm
    linearizer: Linearizer
    check: SampleSimulator
    simulations: int = 0


def build_vertices(
    arm: Arm, kp: np.ndarray, kd: np.ndarray, settings: GovernorSettings
) -> list[Vertex]:
    """The uncertainty set's corners as plants under this governor's PD law."""
    s = settings
    if s.robust is None:
        return []
    out = []
    gains = PDGains(kp, kd)
    for inertia, payload in s.robust.vertices():
        plant = varied_arm(arm, inertia_scale=inertia, payload_kg=payload)
        out.append(
            Vertex(
                inertia=inertia,
                payload_kg=payload,
                plant=plant,
                linearizer=Linearizer(arm, kp, kd, plant=plant),
                check=SampleSimulator(
                    arm, gains, PDMode(s.pd_mode), s.coulomb_deadband_rad_s, plant=plant
                ),
            )
        )
    return out


def shrink(noise: np.ndarray, lin: Linearization, models: int) -> np.ndarray | None:
    """Per output channel (every model's), how far the measurement noise can move
    the predicted outputs: SIGMAS standard deviations on the measured angles, and
    through the torque map's state Jacobian on the torques; None without noise.

    ``noise`` (nx,): SIGMAS standard deviations on [q; qdot]; ``models``: how many
    models the rows are over (the nominal and the member vertices)."""
    if not noise.any():
        return None
    n = noise.shape[0] // 2
    one = np.concatenate((noise[:n], np.dot(np.abs(lin.T_x), noise)))
    return np.tile(one, models)


@dataclass(eq=False)
class RobustModels:
    """The uncertainty set's vertices inside the governor and their state between and
    within steps (see the module docstring).

    Attributes:
        arm: the nominal arm (the governor's).
        vertices: the set's corners.
        noise: (nx,) SIGMAS standard deviations of the measurement noise on [q; qdot]
            (the governor's array).
        members: the vertices whose rows the QP keeps (indices into ``vertices``).
        estimate: where in the set the plant is.
        member_log: (t_s, members) each time the members changed.
        estimate_log, robust_log: per step, the estimate's weights and
            :meth:`envelope`.
        multi: this step's nominal and member vertex predictions as one model.
        hard: the "likely" stage's hard models (None in the other stages).
        vertex_linear: this step's prediction of every vertex.
        x_pred_models: every model's one-sample prediction of the next state.
    """

    arm: Arm
    vertices: list[Vertex]
    noise: np.ndarray
    members: tuple[int, ...] = field(init=False)
    estimate: PlantEstimate = field(init=False)
    member_log: list[tuple[float, tuple[int, ...]]] = field(init=False, default_factory=list)
    estimate_log: list[np.ndarray] = field(init=False, default_factory=list)
    robust_log: list[Envelope] = field(init=False, default_factory=list)
    multi: MultiPrediction | None = field(init=False, default=None)
    hard: np.ndarray | None = field(init=False, default=None)
    vertex_linear: list[Prediction] = field(init=False, default_factory=list)
    x_pred_models: np.ndarray | None = field(init=False, default=None)
    ahead_checks: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.members = tuple(range(len(self.vertices)))
        self.estimate = PlantEstimate.nominal(1 + len(self.vertices))

    @classmethod
    def build(
        cls,
        arm: Arm,
        kp: np.ndarray,
        kd: np.ndarray,
        settings: GovernorSettings,
        noise: np.ndarray,
    ) -> RobustModels | None:
        """The models of ``settings.robust``; None for the nominal governor (no set, or
        a set whose only corner is the nominal)."""
        vertices = build_vertices(arm, kp, kd, settings)
        return cls(arm, vertices, noise) if vertices else None

    # ------------------------------------------------------------ the plant estimate
    def observe(self, x: np.ndarray, sample_time_s: float, t_s: float) -> bool:
        """Fit the estimate to the measured state ``x`` against last step's one-sample
        predictions, then :meth:`update_members`; True when the members changed (the
        governor's rows must follow)."""
        if self.x_pred_models is None:
            return False
        self.estimate.update(x, self.x_pred_models, self.noise / SIGMAS, sample_time_s)
        return self.update_members(t_s)

    def update_members(self, t_s: float) -> bool:
        """Which vertices the rows keep: all of them until the estimate has fitted
        MEMBER_FITS informative samples, then those it weighs at least MEMBER_SHARE of its
        heaviest weight. A vertex the measured motion rules out keeps no rows: from a
        state the real plant reached its prediction may make every plan look unsafe, and
        hold the arm in a cycle short of its target (see M-054).

        True when the members changed."""
        estimate = self.estimate
        if estimate.fits < MEMBER_FITS:
            return False
        w = estimate.weights
        keep = tuple(k for k in range(len(self.vertices)) if w[k + 1] >= MEMBER_SHARE * w.max())
        if keep != self.members:
            self.members = keep
            self.member_log.append((t_s, keep))
            return True
        return False

    def likely(self) -> np.ndarray:
        """(1 + members,) bool: the models of the view the estimate of the plant weighs
        at least :data:`LIKELY_SHARE` of the heaviest weight."""
        w = self.estimate.weights[[0, *(1 + k for k in self.members)]]
        return w >= LIKELY_SHARE * w.max()

    # ------------------------------------------------------------ the predictions
    def vertex_predictions(
        self,
        prediction: Prediction,
        x: np.ndarray,
        z_nominal: np.ndarray,
        r_prev: np.ndarray,
        v: np.ndarray,
        substeps: int,
        settings: GovernorSettings,
    ) -> MultiPrediction:
        """Every vertex's prediction from the measured state, with the nominal's
        nonlinear torque corrections along the nominal plan (their PD law is the same:
        what differs is the plant that answers it)."""
        s = settings
        n = self.arm.n
        offset = None
        if prediction.offset is not None or prediction.H2s is not None:
            # the nominal's torque along z° with its corrections, less its single map's
            xa = prediction.augmented(z_nominal)
            single = np.dot(prediction.H2, xa[:, : prediction.horizon]).reshape(
                prediction.substeps, 2 * n, prediction.horizon
            )
            offset = prediction.outputs_by_step(z_nominal, xa) - single
            offset[:, :n, :] = 0.0
        models = [prediction]
        for vertex in self.vertices:
            lin_v = vertex.linearizer.linearize(x, r_prev)
            p_v = predict(
                lin_v,
                x0=x,
                r_prev=r_prev,
                v=v,
                substeps=substeps,
                horizon=s.horizon,
                control_horizon=s.control_horizon,
            )
            p_v.offset = None if offset is None else offset.copy()
            models.append(p_v)
        self.vertex_linear = models[1:]
        self.ahead_checks = 0
        return MultiPrediction([prediction, *(models[1 + k] for k in self.members)])

    def view(self, prediction: Prediction) -> Prediction | MultiPrediction:
        """What the working set and the screening see: the nominal and the member
        vertex models as one (:class:`MultiPrediction`), when ``prediction`` is this
        step's nominal; else ``prediction``."""
        multi = self.multi
        return multi if multi is not None and multi.models[0] is prediction else prediction

    def verify_vertices(
        self,
        z: np.ndarray,
        skip_first: bool,
        near_bounds: Callable[[np.ndarray, int], bool],
        sample_excess: Callable[..., float],
    ) -> float:
        """The first VERTEX_SAMPLES samples of every member vertex model along plan
        ``z``, simulated up to the last that nears a bound (that plant under the PD law);
        its outputs corrected to the simulation's, the later samples started where it
        ends, and the largest excess over the rows (beyond the applied sample's room)
        returned: of the applied sample always, of the later ones in the step's first
        AHEAD_CHECKS verifications (their corrections are linearised about ``z`` and
        need not converge over re-solves).

        ``near_bounds`` and ``sample_excess`` are the governor's
        (:meth:`refgov.governor.verify.PlanVerifier.near_bounds`, ``.sample_excess``)."""
        multi = self.multi
        if multi is None:
            return -np.inf
        n, m = self.arm.n, multi.substeps
        nx = 2 * n
        worst = -np.inf
        ahead = self.ahead_checks < AHEAD_CHECKS
        # the arm moves (the nominal's free response is not its linearisation's), or the
        # plan moves it: the later samples may be far from linear
        moving = not multi.models[0].linear_enough or float(np.abs(z).max()) > RELINEARIZE_Q_RAD
        members = [self.vertices[k] for k in self.members]
        for model, (vertex, p_v) in enumerate(zip(members, multi.models[1:], strict=True), start=1):
            xa = p_v.augmented(z)
            count = min(VERTEX_SAMPLES if moving else 1, p_v.horizon)
            Y = p_v.outputs_by_step(z, xa)[:, :, :count]  # (m, ny, count)
            near = [i for i in range(count) if near_bounds(Y[:, :, i], i + 1)]
            if not near:
                continue
            last = near[-1] + 1
            q_sim, _, tau_sim, x_end = vertex.check.simulate(
                xa[:nx, 0], xa[nx : nx + n, :last].T, m
            )
            vertex.simulations += last
            sim = np.concatenate((q_sim, tau_sim), axis=1).reshape(last, m, nx)
            correction = sim.transpose(1, 2, 0) - Y[:, :, :last]
            if p_v.offset is None:
                p_v.offset = np.zeros((m, nx, p_v.horizon))
            p_v.offset[:, :, :last] += correction
            p_v.shift_free(last, x_end - xa[:nx, last])
            hard = self.hard
            if hard is None or hard[model]:  # a soft model's rows may be passed
                y = Y[:, :, :last] + correction
                worst = max(worst, sample_excess(y[:, :, 0], skip_first))
                if ahead:
                    for i in range(1, last):
                        later = sample_excess(y[:, :, i], False, current=False, share=0.5)
                        worst = max(worst, later)
        if ahead:
            self.ahead_checks += 1
        return worst

    # ------------------------------------------------------------ the cost
    def cost_vertex(self) -> int | None:
        """The member vertex the cost predicts with: the lightest (inertia, then payload),
        if lighter than the nominal (1, 0); None for the nominal.

        The paper's MPC (light lambda) tolerates a plant heavier than its model but not a
        lighter one, on which it falls into a period-2 cycle; a cost on a blend of the
        models fitted to the motion, though close to the plant, can still cycle where the
        elbow's share comes out heavy. The lightest member costs little IAE on the
        nominal plant (see M-007).
        """
        if not self.members:
            return None
        k = min(self.members, key=lambda v: (self.vertices[v].inertia, self.vertices[v].payload_kg))
        lighter = (self.vertices[k].inertia, self.vertices[k].payload_kg) < (1.0, 0.0)
        return k if lighter else None

    def cost_rows(self, prediction: Prediction) -> tuple[np.ndarray, np.ndarray] | None:
        """The angle rows the tracking cost uses instead of the nominal ``prediction``'s:
        those of :meth:`cost_vertex`, or None (the nominal's own)."""
        light = self.cost_vertex()
        if light is None or self.multi is None or self.multi.models[0] is not prediction:
            return None
        return self.vertex_linear[light].angle_rows()

    def continuity(
        self,
        P: np.ndarray,
        q: np.ndarray,
        nz: int,
        lam2: np.ndarray,
        shifted: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The cost (P, q) plus PLAN_CONTINUITY lambda^2 |z - z_shifted|^2 / 2, the
        previous plan one sample on being ``shifted`` (none: the weight on z alone);
        ``lam2`` the cost's lambda^2 per move, ``nz`` the number of moves."""
        lam2 = PLAN_CONTINUITY * lam2
        P = P.copy()
        P.flat[:: nz + 1] += lam2
        return P, (q if shifted is None else q - lam2 * shifted)

    def admissible(self, q_des: np.ndarray) -> np.ndarray:
        """The desired angles (Np+1, n) within the joint rows' bounds (limits less the
        back-off and the noise's tightening): under an uncertainty set a target beyond a
        limit makes the cost pull the models' joint rows taut and the plan alternate
        between their faces, a period-2 cycle short of the limit (see M-055)."""
        lo, hi = self.arm.joint_limits_rad[:, 0], self.arm.joint_limits_rad[:, 1]
        back = JOINT_MARGIN_RAD + self.noise[: self.arm.n]
        return np.clip(q_des, lo + back, hi - back)

    # ------------------------------------------------------------ the record
    def record(self, xa: np.ndarray, z: np.ndarray, finite: bool, horizon: int) -> None:
        """After a step applied plan ``z`` (the nominal's ``xa``): every model's
        one-sample prediction for the next step's estimate (none after a non-finite
        prediction), and the step's estimate and :meth:`envelope` for the recording."""
        n = self.arm.n
        self.x_pred_models = (
            np.asarray([xa[: 2 * n, 1], *(p.augmented(z)[: 2 * n, 1] for p in self.vertex_linear)])
            if self.multi is not None and finite
            else None
        )
        self.estimate_log.append(self.estimate.weights.copy())
        self.robust_log.append(self.envelope(z, horizon))

    def record_held(self, horizon: int) -> None:
        """After a step applied the certified plan one sample on, no plan of its own:
        no one-sample predictions for the next estimate, the estimate, no envelope."""
        self.x_pred_models = None
        self.estimate_log.append(self.estimate.weights.copy())
        nan = np.full((horizon, self.arm.n), np.nan)
        self.robust_log.append((nan, nan, nan, nan, nan, nan, len(self.members)))

    def envelope(self, z: np.ndarray, horizon: int) -> Envelope:
        """The applied plan's predicted outputs over the set, per predicted sample i
        (Np, n) each: the lowest and highest angle and commanded torque of any model in
        the rows (the nominal and the member vertices) over the sample's physics steps,
        then the nominal's own lowest and highest torque; and the members' count (for
        the recording)."""
        multi = self.multi
        n = self.arm.n
        Y = multi.outputs_by_step(z) if multi is not None else None
        if Y is None:
            nan = np.full((horizon, n), np.nan)
            return nan, nan, nan, nan, nan, nan, 0
        models = Y.shape[1] // (2 * n)
        per = Y.reshape(Y.shape[0], models, 2 * n, Y.shape[2])  # (m, S, ny, Np)
        lo, hi = per.min(axis=(0, 1)).T, per.max(axis=(0, 1)).T  # (Np, ny)
        nom_lo, nom_hi = per[:, 0].min(axis=0).T, per[:, 0].max(axis=0).T
        return (
            lo[:, :n],
            hi[:, :n],
            lo[:, n:],
            hi[:, n:],
            nom_lo[:, n:],
            nom_hi[:, n:],
            len(self.members),
        )


def model_view(robust: RobustModels | None, prediction: Prediction) -> Prediction | MultiPrediction:
    """What the working set and the screening see: with an uncertainty set the nominal
    and member vertex models as one (:meth:`RobustModels.view`), else ``prediction``."""
    return prediction if robust is None else robust.view(prediction)
