"""The paper's two-link arm, written out literally (Sec. 3, eqs. 7-9, Table 1; Sec. 5.1).

These numbers are the specification: the code under test reads its own values from the
compiled MJCF (``models/two_link_arm.xml``), the tests compare them with these.
"""

from __future__ import annotations

import numpy as np

P1, P2, P3 = 3.473, 0.193, 0.242
"""The inertia parameters of eq. (8), kg m^2."""

FD = np.array([1.3, 0.88])
"""Viscous friction, N m s."""

FS = np.array([1.519, 0.932])
"""Coulomb friction, N m."""

TAU_MAX_NM = np.array([225.2, 36.4])
"""Torque limits of eq. (9), symmetric, N m."""

Q_LIMITS_DEG = np.array([[-25.0, 60.0], [-170.0, 170.0]])
"""Joint limits of Table 1, deg."""

PAPER_LO_RAD = np.array([-0.4363323129985824, -2.9670597283903604])
"""Table 1's lower joint limits, rad."""

PAPER_HI_RAD = np.array([1.0471975511965976, 2.9670597283903604])
"""Table 1's upper joint limits, rad."""

KP = np.array([450.0, 60.0])
"""The PD's proportional gains of Sec. 5.1 (``RunConfig``'s defaults)."""

KD = np.array([10.0, 0.7])
"""The PD's derivative gains of Sec. 5.1."""

SAMPLE_S = 0.05
"""The governor's sampling time Ts, s."""

TIMESTEP_S = 0.001
"""The MJCF's physics step h, s."""

SWING = {"target_rad": (0.49, 3.248), "initial_rad": (0.655, -2.601)}
"""The elbow swing from one side of its range to beyond the other (issue's reproduction:
the single-point prediction passes joint 1's torque limit on it)."""


def paper_mass(q: np.ndarray) -> np.ndarray:
    """M(q) of eq. (8)."""
    c = np.cos(q[1])
    return np.array([[P1 + 2 * P3 * c, P2 + P3 * c], [P2 + P3 * c, P2]])


def paper_bias(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """N(q, qdot) of eq. (8): the Coriolis/centrifugal matrix times qdot."""
    s = np.sin(q[1])
    c_mat = np.array([[-P3 * s * qd[1], -P3 * s * (qd[0] + qd[1])], [P3 * s * qd[0], 0.0]])
    return c_mat @ qd


for _constant in (FD, FS, TAU_MAX_NM, Q_LIMITS_DEG, PAPER_LO_RAD, PAPER_HI_RAD, KP, KD):
    _constant.flags.writeable = False  # shared by every test module: read-only
