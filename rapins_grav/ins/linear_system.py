"""A linear system driven by white noise, x' = F x + w: its exact discretization over a step (Van Loan) and the
propagation of its mean and covariance through the discrete transitions, with no measurement. Batched over axis 0
(one system per epoch); the units are the state's. `ins.error_model` discretizes its F(t), Qc(t) per fusion epoch
with them.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def van_loan(F: np.ndarray, Q: np.ndarray, dt: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization (Van Loan 1978) of x' = F x + w, E[w w^T] = Q delta(t), batched over axis 0.

    Parameters
    ----------
    F : ndarray, shape (m, n, n)
        System matrices, 1/s in the state's units.
    Q : ndarray, shape (m, n, n)
        White-noise spectral densities, state units squared per s.
    dt : float or ndarray, shape (m,)
        Step of each discretization, s.

    Returns
    -------
    phi : ndarray, shape (m, n, n)
        exp(F dt).
    qd : ndarray, shape (m, n, n)
        int_0^dt exp(F s) Q exp(F s)^T ds, state units squared (symmetrized).

    Notes
    -----
    Where the noise reaches only some of the states (`_noise_reach`: an INS error model's random-constant sensor
    errors), phi is exp(F dt) of the n states and qd the Van Loan integral of the reached ones, zero elsewhere: the
    same matrices to rounding at a quarter of the 2n x 2n exponential's arithmetic.
    """
    m, n, _ = F.shape
    r = _noise_reach(F, Q)
    if 0 < r.size < n:   # the states no noise reaches have none of it: Van Loan on the others alone
        dtb = np.broadcast_to(np.asarray(dt, dtype=float), (m,))[:, None, None]
        phi = scipy.linalg.expm(F * dtb)
        _, q_r = whole_van_loan(np.ascontiguousarray(F[:, r][:, :, r]), np.ascontiguousarray(Q[:, r][:, :, r]), dt)
        qd = np.zeros((m, n, n))
        qd[:, r[:, None], r[None, :]] = q_r
        return phi, qd
    return whole_van_loan(F, Q, dt)


def whole_van_loan(F: np.ndarray, Q: np.ndarray, dt: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`van_loan` by the 2n x 2n exponential of all n states (the reference of its reduced form; same arguments
    and returns)."""
    m, n, _ = F.shape
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (m,))[:, None, None]
    M = np.zeros((m, 2 * n, 2 * n))
    M[:, :n, :n] = -F * dt
    M[:, :n, n:] = Q * dt
    M[:, n:, n:] = np.transpose(F, (0, 2, 1)) * dt
    E = scipy.linalg.expm(M)
    phi = np.transpose(E[:, n:, n:], (0, 2, 1))
    qd = phi @ E[:, :n, n:]
    return phi, 0.5 * (qd + np.transpose(qd, (0, 2, 1)))


def _noise_reach(F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The states the noise reaches in any of the systems (m, n, n), sorted indices: those Q drives and, closed under
    F, every state whose derivative reads a reached one. No unreached state reads a reached one (F is block-
    triangular, reached first), so the unreached (random constants, states driven by them alone) respond to no
    noise: their rows and columns of the discrete noise are zero, and the reached block of it is the Van Loan
    integral of the reached block of F and Q alone."""
    reach = (Q != 0).any(axis=(0, 1)) | (Q != 0).any(axis=(0, 2))
    reads = (F != 0).any(axis=0)            # reads[i, j]: the derivative of state i reads state j
    while True:
        grown = reach | reads[:, reach].any(axis=1)
        if np.array_equal(grown, reach):
            return np.flatnonzero(reach)
        reach = grown


def propagate(phi: np.ndarray, q: np.ndarray, x0: np.ndarray, p0: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """Mean and covariance of the error state through the epoch transitions, with no measurements.

    Parameters
    ----------
    phi : ndarray, shape (K-1, n, n)
        Transition matrices Phi_k from epoch k to k+1.
    q : ndarray, shape (K-1, n, n)
        Process-noise covariances Q_k, state units squared.
    x0 : ndarray, shape (n,)
        Initial mean, state units.
    p0 : ndarray, shape (n, n), optional
        Initial covariance; without it only the mean is propagated.

    Returns
    -------
    x : ndarray, shape (K, n)
        Mean at every epoch.
    P : ndarray, shape (K, n, n) or None
        Covariance at every epoch (None without `p0`).
    """
    k = phi.shape[0] + 1
    x = np.empty((k, x0.size))
    x[0] = x0
    for i in range(k - 1):
        x[i + 1] = phi[i] @ x[i]
    if p0 is None:
        return x, None
    P = np.empty((k, x0.size, x0.size))
    P[0] = p0
    for i in range(k - 1):
        P[i + 1] = phi[i] @ P[i] @ phi[i].T + q[i]
    return x, P
