"""The output bounds (refgov.governor.constraints): a bound's rows (G, h) at every physics
step agree with the excess it reports from the outputs."""

from __future__ import annotations

import numpy as np

from refgov.governor.constraints import joint_limits, torque_limits


def test_bound_rows_and_excess_agree(arm, prediction_cases):
    """A bound's rows (G, h) at every physics step give, at their worst step per sample,
    the scaled excess that :meth:`OutputBound.excess` reports from the outputs."""
    bounds = [
        joint_limits(2, arm.joint_limits_rad),
        torque_limits(2, arm.torque_limits_nm, arm.coulomb_nm),
    ]
    for p, _, _, z, _ in prediction_cases:
        Y = p.outputs_by_step(z)  # (m, ny, Np)
        m, Np = p.substeps, p.horizon
        for bound in bounds:
            excess = bound.excess(Y.max(axis=0), Y.min(axis=0))  # (2k, Np)
            for col in range(excess.shape[0]):
                i, j = np.meshgrid(np.arange(Np), np.arange(m), indexing="ij")
                G, h = bound.rows(p, i.ravel(), j.ravel(), np.full(i.size, col))
                worst = (G @ z - h).reshape(Np, m).max(axis=1)
                scale = np.abs(excess[col]).max()
                assert np.abs(worst - excess[col]).max() <= 1e-12 * max(scale, 1.0), (bound, col)
