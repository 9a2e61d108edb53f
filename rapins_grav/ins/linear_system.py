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
    """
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
