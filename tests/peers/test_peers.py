"""The peer governors (refgov.peers): the full nonlinear governor problem by CasADi/IPOPT
and by scipy's SLSQP, on the paper's case (step to [1, 1] rad, torque-saturated plant).

Timing (2-core machine, measured): the module takes ~26 s, ~21 s of it the two 3 s runs
(CasADi: build ~3.4 s, median step ~70 ms, the first steps 0.5-1.3 s; SLSQP: build
~2.4 s, median step ~40 ms, the first steps 0.1-0.35 s).
"""

from __future__ import annotations

import sys

import mujoco
import numpy as np
import pytest

pytest.importorskip("casadi")

from refgov.errors import ConfigError
from refgov.pd import PDGains, computed_torque
from refgov.peers import casadi_nmpc, slsqp_nmpc
from refgov.peers.model import (
    PeerSettings,
    arm_parameters,
    sample_function,
    simulate_numpy,
)
from refgov.simulation import RunConfig, run

DURATION_S = 3.0
INCREMENT_RAD = 0.5  # the |dr| bound of the brief (refgov's own default may differ)


def paper_config(duration_s: float = DURATION_S) -> RunConfig:
    return RunConfig("governor-constrained", duration_s=duration_s, max_increment_rad=INCREMENT_RAD)


@pytest.fixture(scope="module")
def peer_runs(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("peers_cwd"))
        out = {
            "casadi": run(paper_config(), supervisor=casadi_nmpc),
            "slsqp": run(paper_config(), supervisor=slsqp_nmpc),
        }
    assert mujoco.get_mjcb_control() is None
    return out


# ------------------------------------------------------------------ the model


def test_parameters_are_read_from_the_model(arm):
    par = arm_parameters(arm)
    # the paper's p1, p2, p3 (the MJCF was built to reproduce them); read via mj_fullM
    np.testing.assert_allclose(par.p, [3.473, 0.193, 0.242], atol=1e-9)
    np.testing.assert_allclose(par.fd, arm.viscous_nms)
    np.testing.assert_allclose(par.fs, arm.coulomb_nm)
    assert par.fit_error < 1e-10
    np.testing.assert_allclose(par.torque_bound, arm.torque_limits_nm * 0.999 - arm.coulomb_nm)


def test_model_torque_is_the_pd_law_without_coulomb(arm):
    """CasADi's tau(x, r) equals eq. (11) on MuJoCo's M and qfrc_bias, fs sign(qd) aside."""
    config = paper_config()
    settings = PeerSettings.from_config(config, arm)
    par = arm_parameters(arm)
    F = sample_function(par, settings)
    gains = PDGains(np.array(config.kp), np.array(config.kd))
    model = arm.new_model()
    data = mujoco.MjData(model)
    mass = np.zeros((2, 2))
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(-1.5, 1.5, 2)
        qd = rng.uniform(-4.0, 4.0, 2)
        r = rng.uniform(-1.5, 1.5, 2)
        data.qpos[:] = q
        data.qvel[:] = qd
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass)
        expected = computed_torque(
            mass, data.qfrc_bias.copy(), arm.viscous_nms * qd, r - q, -qd, np.zeros(2), gains
        )
        tau = np.asarray(F(np.concatenate([q, qd]), r)[1])[:, 0]
        np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-9)


