"""The disturbance estimate v(k) of the paper's eq. 4, v <- v + alpha (x - x_pred).

Against a plant that is the governor's own model plus a constant unmodelled drift d per
sample, the one-sample prediction error is e(k) = d - v(k), so a correct update shrinks
it by (1 - alpha) every step and v(k) converges to d. With the sign of the update flipped
it grows by (1 + alpha) instead; with v left out of the prediction it never shrinks.
"""

from __future__ import annotations

import numpy as np
import pytest

from refgov.governor.linearization import Linearizer
from refgov.reference import Step
from refgov.simulation import RunConfig, run
from refgov.supervisors import build_governor

DRIFT = np.array([2e-3, -1e-3, 2e-2, -1e-2])  # per sample: rad, rad, rad/s, rad/s
STEPS = 12


def _model_step(linearizer: Linearizer, x: np.ndarray, r_prev: np.ndarray, r: np.ndarray, m: int):
    """The governor's nominal model over one sample, written out: linearised at (x,
    r_prev), the new reference r held for m physics steps (no disturbance)."""
    lin = linearizer.linearize(x, r_prev)
    for _ in range(m):
        x = lin.A_h @ x + lin.B_h @ r + lin.c_h
    return x


def _drive(arm, alpha: float):
    """Run the governor against model + DRIFT; returns (errors (STEPS, 4), governor)."""
    config = RunConfig(
        "governor-constrained",
        target_rad=(0.5, 0.4),
        initial_rad=(0.3, 0.2),
        # the one-sample prediction of the linear model: MPC-NSL's is the simulated
        # plant's (friction included), which this test's "plant" (that model) is not
        prediction="point",
        extra={"disturbance_gain": alpha},
    )
    reference = Step(np.array(config.initial_rad), np.array(config.target_rad))
    gov = build_governor(config, arm, reference)
    model = Linearizer(arm, np.array(config.kp), np.array(config.kd))
    m = round(config.sample_time_s / arm.timestep_s)
    x = np.array([*config.initial_rad, 0.0, 0.0])
    r_prev = x[:2].copy()
    errors = []
    for k in range(STEPS):
        r, _, _ = gov.update(k * config.sample_time_s, x[:2].copy(), x[2:].copy())
        predicted = gov.x_pred.copy()  # its one-sample prediction, v included
        x = _model_step(model, x, r_prev, r, m) + DRIFT  # what the "plant" does
        r_prev = r
        errors.append(x - predicted)
        if np.abs(errors[-1]).max() > 10 * np.abs(DRIFT).max():
            break  # diverging (a wrong update): stop before the states get absurd
    return np.asarray(errors), gov


@pytest.mark.parametrize("alpha", [0.3, 0.5, 1.0])
def test_prediction_error_shrinks_by_one_minus_alpha(arm, alpha):
    errors, gov = _drive(arm, alpha)
    assert len(errors) == STEPS, f"the prediction error grew: {errors[-1]}"
    assert gov.events == []  # every step was a plain solve: the test is about v alone
    # the first prediction knows no drift: its error is the drift itself
    np.testing.assert_allclose(errors[0], DRIFT, rtol=1e-6, atol=1e-9)
    # then e(k+1) = (1 - alpha) e(k): v(k) converges to the drift
    np.testing.assert_allclose(errors[1:], (1 - alpha) * errors[:-1], rtol=1e-4, atol=1e-9)
    # v is updated at the start of every step but the first: STEPS - 1 updates so far
    expected_v = DRIFT * (1 - (1 - alpha) ** (STEPS - 1))
    np.testing.assert_allclose(gov.v, expected_v, rtol=1e-4, atol=1e-9)


def test_without_the_estimate_the_error_stays(arm):
    errors, gov = _drive(arm, 0.0)
    np.testing.assert_array_equal(gov.v, np.zeros(4))
    np.testing.assert_allclose(errors, np.tile(DRIFT, (STEPS, 1)), rtol=1e-6, atol=1e-9)


def test_the_gain_reaches_the_governor_from_the_run_config():
    result = run(RunConfig("governor-constrained", duration_s=0.5, extra={"disturbance_gain": 0.5}))
    gov = result.supervisor
    assert result.metrics["governor"]["disturbance_gain"] == 0.5
    assert gov.settings.disturbance_gain == 0.5
    assert np.abs(gov.v).max() > 0  # the plant differs from the linear model: v moved
