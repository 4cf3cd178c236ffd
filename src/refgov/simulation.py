"""Run a scenario end to end: the Python API that ``refgov run`` is a thin layer over.

>>> from refgov.simulation import RunConfig, run
>>> result = run(RunConfig("pd-unconstrained", duration_s=1.0))
>>> result.metrics["peak_commanded_torque_nm"]   # doctest: +SKIP

Timing: the physics step h comes from the model (1 ms for the paper's arm). The layer
above the PD (the desired trajectory, or the governor) updates the PD's reference every
``sample_time_s`` = Ts (0.05 s) and the PD holds it in between. Row k of every array is
the state at t_k = k h, the torque commanded for the step [t_k, t_k + h] and the
reference held during it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from refgov.arm import Arm, limited_arm, load_arm, varied_arm
from refgov.baselines.explicit_governor import check_config as check_erg
from refgov.collision import CollisionPairs, ContactMonitor
from refgov.config import RunConfig, resolve, substeps_per_sample
from refgov.defaults import PAPER_INITIAL_RAD, PAPER_TARGET_RAD
from refgov.errors import ConfigError
from refgov.governor.constraints import JOINT_MARGIN_RAD
from refgov.governor.solver import check_solver
from refgov.limits import require_limits
from refgov.metrics import compute_metrics, exceeded
from refgov.pd import COULOMB_DEADBAND_RAD_S, PDGains, PDLayer, PDMode
from refgov.plant import Plant, control_callback
from refgov.reference import Quintic, Reference, Step
from refgov.supervisors import (
    Supervisor,
    SupervisorFactory,
    TrajectorySupervisor,
    build_supervisor,
)
from refgov.validation import check_clear_start, check_integrator, check_start

__all__ = [
    "PAPER_INITIAL_RAD",
    "PAPER_TARGET_RAD",
    "RunConfig",
    "RunResult",
    "Supervisor",
    "SupervisorFactory",
    "TrajectorySupervisor",
    "run",
    "validate",
]


@dataclass
class RunResult:
    """A finished run: per-physics-step arrays (SI units), metrics and provenance.

    Arrays (row k at t_k = k h): ``t`` (T,), and (T, n): ``q``, ``qd``, ``q_ref``,
    ``tau_cmd`` (PD output), ``tau_applied`` (the actuator torque MuJoCo applied to each
    joint, ``qfrc_actuator``: after every clamp), ``target`` (q_d(t)).
    """

    config: RunConfig
    arm: Arm
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_ref: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    target: np.ndarray
    metrics: dict[str, Any]
    supervisor: Any = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The ``trajectory.npz`` contract."""
        return {
            "t": self.t,
            "q": self.q,
            "qd": self.qd,
            "q_ref": self.q_ref,
            "tau_cmd": self.tau_cmd,
            "tau_applied": self.tau_applied,
            "target": self.target,
        }


def _reference(config: RunConfig, n: int) -> Reference:
    goal = np.asarray(config.target_rad)
    initial = np.asarray(config.initial_rad)
    for name, vec in (("target", goal), ("initial", initial)):
        if vec.size != n:
            raise ConfigError(
                f"{name} {vec.tolist()} has {vec.size} angles: expected {n} (one per joint)"
            )
    if config.reference == "quintic":
        return Quintic(initial, goal, config.quintic_time_s)
    return Step(initial, goal)


def validate(config: RunConfig, arm: Arm) -> tuple[Reference, int, int]:
    """Check ``config`` against ``arm``; returns (reference, substeps per Ts, steps).

    The arm's defaults are resolved first (:func:`refgov.config.resolve`).

    Raises:
        ConfigError: a vector has the wrong joint count, the keyframe is unknown, the
            start is beyond an enforced joint limit, a joint has no torque limit (or the
            run's ``torque_limit_nm`` is looser than the model's), Ts is not a whole
            number of physics steps, the run is shorter than two steps, or the governor's
            settings do not fit the arm (including an integrator it cannot linearise; the
            ERG's settings).
    """
    arm = limited_arm(arm, config.torque_limit_nm)
    require_limits(arm.joint_names, arm.torque_limits_nm, arm.path.name)
    config = resolve(config, arm)
    reference = _reference(config, arm.n)
    check_start(arm, config.initial_rad or ())
    substeps = substeps_per_sample(config, arm)
    steps = round(config.duration_s / arm.timestep_s)
    if steps < 2:
        raise ConfigError(f"duration {config.duration_s} s: expected at least two physics steps")
    if config.scenario_spec.governor == "erg":
        check_erg(config)
    elif config.scenario_spec.governor is not None:
        check_solver(config.solver)
        check_integrator(arm)
        if config.scenario_spec.governor == "constrained" and config.collision_constraints:
            check_clear_start(CollisionPairs(arm), np.asarray(config.initial_rad))
    return reference, substeps, steps


