"""The prediction, affine in the moves z at every physics step (refgov.governor.prediction):
against a brute-force rollout of the linear model, its rows against its outputs, the
references held after Nu moves, and the current state at step zero."""

from __future__ import annotations

import numpy as np


def _brute_force(lin, x0, refs, v, m):
    """Roll the linear model out step by step: (outputs (Np, m, 2n), states (Np+1, nx)).

    Inside sample i, x(i, j) = (j steps of the model from X_i) + (j / m) v, and
    X_{i+1} = (m steps) + v, as the prediction's docstring defines the disturbance.
    """
    Np, n = refs.shape
    out = np.empty((Np, m, 2 * n))
    states = [x0.copy()]
    X = x0.copy()
    for i in range(Np):
        xl = X.copy()
        for j in range(m):
            xj = xl + (j / m) * v
            out[i, j, :n] = xj[:n]
            out[i, j, n:] = lin.T_x @ xj + lin.T_r @ refs[i] + lin.t_c
            xl = lin.A_h @ xl + lin.B_h @ refs[i] + lin.c_h
        X = xl + v
        states.append(X.copy())
    return out, np.asarray(states)


def test_prediction_matches_brute_force_rollout(prediction_cases):
    for p, lin, x0, z, v in prediction_cases:
        out, states = _brute_force(lin, x0, p.references(z), v, p.substeps)
        # ~3000 chained one-step products each add ~2e-16 relative; measured <= 6e-13
        # relative per channel. Bound 1e-10: an off-by-one physics step gives ~1e-3.
        scale = np.abs(out).max(axis=(0, 1))
        rel = np.abs(p.outputs(z) - out).max(axis=(0, 1)) / scale
        assert np.all(rel <= 1e-10), rel
        rel_x = np.abs(p.states(z) - states).max(axis=0) / np.abs(states).max(axis=0)
        assert np.all(rel_x <= 1e-10), rel_x


def test_prediction_rows_agree_with_outputs(prediction_cases):
    rng = np.random.default_rng(9)
    for p, _, _, z, _ in prediction_cases:
        out = p.outputs(z)
        i = rng.integers(0, p.horizon, 200)
        j = rng.integers(0, p.substeps, 200)
        y = rng.integers(0, 4, 200)
        g, G = p.rows(i, j, y)
        # same numbers through different products: rounding only (measured 4e-16 rel)
        assert np.abs(g + G @ z - out[i, j, y]).max() <= 1e-12 * np.abs(out).max()
        # and g is the value at z = 0
        assert np.abs(g - p.outputs(np.zeros_like(z))[i, j, y]).max() <= 1e-12 * np.abs(out).max()


def test_prediction_references_hold_after_nu_moves(prediction_cases):
    for p, _, _, z, _ in prediction_cases:
        dr = z.reshape(p.control_horizon, p.n)
        refs = p.references(z)
        assert refs.shape == (p.horizon, p.n)
        expected = p.r_prev + np.cumsum(dr, axis=0)
        np.testing.assert_allclose(refs[: p.control_horizon], expected, rtol=0, atol=1e-14)
        np.testing.assert_allclose(
            refs[p.control_horizon - 1 :],
            np.broadcast_to(expected[-1], refs[p.control_horizon - 1 :].shape),
            rtol=0,
            atol=1e-14,
        )


def test_prediction_state_zero_is_current_state(prediction_cases):
    for p, _, x0, z, _ in prediction_cases:
        np.testing.assert_array_equal(p.states(z)[0], x0)
        np.testing.assert_array_equal(p.outputs(z)[0, 0, :2], x0[:2])
