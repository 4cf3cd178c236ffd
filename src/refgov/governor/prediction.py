"""Predict the closed loop over the horizon as an affine function of the increments.

Notation (n joints, nx = 2n, m = Ts / h physics steps per governor sample, k = nx + n + 1):

* decision vector z = [dr_0; dr_1; ...; dr_{Nu-1}] (n Nu), the reference increments;
  the reference is r_i = r_prev + sum_{p <= min(i, Nu-1)} dr_p = r_prev + E_i z, held
  constant after Nu samples.
* per physics step the closed loop is x+ = A_h x + B_h r + c_h (a
  :class:`~refgov.governor.linearization.Linearization`). On the augmented vector
  xa = [x; r; 1] (k) one physics step with r held is the matrix
  Z = [[A_h, B_h, c_h], [0, I, 0], [0, 0, 1]].
* per governor sample: X_{i+1} = A X_i + B r_i + c + v with [A, B, c] the top rows of Z^m
  and v the disturbance estimate (the paper's v(k) in eq. 4), held constant over the
  horizon. Hence X_i = F_i + S_i z with S_i[:, block p] = W_{i-p} B (W_k =
  sum_{l<k} A^l, W_k = 0 for k <= 0); the top rows of Zs^i (Zs = Z^m, v added to its
  affine column) are [A^i, W_i B, W_i c]. The augmented sample state is affine in z too:
  xa_i = [X_i; r_i; 1] = XA0_i + SA_i z.
* outputs at every physics step: y = [q; tau] with tau = T_x x + T_r r + t_c the PD's
  torque, i.e. y = H xa with H = [[I, 0, 0, 0], [T_x, T_r, t_c]]. Inside sample i,
  x(i, j) is j physics steps from X_i plus (j / m) v, so
  y(i, j) = H_j xa_i with H_j = H Z^j (+ (j/m) Cy v in its last column).

Everything is built with a few stacked products: the rows H Z^j, j < m, and the rows
[I 0 0] Zs^i, i <= Np, both by doubling (block [f, 2f) = block [0, f) times the f-th
power), so a prediction costs about 25 small matrix products whatever Np and m.
:meth:`Prediction.outputs_by_step` evaluates every physics step of the horizon for a
given z (one product), and :meth:`Prediction.rows` builds the QP rows y(i, j) = g + G z
only for the (i, j) the QP needs.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from refgov.governor.linearization import Linearization


def row_powers(H: np.ndarray, M: np.ndarray, count: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """H M^0 .. H M^{count-1} stacked, shape (count * rows, k), by doubling; and the
    squares M, M^2, M^4, ... that it used.

    Rows [f, f + take) (in blocks of H's rows) are rows [0, take) times M^f: one 2-D
    product per doubling, written in place.
    """
    rows, k = H.shape
    out = np.empty((count * rows, k))
    out[:rows] = H
    squares = [M]
    filled = 1
    while filled < count:
        take = min(filled, count - filled)
        np.dot(out[: take * rows], squares[-1], out=out[filled * rows : (filled + take) * rows])
        filled += take
        if filled < count:
            squares.append(np.dot(squares[-1], squares[-1]))
    return out, squares


def _power(squares: list[np.ndarray], e: int) -> np.ndarray:
    """M^e from the repeated squares M^(2^b) (enough of them for e's highest bit)."""
    result: np.ndarray | None = None
    bit = 0
    while e:
        if e & 1:
            result = squares[bit] if result is None else np.dot(result, squares[bit])
        e >>= 1
        bit += 1
    if result is None:
        return np.eye(squares[0].shape[0])
    return result


class View(Protocol):
    """What the working set, the screening and the output bounds read of a prediction:
    a :class:`Prediction`, or the nominal and vertex models as one set of channels
    (:class:`refgov.governor.uncertainty.MultiPrediction`)."""

    @property
    def version(self) -> Hashable:
        """Changes whenever the outputs change (row caches key on it)."""
        ...

    def augmented(self, z: np.ndarray) -> np.ndarray:
        """The augmented states xa of plan ``z`` (every model's, stacked)."""
        ...

    def outputs_by_step(self, z: np.ndarray, xa: np.ndarray | None = None) -> np.ndarray:
        """(m, ny, Np) the outputs of plan ``z`` at every physics step."""
        ...

    def rows(self, i: np.ndarray, j: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(g, G): output y at physics step j of sample i is g + G z."""
        ...


@dataclass
class Prediction:
    """The horizon's affine prediction for one linearisation.

    Built by :func:`predict`. Shapes (Np samples, Nu moves, nz = n Nu, k = 3n + 1,
    ny = 2n outputs: angles, then torques, m physics steps per sample):
        XA0: (k, Np+1) free augmented states [X_i; r_prev; 1], one column per sample.
        SA: (k, Np+1, nz) their dependence on z: column i of [S_i; E_i; 0].
        H2: (m ny, k) output maps, row j ny + c is H_j's row c: y_c(i, j) = H2[j ny + c] xa_i.

    MPC-NSL (:mod:`refgov.governor.free_response`) refines the outputs along the horizon:
        H2s: (S, m ny, k) one output map per segment of samples (each linearised at its
            own point of the nominal trajectory); ``seg[i]`` is sample i's segment. When
            None, every sample uses ``H2``.
        offset: (m, ny, Np) added to every output: the nonlinear correction, so that the
            outputs along the nominal plan are the nonlinear model's. None is zero.
        Zj: (m, nx, k) the state rows of Z^j, j < m, that carry xa_i through sample i.
        H2_first: sample 0's output maps where some were relinearised at the states the
            verification simulated (:meth:`relinearize_first`); None: its segment's.
        velocity_offset: (m, n, Np) added to the joint speeds that the speed rows read
            (:class:`refgov.governor.constraints.VelocityBound`): the simulated samples'
            speeds less the model's. None is zero.

    Methods that take a plan z also take ``xa``, the result of :meth:`augmented` for
    that z, so that one plan is propagated once.
    """

    n: int
    horizon: int
    control_horizon: int
    substeps: int
    r_prev: np.ndarray
    v: np.ndarray
    XA0: np.ndarray
    SA: np.ndarray
    H2: np.ndarray
    H2s: np.ndarray | None = None
    seg: np.ndarray | None = None
    offset: np.ndarray | None = None
    Zj: np.ndarray | None = None  # (m, nx, k) state rows of Z^j, j < m: inside a sample
    Zs: np.ndarray | None = None  # (k, k) one sample with r held (v in its affine column)
    H2_first: np.ndarray | None = None  # (m ny, k) sample 0's maps, rows relinearised
    Z: np.ndarray | None = None  # (k, k) one physics step with r held
    linear_enough: bool = False  # the free response found the linearisation exact enough
    version: int = 0  # bumped whenever ``offset`` changes (row caches key on it)
    velocity_offset: np.ndarray | None = None  # (m, n, Np) added to the predicted speeds

    @property
    def nz(self) -> int:
        return self.n * self.control_horizon

    def angle_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles at samples 0..Np as rows q = f + S z, channel-major: row
        c (Np+1) + i is joint c at sample i. Returns (f (n (Np+1),), S (n (Np+1), nz)).

        Sample 0 is the current state (its rows of S are zero).
        """
        n, Np1, nz = self.n, self.horizon + 1, self.nz
        return self.XA0[:n].reshape(n * Np1), self.SA[:n].reshape(n * Np1, nz)

    def augmented(self, z: np.ndarray) -> np.ndarray:
        """xa_i = [X_i; r_i; 1] for i = 0..Np as columns, shape (k, Np+1)."""
        k, Np1, nz = self.SA.shape
        return self.XA0 + np.dot(self.SA.reshape(k * Np1, nz), z).reshape(k, Np1)

    def references(self, z: np.ndarray, xa: np.ndarray | None = None) -> np.ndarray:
        """r_i for i = 0..Np-1, shape (Np, n)."""
        xa = self.augmented(z) if xa is None else xa
        nx = 2 * self.n
        return xa[nx : nx + self.n, :-1].T

    def states(self, z: np.ndarray, xa: np.ndarray | None = None) -> np.ndarray:
        """Predicted states X_0..X_Np at the samples, shape (Np+1, nx)."""
        xa = self.augmented(z) if xa is None else xa
        return xa[: 2 * self.n].T

    def outputs(self, z: np.ndarray) -> np.ndarray:
        """y(i, j) at every physics step of the horizon, shape (Np, m, ny)."""
        return self.outputs_by_step(z).transpose(2, 0, 1)

    def linear_outputs_by_step(self, xa: np.ndarray) -> np.ndarray:
        """The outputs without ``offset``, laid out (m, ny, Np) (a fresh array)."""
        Np = self.horizon
        shape = (self.substeps, 2 * self.n, Np)
        if self.H2s is None or self.seg is None:
            Y = np.dot(self.H2, xa[:, :Np])
        else:
            Y = np.empty((self.H2.shape[0], Np))
            for s, (a, b) in enumerate(_runs(self.seg)):
                Y[:, a:b] = np.dot(self.H2s[s], xa[:, a:b])
        if self.H2_first is not None:
            Y[:, 0] = np.dot(self.H2_first, xa[:, 0])
        return Y.reshape(shape)

    def map_of(self, i: int) -> np.ndarray:
        """The output maps (m ny, k) of sample i."""
        if i == 0 and self.H2_first is not None:
            return self.H2_first
        return self.H2 if self.H2s is None or self.seg is None else self.H2s[self.seg[i]]

    def relinearize_first(self, j: np.ndarray, torque_maps: np.ndarray) -> None:
        """Sample 0's torque rows at physics steps ``j`` from the torque maps
        [T_x, T_r, t_c] (len(j), n, k) taken at those steps' states: y = T Z^j xa_0."""
        Zj = self.intra()
        n, ny = self.n, 2 * self.n
        nx = 2 * n
        H = self.map_of(0).copy()
        for jj, T in zip(j.tolist(), torque_maps, strict=True):
            # T Z^j: the state rows from Zj, the reference and constant rows carried as is
            rows = np.dot(T[:, :nx], Zj[jj])
            rows[:, nx:] += T[:, nx:]
            if self.v.any():  # the disturbance's share inside the sample, as in H2
                rows[:, -1] += (jj / self.substeps) * np.dot(T[:, :nx], self.v)
            H[jj * ny + n : (jj + 1) * ny] = rows
        self.H2_first = H
        self.version += 1

    def shift_free(self, s: int, error: np.ndarray) -> None:
        """Move the free states X_s .. X_Np by a state ``error`` (nx,) at the start of
        sample s, carried by the model: X_i += A^(i-s) error (a verified sample ended
        elsewhere than the model had it)."""
        if self.Zs is None:
            raise ValueError("shift_free needs the sample map Zs")
        nx = 2 * self.n
        A = self.Zs[:nx, :nx]
        d = np.asarray(error, dtype=float).copy()
        for i in range(s, self.horizon + 1):
            self.XA0[:nx, i] += d
            d = np.dot(A, d)
        self.version += 1

    def first_sample(self, xa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`sample` 0."""
        return self.sample(xa, 0)

    def intra(self) -> np.ndarray:
        """Zj, the state rows of Z^j for j < m (computed on first use)."""
        if self.Zj is None:
            if self.Z is None:
                raise ValueError("the intra-sample powers need Z")
            nx, m = 2 * self.n, self.substeps
            k = self.Z.shape[0]
            eye = np.eye(k)[:nx]
            rows = row_powers(self.Z[:nx], self.Z, m - 1)[0].reshape(m - 1, nx, k)
            self.Zj = np.concatenate((eye[None], rows), axis=0)
        return self.Zj

    def sample_states(self, xa: np.ndarray, i: int) -> np.ndarray:
        """The states of sample i at every physics step (m, nx) of the plan ``xa``."""
        m = self.substeps
        states = np.dot(self.intra(), xa[:, i])
        if self.v.any():
            states += (np.arange(m) / m)[:, None] * self.v[None, :]
        return states

    def sample_outputs(self, xa: np.ndarray, i: int) -> np.ndarray:
        """The outputs of sample i at every physics step (m, ny), offset included."""
        y = np.dot(self.map_of(i), xa[:, i]).reshape(self.substeps, 2 * self.n)
        if self.offset is not None:
            y += self.offset[:, :, i]
        return y

    def sample(self, xa: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample i of the plan whose augmented states are ``xa``: its states at every
        physics step (m, nx) and its outputs there (m, ny), offset included."""
        return self.sample_states(xa, i), self.sample_outputs(xa, i)

    def outputs_by_step(self, z: np.ndarray, xa: np.ndarray | None = None) -> np.ndarray:
        """y(i, j) for every physics step, laid out (m, ny, Np): cheap to reduce over j."""
        xa = self.augmented(z) if xa is None else xa
        Y = self.linear_outputs_by_step(xa)
        if self.offset is not None:
            Y += self.offset
        return Y

    def rows(self, i: np.ndarray, j: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of output y at physics step j of sample i: (g (rows,), G (rows, nz)),
        y = g + G z."""
        ny = 2 * self.n
        if self.H2s is None or self.seg is None:
            h = self.H2[j * ny + y]  # (rows, k)
        else:
            h = self.H2s[self.seg[i], j * ny + y]
        if self.H2_first is not None and np.any(i == 0):
            first = i == 0
            h = h.copy()
            h[first] = self.H2_first[j[first] * ny + y[first]]
        g = np.einsum("rk,kr->r", h, self.XA0[:, i])
        if self.offset is not None:
            g = g + self.offset[j, y, i]
        G = np.einsum("rk,krz->rz", h, self.SA[:, i, :])
        return g, G


def _runs(seg: np.ndarray) -> list[tuple[int, int]]:
    """[first, last + 1) of each run of equal values in the non-decreasing ``seg``."""
    edges = np.flatnonzero(np.diff(seg)) + 1
    bounds = [0, *edges.tolist(), int(seg.size)]
    return list(itertools.pairwise(bounds))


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
    k = nx + n + 1
    Z = np.concatenate((lin.closed, _identity(k)[nx:]))
    # output rows H = [[I 0 0 0], [T_x T_r t_c]] and their intra-sample propagation
    H = np.concatenate((_identity(k)[:n], lin.torque))
    H2, squares = row_powers(H, Z, m)
    while len(squares) < m.bit_length():  # a square for every bit of m
        squares.append(np.dot(squares[-1], squares[-1]))
    Zs = _power(squares, m)
    if v.any():
        Zs = Zs.copy()
        Zs[:nx, -1] += v
        H2[:, -1] += np.outer(_ramp(m), np.dot(H[:, :nx], v)).ravel()
    # sample level: top rows of Zs^i, i = 0..Np
    T = row_powers(_identity(k)[:nx], Zs, Np + 1)[0].reshape(Np + 1, nx, k)
    xa0 = np.concatenate((x0, r_prev, _ONE))
    XA0 = np.empty((k, Np + 1))
    XA0[:nx] = np.dot(T, xa0).T
    XA0[nx:] = xa0[nx:, None]
    # forced part: S_i[:, block p] = W_{i-p} B for i > p (W_0 B = 0 covers i = p), and the
    # reference rows E_i (cached template)
    SA = _forced_template(Np, Nu, n).copy()
    WB = T[:, :, nx : nx + n].transpose(1, 0, 2)  # (nx, Np+1, n)
    for p in range(Nu):
        SA[:nx, p:, p * n : (p + 1) * n] = WB[:, : Np + 1 - p]
    return Prediction(
        n=n,
        horizon=Np,
        control_horizon=Nu,
        substeps=m,
        r_prev=np.asarray(r_prev, dtype=float),
        v=v,
        XA0=XA0,
        SA=SA,
        H2=H2,
        Zs=Zs,
        Z=Z,
    )


_CACHE: dict[tuple[object, ...], np.ndarray] = {}


def _cached(key: tuple[object, ...], build: Callable[[], np.ndarray]) -> np.ndarray:
    if key not in _CACHE:
        value = build()
        value.setflags(write=False)
        _CACHE[key] = value
    return _CACHE[key]


def _identity(k: int) -> np.ndarray:
    return _cached(("eye", k), lambda: np.eye(k))


_ONE = np.ones(1)
_ONE.setflags(write=False)


def _ramp(m: int) -> np.ndarray:
    """j / m for j = 0..m-1: how much of a sample's disturbance has entered by step j."""
    return _cached(("ramp", m), lambda: np.arange(m) / m)


def _mask(Np: int, Nu: int) -> np.ndarray:
    """mask[i, p] = (p <= i): move p already applied at sample i."""
    return _cached(("mask", Np, Nu), lambda: np.arange(Nu)[None, :] <= np.arange(Np)[:, None])


def move_matrix(Np: int, Nu: int, n: int) -> np.ndarray:
    """E with r_i - r_prev = (E z)[i n:(i+1) n], shape (Np n, Nu n) (cached, read-only)."""
    return _cached(("move", Np, Nu, n), lambda: np.kron(_mask(Np, Nu).astype(float), np.eye(n)))


def _forced_template(Np: int, Nu: int, n: int) -> np.ndarray:
    """SA with only its reference rows filled: r_i - r_prev = E_i z for i = 0..Np."""

    def build() -> np.ndarray:
        nx, k = 2 * n, 3 * n + 1
        SA = np.zeros((k, Np + 1, Nu * n))
        E = move_matrix(Np + 1, Nu, n).reshape(Np + 1, n, Nu * n)
        SA[nx : nx + n] = E.transpose(1, 0, 2)
        return SA

    return _cached(("forced", Np, Nu, n), build)