def run(
    config: RunConfig,
    arm: Arm | None = None,
    *,
    supervisor: SupervisorFactory | None = None,
    label: str | None = None,
) -> RunResult:
    """Simulate ``config`` and return the arrays and metrics (writes no file).

    Args:
        config: the settings (the arm's defaults are resolved first; the result carries
            the resolved config).
        arm: the nominal arm (compiled from ``config.model`` when None). The PD layer and
            the governor use it; the plant is the same arm unless ``config`` varies it.
        supervisor: build a different layer above the PD (e.g. a baseline governor)
            instead of the scenario's own; it is called as ``factory(config, arm, ref)``.
        label: the method's name in ``metrics.json`` (``method``); default the scenario.
    """
    arm = arm if arm is not None else load_arm(config.model)
    arm = limited_arm(arm, config.torque_limit_nm)
    n = arm.n
    config = resolve(config, arm)
    reference, n_sub, steps = validate(config, arm)
    spec = config.scenario_spec
    h = arm.timestep_s
    varied = config.plant_inertia_scale != 1.0 or config.payload_kg > 0
    plant_arm = (
        varied_arm(arm, inertia_scale=config.plant_inertia_scale, payload_kg=config.payload_kg)
        if varied
        else arm
    )
    rng = np.random.default_rng(config.seed)
    noisy = config.noise_q_rad > 0 or config.noise_qd_rad_s > 0

    plant = Plant(
        plant_arm,
        saturate=spec.saturate,
        initial_rad=np.asarray(config.initial_rad),
        controller_arm=arm if varied else None,
    )
    pd = PDLayer(
        arm,
        PDGains(np.array(config.kp), np.array(config.kd)),
        PDMode(config.pd_mode),
        coulomb_deadband=float(config.extra.get("coulomb_deadband_rad_s", COULOMB_DEADBAND_RAD_S)),
    )
    layer = (
        supervisor(config, arm, reference)
        if supervisor is not None
        else build_supervisor(config, arm, reference)
    )

    t = np.arange(steps) * h
    q = np.empty((steps, n))
    qd = np.empty((steps, n))
    q_ref = np.empty((steps, n))
    tau_cmd = np.empty((steps, n))
    tau_applied = np.empty((steps, n))
    data = plant.data
    diverged_at: int | None = None
    qpos_ids, dof_ids = arm.qpos_ids, arm.dof_ids

    wall0 = time.perf_counter()
    model = plant.model
    # the usual layout (every DoF an actuated joint, in order) needs no index arrays
    contiguous = bool(
        np.array_equal(qpos_ids, np.arange(n))
        and np.array_equal(dof_ids, np.arange(n))
        and model.nq == model.nv == n
    )
    # MjData fields are live views: take them once (the rows below copy their values).
    # The applied torque is qfrc_actuator, the actuator force on each joint after every
    # clamp MuJoCo applies (actuator_force does not show a joint's actuatorfrcrange).
    qpos_v, qvel_v, force_v = data.qpos, data.qvel, data.qfrc_actuator
    pairs = CollisionPairs(plant_arm)
    monitor = ContactMonitor(pairs, plant.model, data) if len(pairs) else None
    with control_callback(plant.pd_callback(pd)):
        for k in range(steps):
            tk = k * h
            if contiguous:
                q[k] = qpos_v
                qd[k] = qvel_v
            else:
                q[k] = data.qpos[qpos_ids]
                qd[k] = data.qvel[dof_ids]
            if k % n_sub == 0:
                qm, qdm = q[k].copy(), qd[k].copy()
                if noisy:
                    qm += rng.normal(0.0, config.noise_q_rad, n)
                    qdm += rng.normal(0.0, config.noise_qd_rad_s, n)
                pd.set_reference(*layer.update(tk, qm, qdm))
                q_ref[k : k + n_sub] = pd.q_ref  # held until the next update
            plant.step()
            if monitor is not None:
                monitor.observe()
            tau_cmd[k] = pd.last_torque
            tau_applied[k] = force_v if contiguous else force_v[dof_ids]
            if data.time < tk:
                # MuJoCo resets a diverged simulation (bad qacc/ctrl): time goes back to 0.
                diverged_at = k
                break
    wall = time.perf_counter() - wall0
    if diverged_at is not None:
        steps = diverged_at + 1
        t, q, qd, q_ref = t[:steps], q[:steps], qd[:steps], q_ref[:steps]
        tau_cmd, tau_applied = tau_cmd[:steps], tau_applied[:steps]
    target = np.array(reference.positions(t))  # own the data (Step returns a view)

    metrics = compute_metrics(
        scenario=config.scenario,
        t=t,
        q=q,
        tau_cmd=tau_cmd,
        tau_applied=tau_applied,
        target=target,
        initial=np.asarray(config.initial_rad),
        goal=np.asarray(config.target_rad),
        joint_limits=arm.joint_limits_rad,
        torque_limits=arm.torque_limits_nm,
        duration_s=config.duration_s,
        wall_s=wall,
        governor=layer.summary(),
        joint_margin_rad=JOINT_MARGIN_RAD,
    )
    if config.velocity_limit_rad_s is not None:  # the keys only where a run has the limit
        speed = np.asarray(config.velocity_limit_rad_s)
        metrics["velocity_limit_rad_s"] = [float(v) if np.isfinite(v) else None for v in speed]
        metrics["velocity_violation_rad_s"] = [
            float(v) for v in np.maximum(np.abs(qd).max(axis=0) - speed, 0.0)
        ]
    if monitor is not None:  # the keys only where the model has collision geometry
        metrics.update(monitor.metrics())
    metrics["method"] = label if label is not None else config.scenario
    metrics["diverged"] = diverged_at is not None
    metrics["diverged_at_s"] = None if diverged_at is None else float(t[-1])
    metrics["limits_exceeded"] = bool(exceeded(metrics, arm.joint_names))
    return RunResult(
        config=config,
        arm=arm,
        t=t,
        q=q,
        qd=qd,
        q_ref=q_ref,
        tau_cmd=tau_cmd,
        tau_applied=tau_applied,
        target=target,
        metrics=metrics,
        supervisor=layer,
    )
