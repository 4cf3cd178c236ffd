"""Predict the closed loop over the horizon as an affine function of the increments.

Notation (n joints, nx = 2n, m = Ts / h physics steps per governor sample):

* decision vector z = [dr_0; dr_1; ...; dr_{Nu-1}] (n Nu), the reference increments;
  the reference is r_i = r_prev + sum_{p <= min(i, Nu-1)} dr_p = r_prev + E_i z, held
  constant after Nu samples.
* per physics step the closed loop is x+ = A_h x + B_h r + c_h (a
  :class:`~refgov.governor.linearization.Linearization`). Powers of the augmented matrix
  Z = [[A_h, B_h, c_h], [0, I, 0], [0, 0, 1]] give, j physics steps into a sample,
  x(i, j) = Phi_j X_i + Gr_j r_i + Gc_j + (j/m) v.
* per governor sample: X_{i+1} = A X_i + B r_i + c + v with A = Phi_m, B = Gr_m,
  c = Gc_m, and v the disturbance estimate (the paper's v(k) in eq. 4), held constant over
  the horizon. Hence X_i = F_i + S_i z with S_i[:, block p] = W_{i-p} B (W_k =
  sum_{l<k} A^l, W_k = 0 for k <= 0).
* outputs at every physics step y(i, j) = Cy x(i, j) + Dy r_i + ey: the joint angles
  (Cy = [I 0]) and the PD's torque (Cy = T_x, Dy = T_r, ey = t_c). Their rows
  y(i, j) = g(i, j) + G(i, j) z are built only for the (i, j) the QP needs
  (:meth:`Prediction.rows`), while :meth:`Prediction.outputs` evaluates every physics
  step of the horizon for a given z (to check a plan).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from refgov.governor.linearization import Linearization


def _powers(M: np.ndarray, count: int) -> np.ndarray:
    """M^0 .. M^{count-1}, shape (count, k, k), by doubling: block [f, 2f) = M^f [0, f)."""
    k = M.shape[0]
    out = np.empty((count, k, k))
    out[0] = np.eye(k)
    if count > 1:
        out[1] = M
    filled = 2
    while filled < count:
        take = min(filled, count - filled)
        np.matmul(out[filled - 1] @ M, out[:take], out=out[filled : filled + take])
        filled += take
    return out


@dataclass
class Prediction:
    """The horizon's affine prediction for one linearisation.

    Built by :func:`predict`. Shapes (Np samples, Nu moves, nz = n Nu):
        F: (Np+1, nx) free response at samples 0..Np; S: (Np+1, nx, nz) forced response.
        mask: (Np, Nu) with mask[i, p] = (p <= i) (so r_i = r_prev + E_i z).
        Phi: (m, nx, nx), Gr: (m, nx, n), Gc: (m, nx) intra-sample propagators.
        Cy: (ny, nx), Dy: (ny, n), ey: (ny,) output maps; ny = 2n (angles, then torques).
    """

    n: int
    horizon: int
    control_horizon: int
    substeps: int
    r_prev: np.ndarray
    v: np.ndarray
    F: np.ndarray
    S: np.ndarray
    mask: np.ndarray
    Phi: np.ndarray
    Gr: np.ndarray
    Gc: np.ndarray
    Cy: np.ndarray
    Dy: np.ndarray
    ey: np.ndarray
    CPhi: np.ndarray
    Dj: np.ndarray
    dj: np.ndarray
    E: np.ndarray
    CD: np.ndarray
    dj_col: np.ndarray

    @property
    def nz(self) -> int:
        return self.n * self.control_horizon

    def sample_angles(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles at samples 1..Np: (f (Np, n), Sq (Np, n, nz)) with q = f + Sq z."""
        n = self.n
        return self.F[1:, :n], self.S[1:, :n, :]

    def references(self, z: np.ndarray) -> np.ndarray:
        """r_i for i = 0..Np-1, shape (Np, n)."""
        return self.r_prev + (self.E @ z).reshape(self.horizon, self.n)

    def states(self, z: np.ndarray) -> np.ndarray:
        """Predicted states X_0..X_Np at the samples, shape (Np+1, nx)."""
        return self.F + self.S @ z

    def outputs(self, z: np.ndarray) -> np.ndarray:
        """y(i, j) at every physics step of the horizon, shape (Np, m, ny)."""
        return self.outputs_by_step(z).transpose(2, 0, 1)

    def outputs_by_step(self, z: np.ndarray) -> np.ndarray:
        """y(i, j) for every physics step, laid out (m, ny, Np): cheap to reduce over j."""
        m, ny, nx = self.CPhi.shape
        XR = np.empty((nx + self.n, self.horizon))
        XR[:nx] = (self.F[:-1] + self.S[:-1] @ z).T
        XR[nx:] = (self.r_prev + (self.E @ z).reshape(self.horizon, self.n)).T
        flat = self.CD @ XR
        flat += self.dj_col
        return flat.reshape(m, ny, self.horizon)

    def rows(self, i: np.ndarray, j: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of output y at physics step j of sample i: (g (k,), G (k, nz)), y = g + G z."""
        nz = self.nz
        cphi = self.CPhi[j, y]  # (k, nx)
        G = np.einsum("kx,kxz->kz", cphi, self.S[i])
        dj = self.Dj[j, y]  # (k, n)
        m = self.mask[i].astype(float)  # (k, Nu)
        G += (m[:, :, None] * dj[:, None, :]).reshape(len(i), nz)
        g = np.einsum("kx,kx->k", cphi, self.F[i]) + dj @ self.r_prev + self.dj[j, y]
        return g, G


def predict(
    lin: Linearization,
    *,
    x0: np.ndarray,
    r_prev: np.ndarray,
    v: np.ndarray,
    substeps: int,
    horizon: int,
    control_horizon: int,
) -> Prediction:
    """Build the horizon's affine prediction from the current state ``x0``."""
    n = lin.r0.size
    nx = 2 * n
    m, Np, Nu = substeps, horizon, control_horizon
    # intra-sample propagators from powers of the augmented one-step matrix
    k = nx + n + 1
    Z = np.zeros((k, k))
    Z[:nx, :nx] = lin.A_h
    Z[:nx, nx : nx + n] = lin.B_h
    Z[:nx, -1] = lin.c_h
    Z[nx:, nx:] = np.eye(n + 1)
    Zp = _powers(Z, m + 1)
    Phi = Zp[:m, :nx, :nx]
    Gr = Zp[:m, :nx, nx : nx + n]
    Gc = Zp[:m, :nx, -1] + _ramp(m)[:, None] * v[None, :]
    # sample-level: Zs = Z^m with the disturbance added to its affine column; its powers
    # Zs^i = [[A^i, W_i B, W_i c], [0, I, 0], [0, 0, 1]] with W_i = sum_{l<i} A^l
    Zs = Zp[m].copy()
    Zs[:nx, -1] += v
    Zsp = _powers(Zs, Np + 1)
    WB = Zsp[:, :nx, nx : nx + n]  # (Np+1, nx, n)
    F = Zsp[:, :nx, :] @ np.concatenate([x0, r_prev, [1.0]])
    # S_i[:, block p] = W_{i-p} B for i > p, and 0 otherwise (W_0 B = 0 covers i = p)
    S = np.zeros((Np + 1, nx, Nu * n))
    for p in range(Nu):
        S[p:, :, p * n : (p + 1) * n] = WB[: Np + 1 - p]
    mask = _mask(Np, Nu)
    # outputs: joint angles then torques
    Cy = np.empty((2 * n, nx))
    Cy[:n] = _select(n)
    Cy[n:] = lin.T_x
    Dy = np.zeros((2 * n, n))
    Dy[n:] = lin.T_r
    ey = np.zeros(2 * n)
    ey[n:] = lin.t_c
    CZ = Cy @ Zp[:m, :nx, :]  # (m, ny, k): [Cy Phi_j, Cy Gr_j, Cy Gc_j] in one product
    CPhi = CZ[:, :, :nx]  # (m, ny, nx)
    Dj = CZ[:, :, nx : nx + n] + Dy  # (m, ny, n)
    dj = CZ[:, :, -1] + _ramp(m)[:, None] * (Cy @ v)[None, :] + ey  # (m, ny)
    return Prediction(
        n=n,
        horizon=Np,
        control_horizon=Nu,
        substeps=m,
        r_prev=np.asarray(r_prev, dtype=float),
        v=v,
        F=F,
        S=S,
        mask=mask,
        Phi=Phi,
        Gr=Gr,
        Gc=Gc,
        Cy=Cy,
        Dy=Dy,
        ey=ey,
        CPhi=CPhi,
        Dj=Dj,
        dj=dj,
        E=move_matrix(Np, Nu, n),
        CD=np.concatenate([CPhi, Dj], axis=2).reshape(m * 2 * n, nx + n),
        dj_col=dj.reshape(m * 2 * n, 1),
    )


_CACHE: dict[tuple[object, ...], np.ndarray] = {}


def _cached(key: tuple[object, ...], build: Callable[[], np.ndarray]) -> np.ndarray:
    if key not in _CACHE:
        value = build()
        value.setflags(write=False)
        _CACHE[key] = value
    return _CACHE[key]


def _ramp(m: int) -> np.ndarray:
    """j / m for j = 0..m-1: how much of a sample's disturbance has entered by step j."""
    return _cached(("ramp", m, 0), lambda: np.arange(m) / m)


def _mask(Np: int, Nu: int) -> np.ndarray:
    """mask[i, p] = (p <= i): move p already applied at sample i."""
    return _cached(("mask", Np, Nu), lambda: np.arange(Nu)[None, :] <= np.arange(Np)[:, None])


def _select(n: int) -> np.ndarray:
    """[I 0]: the joint angles out of x = [q; qdot]."""
    return _cached(("select", n, 0), lambda: np.hstack([np.eye(n), np.zeros((n, n))]))


def move_matrix(Np: int, Nu: int, n: int) -> np.ndarray:
    """E with r_i - r_prev = (E z)[i n:(i+1) n], shape (Np n, Nu n) (cached, read-only)."""
    return _cached(("move", Np, Nu, n), lambda: np.kron(_mask(Np, Nu).astype(float), np.eye(n)))
