"""refgov.simulation: runs end to end (determinism, the array contract, the reference
sampled every Ts and held, any target from any start, the paper's step), and the
measurement noise (``noise_q_rad``, ``noise_qd_rad_s``, ``seed``): same seed, same run;
another seed, another run; the noise has the configured size and reaches only the layer
above the PD (the PD reads its own encoders)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.paper import SAMPLE_S, TIMESTEP_S
from refgov.reference import Quintic
from refgov.simulation import RunConfig, run

ARRAY_KEYS = ("t", "q", "qd", "q_ref", "tau_cmd", "tau_applied", "target")


@pytest.mark.parametrize(
    "config",
    [
        RunConfig("pd-saturated", duration_s=1.0),
        RunConfig("pd-unconstrained", duration_s=1.0, reference="quintic", quintic_time_s=0.6),
    ],
    ids=["saturated-step", "unconstrained-quintic"],
)
def test_same_config_gives_bitwise_identical_arrays(config):
    first, second = run(config).arrays(), run(config).arrays()
    assert set(first) == set(ARRAY_KEYS) == set(second)
    for key in ARRAY_KEYS:
        assert first[key].dtype == second[key].dtype == np.float64
        assert np.array_equal(first[key], second[key]), key


def test_array_shapes_time_grid_and_finiteness(paper_step):
    steps = round(5.0 / TIMESTEP_S)
    arrays = paper_step.arrays()
    assert arrays["t"].shape == (steps,)
    for key in ARRAY_KEYS[1:]:
        assert arrays[key].shape == (steps, 2), key
    for key, value in arrays.items():
        assert np.all(np.isfinite(value)), key
    np.testing.assert_array_equal(arrays["t"], np.arange(steps) * TIMESTEP_S)
    assert paper_step.t[1] - paper_step.t[0] == pytest.approx(paper_step.arm.timestep_s)


def test_odd_duration_rounds_to_whole_steps():
    result = run(RunConfig("pd-unconstrained", duration_s=0.123))
    assert result.t.shape == (123,)
    assert result.q.shape == (123, 2)


def test_starts_at_rest_at_initial_and_step_target(paper_step):
    np.testing.assert_array_equal(paper_step.q[0], [0.0, 0.0])
    np.testing.assert_array_equal(paper_step.qd[0], [0.0, 0.0])
    np.testing.assert_array_equal(paper_step.target, np.ones((len(paper_step.t), 2)))
    np.testing.assert_array_equal(paper_step.q_ref, np.ones((len(paper_step.t), 2)))


def test_reference_is_sampled_every_ts_and_held():
    config = RunConfig(
        "pd-unconstrained",
        target_rad=(0.4, -0.6),
        duration_s=1.0,
        reference="quintic",
        quintic_time_s=0.8,
    )
    result = run(config)
    quintic = Quintic(np.zeros(2), np.array([0.4, -0.6]), 0.8)
    n_sub = round(SAMPLE_S / TIMESTEP_S)
    for k in range(len(result.t)):
        held_at = (k // n_sub) * n_sub * TIMESTEP_S
        np.testing.assert_array_equal(result.q_ref[k], quintic.sample(held_at)[0])
    np.testing.assert_allclose(result.target, quintic.positions(result.t), rtol=0, atol=1e-15)


def test_any_target_from_any_initial_rest_position():
    initial, goal = np.array([0.5, -1.0]), np.array([0.2, 0.3])
    result = run(RunConfig("pd-unconstrained", initial_rad=tuple(initial), target_rad=tuple(goal)))
    np.testing.assert_array_equal(result.q[0], initial)
    np.testing.assert_array_equal(result.qd[0], [0.0, 0.0])
    np.testing.assert_array_equal(result.target, np.tile(goal, (len(result.t), 1)))
    m = result.metrics
    assert m["initial_rad"] == initial.tolist()
    assert m["target_rad"] == goal.tolist()
    assert abs(m["final_error_rad"][0]) < 1e-3
    # joint 1 travels downwards: its overshoot is measured below the goal
    assert m["overshoot_deg"][0] == pytest.approx(
        np.degrees(max(0.0, (goal[0] - result.q[:, 0]).max())), abs=1e-12
    )
    assert m["overshoot_deg"][0] > 0.0


def test_paper_step_overshoots_and_violates_joint_1_limit(paper_step):
    m = paper_step.metrics
    assert m["diverged"] is False
    assert m["overshoot_deg"][0] > 0.0 and m["overshoot_deg"][1] > 0.0
    assert m["joint_violation_rad"][0] > 0.0
    assert m["q_max_rad"][0] > np.deg2rad(60.0)
    # the metrics are those of the arrays
    q = paper_step.q
    np.testing.assert_array_equal(m["q_max_rad"], q.max(axis=0))
    np.testing.assert_array_equal(m["q_min_rad"], q.min(axis=0))
    np.testing.assert_allclose(
        m["overshoot_deg"], np.degrees(np.maximum(q.max(axis=0) - 1.0, 0)), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        m["joint_violation_rad"][0], q[:, 0].max() - np.deg2rad(60.0), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(m["final_error_rad"], 1.0 - q[-1], rtol=0, atol=0)
    np.testing.assert_allclose(
        m["peak_commanded_torque_nm"], np.abs(paper_step.tau_cmd).max(axis=0), rtol=0, atol=0
    )


NOISE_Q_RAD = 1e-3
NOISE_QD_RAD_S = 1e-2


def _noisy(seed: int, **kwargs) -> RunConfig:
    return RunConfig(
        "governor-constrained",
        duration_s=1.0,
        noise_q_rad=NOISE_Q_RAD,
        noise_qd_rad_s=NOISE_QD_RAD_S,
        seed=seed,
        **kwargs,
    )


@pytest.fixture(scope="module")
def noisy_runs():
    return {
        "seed 7": run(_noisy(7)),
        "seed 7 again": run(_noisy(7)),
        "seed 8": run(_noisy(8)),
        "no noise": run(RunConfig("governor-constrained", duration_s=1.0, seed=7)),
    }


def test_same_seed_gives_the_same_run(noisy_runs):
    a, b = noisy_runs["seed 7"].arrays(), noisy_runs["seed 7 again"].arrays()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert noisy_runs["seed 7"].supervisor.events == noisy_runs["seed 7 again"].supervisor.events


def test_another_seed_gives_another_run(noisy_runs):
    a, b = noisy_runs["seed 7"], noisy_runs["seed 8"]
    # the governor sees other measurements, so it sends other references
    assert np.abs(a.q_ref - b.q_ref).max() > 1e-4
    assert np.abs(a.q - b.q).max() > 1e-5


def test_noise_changes_the_run(noisy_runs):
    a, clean = noisy_runs["seed 7"], noisy_runs["no noise"]
    assert np.abs(a.q_ref - clean.q_ref).max() > 1e-4


class _Recorder:
    """A layer above the PD that sends a fixed reference and keeps what it measured."""

    def __init__(self, config, arm, reference):
        self.reference = reference
        self.measured: list[np.ndarray] = []

    def update(self, t_s, q, qd):
        self.measured.append(np.concatenate([q, qd]))
        return self.reference.sample(t_s)

    def summary(self):
        return None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_has_the_configured_size_and_reaches_only_the_supervisor(seed):
    config = RunConfig(
        "pd-saturated",
        duration_s=5.0,
        noise_q_rad=NOISE_Q_RAD,
        noise_qd_rad_s=NOISE_QD_RAD_S,
        seed=seed,
    )
    result = run(config, supervisor=_Recorder)
    measured = np.asarray(result.supervisor.measured)  # (100, 4)
    n_sub = round(config.sample_time_s / result.arm.timestep_s)
    true = np.hstack([result.q[::n_sub], result.qd[::n_sub]])
    noise = measured - true
    assert noise.shape == (100, 4)
    # 100 draws per channel: the sample std has a relative standard error of about
    # 1 / sqrt(2 * 100) = 7 %, so 25 % is 3.5 of them (the seeds are fixed: deterministic)
    std = noise.std(axis=0)
    sigma = np.array([NOISE_Q_RAD] * 2 + [NOISE_QD_RAD_S] * 2)
    np.testing.assert_allclose(std, sigma, rtol=0.25)
    assert np.all(np.abs(noise.mean(axis=0)) <= 4 * sigma / np.sqrt(100)), noise.mean(axis=0)
    # independent channels: no two of them are the same draw
    corr = np.corrcoef(noise.T)
    assert np.abs(corr[~np.eye(4, dtype=bool)]).max() < 0.5
    # the PD reads its own encoders: with a fixed reference the arm moves as without noise
    clean = run(RunConfig("pd-saturated", duration_s=5.0, seed=seed), supervisor=_Recorder)
    np.testing.assert_array_equal(result.q, clean.q)
    np.testing.assert_array_equal(np.asarray(clean.supervisor.measured)[:, :2], clean.q[::n_sub])