def test_casadi_rollout_matches_numpy(arm):
    settings = PeerSettings.from_config(paper_config(), arm)
    par = arm_parameters(arm)
    F = sample_function(par, settings)
    x0 = np.array([0.2, -0.3, 1.0, -2.0])
    r = np.array([[0.5, 0.4], [0.9, 0.7], [1.0, 1.0]])
    X, tau, q = simulate_numpy(par, settings, x0, r)
    x = x0
    for i, ri in enumerate(r):
        x_next, tau_i, q_i = (np.asarray(v) for v in F(x, ri))
        m = settings.substeps
        np.testing.assert_allclose(tau_i.T, tau[i * m : (i + 1) * m], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(q_i.T, q[i * m : (i + 1) * m], rtol=1e-12, atol=1e-12)
        x = x_next.ravel()
        np.testing.assert_allclose(x, X[i + 1], rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ the paper's case


@pytest.mark.slow
@pytest.mark.parametrize("peer", ["casadi", "slsqp"])
def test_peer_keeps_the_limits_and_tracks(peer_runs, arm, peer):
    result = peer_runs[peer]
    m = result.metrics
    gov = m["governor"]
    assert not m["diverged"]
    assert gov["solver"] == {"casadi": "casadi-ipopt", "slsqp": "scipy-slsqp"}[peer]
    assert gov["failures"] == 0, gov["events"]
    assert gov["steps"] == round(DURATION_S / 0.05)
    # the PD's commanded torque, at every physics step, within the motor limits
    peak = np.abs(result.tau_cmd).max(axis=0)
    assert np.all(peak <= arm.torque_limits_nm), peak
    assert m["torque_violation_nm"] == [0.0, 0.0]
    # the torque rows are active: the governor uses what it is given
    assert peak[0] > 0.99 * arm.torque_limits_nm[0]
    assert max(m["joint_violation_rad"]) <= 1e-3
    assert abs(m["final_error_rad"][0]) < 0.01
    assert abs(m["final_error_rad"][1]) < 0.02
    # the step timings are those of the run's own steps, in ms: the peers' steps are
    # nearly all of the closed loop's wall time (its 3000 PD physics steps take ~0.1 s)
    sup = result.supervisor
    assert len(sup.step_ms) == gov["steps"]
    assert gov["step_ms"] == {
        "median": float(np.median(sup.step_ms)),
        "p99": float(np.percentile(sup.step_ms, 99)),
        "max": float(max(sup.step_ms)),
    }
    total_s = sum(sup.step_ms) / 1e3
    assert 0.8 * m["wall_s"] <= total_s <= m["wall_s"], (total_s, m["wall_s"])
    # each step includes its NLP solve
    assert np.all(np.asarray(sup.solve_ms) <= np.asarray(sup.step_ms))
    assert gov["solve_ms"]["median"] <= gov["step_ms"]["median"]
    # the returned plans satisfy the model's rows (re-checked at every physics step)
    assert gov["max_plan_violation"]["torque_nm"] < 1e-3
    assert gov["max_plan_violation"]["joint_rad"] < 1e-6


@pytest.mark.slow
def test_peers_solve_the_same_problem(peer_runs):
    """Same state, same previous reference: IPOPT and SLSQP return the same increments."""
    ipopt = peer_runs["casadi"].supervisor
    slsqp = peer_runs["slsqp"].supervisor
    x = np.array([0.3, 0.2, 2.0, 1.5])
    r_prev = np.array([0.5, 0.4])
    q_des = np.ones((60, 2))
    guess = np.zeros((4, 2))
    a = ipopt._solve(x, r_prev, q_des, guess)
    b = slsqp._solve(x, r_prev, q_des, guess)
    assert a.dr is not None and b.dr is not None, (a.status, b.status)
    np.testing.assert_allclose(a.dr, b.dr, atol=1e-4)


@pytest.mark.slow
def test_peers_give_the_same_response(peer_runs):
    """Both peers' trajectories coincide (same problem, same optimum), within 1 mrad."""
    qa = peer_runs["casadi"].q
    qb = peer_runs["slsqp"].q
    assert np.abs(qa - qb).max() < 1e-3


# ------------------------------------------------------------------ packaging


def test_missing_casadi_raises_config_error(monkeypatch, arm):
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi -> ImportError
    from refgov.reference import Step

    for factory in (casadi_nmpc, slsqp_nmpc):
        with pytest.raises(ConfigError, match=r"pip install -e '\.\[peers\]'"):
            factory(paper_config(), arm, Step(np.zeros(2), np.ones(2)))
