"""The peers' prediction model: the paper's arm (eq. 8) under its PD law (eq. 11).

State x = [q; qdot] (n = 2 joints), PD reference r held over each governor sample, and
qd_ref = qdd_ref = 0 (the governor hands the PD a position only). Per physics step h:

    a    = Kp (r - q) - Kd qdot                         (the PD's acceleration command)
    tau  = M(q) a + N(q, qdot) + fd qdot                (eq. 11 without fs sign(qdot))
    qdot+ = qdot + h a,   q+ = q + h qdot+              (semi-implicit Euler)

with the paper's eq. (8) M(q) = [[p1 + 2 p3 c2, p2 + p3 c2], [p2 + p3 c2, p2]] and
N(q, qdot) = p3 s2 [-(2 qd1 qd2 + qd2^2), qd1^2] (c2 = cos q2, s2 = sin q2). With an
exact model the PD cancels M, N and fd qdot, so qdd = a; the torque is still the full
nonlinear function of (q, qdot, r), and that is what the torque constraint bounds.

Coulomb friction: the plant's ``frictionloss`` and the PD's compensation fs sign(qdot)
cancel, so both are left out (as in refgov's own governor); the torque constraint is
tightened by fs instead: |tau| <= limit (1 - margin) - fs.

Nothing is typed in: p1, p2, p3 come from MuJoCo's ``mj_fullM`` at q2 = 0 and q2 = pi/2
(p1 = M11(pi/2), p2 = M22, p3 = M12(0) - M12(pi/2)), fd and fs from the model's
``dof_damping`` and ``dof_frictionloss``, and :func:`arm_parameters` checks M(q) and
N(q, qdot) = ``qfrc_bias`` against the formulas at random states (a model that is not
the planar 2-link arm of eq. 8 is refused).

Optionally (``implicit_damping``), the state update uses MuJoCo's Euler integrator as
the plant does, damping implicit: qdd = (M + h D)^-1 M a. Off by default (the brief's
model is qdd = a); the peers' summary says which was used.

The CasADi builders import casadi lazily; the numpy part does not need it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from refgov.arm import Arm
from refgov.config import RunConfig, increment_bound, resolve, substeps_per_sample
from refgov.errors import ConfigError, ModelError
from refgov.governor.qp import check_weights

TORQUE_MARGIN = 1e-3
"""Fraction of each torque limit held back (same as refgov's governor)."""

PLAN_FEAS_TOL = 1e-6
"""A returned plan whose re-checked excess (torque / limit, or rad) is above this is a
failure (the margin above is 1e-3 of the limit)."""


@dataclass(frozen=True)
class ArmParameters:
    """What the peers' model reads from the arm.

    Attributes:
        p: (3,) regrouped inertial parameters p1, p2, p3 of eq. (8), kg m^2.
        fd: (2,) viscous friction, N m s. fs: (2,) Coulomb level, N m.
        torque_limit: (2,) symmetric torque limits, N m.
        joint_limits: (2, 2) [lo, hi] rad.
        h: physics step, s.
        fit_error: largest |M - formula|, |N - formula| over the check states.
    """

    p: np.ndarray
    fd: np.ndarray
    fs: np.ndarray
    torque_limit: np.ndarray
    joint_limits: np.ndarray
    h: float
    fit_error: float

    @property
    def torque_bound(self) -> np.ndarray:
        """The model torque bound limit (1 - margin) - fs, N m."""
        return self.torque_limit * (1.0 - TORQUE_MARGIN) - self.fs


def paper_mass(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """M(q) of eq. (8), numpy."""
    c2 = np.cos(q[1])
    m12 = p[1] + p[2] * c2
    return np.array([[p[0] + 2 * p[2] * c2, m12], [m12, p[1]]])


def paper_bias(p: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """N(q, qdot) of eq. (8), numpy."""
    s2 = np.sin(q[1])
    return p[2] * s2 * np.array([-(2 * qd[0] * qd[1] + qd[1] ** 2), qd[0] ** 2])


def arm_parameters(arm: Arm, *, checks: int = 32, seed: int = 0) -> ArmParameters:
    """Read p1, p2, p3 (``mj_fullM``), fd, fs and the limits from ``arm``; check the fit.

    Raises:
        ModelError: the arm is not a planar 2-link arm whose M and N follow eq. (8).
    """
    if arm.n != 2:
        raise ModelError(
            f"the peer governors model the planar 2-link arm of the paper's eq. (8); "
            f"{arm.path} has {arm.n} joints"
        )
    model = arm.new_model()
    data = mujoco.MjData(model)
    mass = np.zeros((model.nv, model.nv))
    dof = arm.dof_ids

    def evaluate(q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        data.qpos[arm.qpos_ids] = q
        data.qvel[:] = 0.0
        data.qvel[dof] = qd
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass)
        return mass[np.ix_(dof, dof)].copy(), data.qfrc_bias[dof].copy()

    m0, _ = evaluate(np.zeros(2), np.zeros(2))
    m90, _ = evaluate(np.array([0.0, np.pi / 2]), np.zeros(2))
    p = np.array([m90[0, 0], m90[1, 1], m0[0, 1] - m90[0, 1]])
    rng = np.random.default_rng(seed)
    err = 0.0
    for _ in range(checks):
        q = rng.uniform(-np.pi, np.pi, 2)
        qd = rng.uniform(-5.0, 5.0, 2)
        m, bias = evaluate(q, qd)
        scale_m = max(1.0, float(np.abs(m).max()))
        scale_n = max(1.0, float(np.abs(bias).max()))
        err = max(
            err,
            float(np.abs(m - paper_mass(p, q)).max()) / scale_m,
            float(np.abs(bias - paper_bias(p, q, qd)).max()) / scale_n,
        )
    if err > 1e-8:
        raise ModelError(
            f"{arm.path}: M(q) / qfrc_bias do not follow the paper's eq. (8) with "
            f"p = {p.tolist()} (relative misfit {err:.2e}); the peer governors need the "
            "planar 2-link arm"
        )
    bound = arm.torque_limits_nm * (1.0 - TORQUE_MARGIN) - arm.coulomb_nm
    if np.any(bound <= 0):
        raise ConfigError(
            f"torque limits {arm.torque_limits_nm.tolist()} N m do not exceed the Coulomb "
            f"levels {arm.coulomb_nm.tolist()} N m"
        )
    return ArmParameters(
        p=p,
        fd=arm.viscous_nms.copy(),
        fs=arm.coulomb_nm.copy(),
        torque_limit=arm.torque_limits_nm.copy(),
        joint_limits=arm.joint_limits_rad.copy(),
        h=float(arm.timestep_s),
        fit_error=err,
    )


@dataclass(frozen=True)
class PeerSettings:
    """The problem both peers solve (refgov's governor settings, from a RunConfig).

    Attributes:
        sample_time_s: Ts. substeps: m = Ts / h physics steps per sample.
        horizon: Np samples. control_horizon: Nu increments (r held after Nu).
        psi, lam: (n,) weights on tracking error (per sample) and on increments.
        max_increment_rad: |dr_p| <= this: the same bound as refgov's governor
            (:func:`refgov.governor.increment_bound`).
        kp, kd: (n,) PD gains assumed by the model.
        implicit_damping: state update with MuJoCo's implicit damping (see module doc).
        joint_rows: where the joint limits are imposed: ``"physics"`` (after every physics
            step of the horizon) or ``"sample"`` (at the Np samples only).
        max_iter: iteration cap of the NLP solver.
    """

    sample_time_s: float
    substeps: int
    horizon: int
    control_horizon: int
    psi: np.ndarray
    lam: np.ndarray
    max_increment_rad: float
    kp: np.ndarray
    kd: np.ndarray
    implicit_damping: bool = False
    joint_rows: str = "physics"
    max_iter: int = 200

    def __post_init__(self) -> None:
        if self.joint_rows not in ("physics", "sample"):
            raise ConfigError(
                f"joint_rows {self.joint_rows!r}: expected 'physics' (every physics step) "
                "or 'sample' (every governor sample)"
            )

    @classmethod
    def from_config(cls, config: RunConfig, arm: Arm) -> PeerSettings:
        # the same checks as refgov's own runs: joint counts, Ts a whole number of steps
        config = resolve(config, arm)
        substeps = substeps_per_sample(config, arm)
        check_weights(config.psi or (), config.lam or ())  # resolved: never None
        extra = dict(config.extra or {})
        return cls(
            sample_time_s=float(config.sample_time_s),
            substeps=substeps,
            horizon=int(config.horizon),
            control_horizon=int(config.control_horizon),
            psi=np.asarray(config.psi, dtype=float),
            lam=np.asarray(config.lam, dtype=float),
            max_increment_rad=increment_bound(config),
            kp=np.asarray(config.kp, dtype=float),
            kd=np.asarray(config.kd, dtype=float),
            implicit_damping=bool(extra.get("peer_implicit_damping", False)),
            joint_rows=str(extra.get("peer_joint_rows", "physics")),
            max_iter=int(extra.get("peer_max_iter", 200)),
        )


# ---------------------------------------------------------------- numpy reference model
def simulate_numpy(
    par: ArmParameters,
    s: PeerSettings,
    x0: np.ndarray,
    r: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain-numpy rollout of the model (for checks): r is (Np, n) held per sample.

    Returns (X (Np+1, 4) at the samples, tau (Np*m, 2) at the start of each physics
    step, q (Np*m, 2) after each physics step).
    """
    h, m = par.h, s.substeps
    q, qd = x0[:2].astype(float).copy(), x0[2:].astype(float).copy()
    X = [np.concatenate([q, qd])]
    taus, qs = [], []
    damp = np.diag(par.fd)
    for ri in r:
        for _ in range(m):
            a = s.kp * (ri - q) - s.kd * qd
            mass = paper_mass(par.p, q)
            taus.append(mass @ a + paper_bias(par.p, q, qd) + par.fd * qd)
            if s.implicit_damping:
                a = np.linalg.solve(mass + h * damp, mass @ a)
            qd = qd + h * a
            q = q + h * qd
            qs.append(q.copy())
        X.append(np.concatenate([q, qd]))
    return np.asarray(X), np.asarray(taus), np.asarray(qs)


# ---------------------------------------------------------------- CasADi model
def import_casadi() -> Any:
    """casadi, or a ConfigError naming the extra to install."""
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - exercised without casadi only
        raise ConfigError(
            "the peer governors need casadi: install the peers extra: pip install -e '.[peers]'"
        ) from exc
    return casadi


def sample_function(
    par: ArmParameters, s: PeerSettings, options: dict[str, Any] | None = None
) -> Any:
    """CasADi Function F(x (4), r (2)) -> (x_next (4), tau (2, m), q (2, m)).

    One governor sample: m physics steps of the closed loop with r held, unrolled in SX.
    tau[:, j] is the PD torque at the start of physics step j (j = 0..m-1), q[:, j] the
    joint angles after it.
    """
    ca = import_casadi()
    x = ca.SX.sym("x", 4)
    r = ca.SX.sym("r", 2)
    p1, p2, p3 = (float(v) for v in par.p)
    fd = [float(v) for v in par.fd]
    kp = [float(v) for v in s.kp]
    kd = [float(v) for v in s.kd]
    h = par.h
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    taus, qs = [], []
    for _ in range(s.substeps):
        a1 = kp[0] * (r[0] - q1) - kd[0] * w1
        a2 = kp[1] * (r[1] - q2) - kd[1] * w2
        c2, s2 = ca.cos(q2), ca.sin(q2)
        m11 = p1 + 2 * p3 * c2
        m12 = p2 + p3 * c2
        m22 = p2
        n1 = -p3 * s2 * (2 * w1 * w2 + w2 * w2)
        n2 = p3 * s2 * w1 * w1
        taus.append(
            ca.vertcat(m11 * a1 + m12 * a2 + n1 + fd[0] * w1, m12 * a1 + m22 * a2 + n2 + fd[1] * w2)
        )
        if s.implicit_damping:
            # (M + h D) qdd = M a, solved in closed form for 2x2
            b1 = m11 * a1 + m12 * a2
            b2 = m12 * a1 + m22 * a2
            e11, e22 = m11 + h * fd[0], m22 + h * fd[1]
            det = e11 * e22 - m12 * m12
            a1, a2 = (e22 * b1 - m12 * b2) / det, (e11 * b2 - m12 * b1) / det
        w1 = w1 + h * a1
        w2 = w2 + h * a2
        q1 = q1 + h * w1
        q2 = q2 + h * w2
        qs.append(ca.vertcat(q1, q2))
    return ca.Function(
        "sample",
        [x, r],
        [ca.vertcat(q1, q2, w1, w2), ca.horzcat(*taus), ca.horzcat(*qs)],
        ["x", "r"],
        ["x_next", "tau", "q"],
        dict(options or {}),
    )


def references_mx(ca: Any, r_prev: Any, dr: Any, horizon: int) -> Any:
    """r_i = r_prev + sum_{p <= min(i, Nu-1)} dr_p, i = 0..Np-1, as an (n, Np) matrix."""
    nu = dr.shape[1]
    cum = []
    acc = r_prev
    for p in range(nu):
        acc = acc + dr[:, p]
        cum.append(acc)
    return ca.horzcat(*[cum[min(i, nu - 1)] for i in range(horizon)])
