"""Measurement noise (``noise_q_rad``, ``noise_qd_rad_s``, ``seed``): same seed, same run;
another seed, another run; the noise has the configured size and reaches only the layer
above the PD (the PD reads its own encoders)."""

from __future__ import annotations

import numpy as np
import pytest

from refgov.simulation import RunConfig, run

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
