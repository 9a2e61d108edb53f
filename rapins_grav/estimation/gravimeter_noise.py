"""The processed gravimeter noise as a shaping-filter state (fusion.gravimeter_noise = "shaping").

The gravimeter's processing filter is known (`gravity.gravimeter_filter`: N identical first-order lags of section
time constant tau_s), so its output noise is white raw noise through that cascade, exactly. Carried as N states
s = (y_1, ..., y_N) (mGal) appended to the error state (block ``gravimeter_noise`` of `ins.state_layout`):

    tau_s y_1' = -y_1 + u,   tau_s y_i' = -y_i + y_{i-1} (i = 2..N),   E[u u] = S delta,

so F = (-I + L) / tau_s (L the subdiagonal ones) and Qc = (S / tau_s^2) e_1 e_1^T, with S chosen so that the
output y_N has the processed variance noise_mgal^2 in steady state (the stationary covariance P solves
F P + P F^T + Qc = 0). Over an epoch interval Delta the block is discretized exactly (Van Loan,
`ins.linear_system.van_loan`); the first epoch's prior on it is P. The measurement reads the output: a reading at
t_j attached to the epoch t_k reads C Phi(t_j - t_k) s_k for t_j >= t_k (C = e_N^T) and C Phi_b s_k for t_j < t_k,
with the stationary backward transition Phi_b = P Phi(t_k - t_j)^T P^-1; what the one epoch's state does not give,
C Q(|t_j - t_k|) C^T (forward; P - Phi_b P Phi_b^T backward, the same number for a stationary process), joins that
reading's white variance (4 % of noise_mgal^2 for a 30 s offset with the default filter). Its correlation with the
epoch's process noise is left out (the one approximation). The white budget then carries no gravimeter term
(`measurement_model.noise_budget`). Readings dropped in gaps leave the block to propagate.

The continuous cascade's autocorrelation is that of the filter at its processing step (the discrete poles are
exp(-dt / tau_s)) to O((dt / tau_s)^2): `processed_noise_autocorrelation` of `gravity.gravimeter_filter`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVIMETER_NOISE_MODELS = ("inflated", "shaping")   # fusion.gravimeter_noise: white inflated | shaping-filter state


@dataclass(frozen=True)
class ShapingFilter:
    """The processed gravimeter noise as the output of N first-order lags driven by white noise.

    Attributes
    ----------
    order : int
        N, the processing filter's number of sections (>= 1).
    section_time_constant_s : float
        tau_s of each section, s.
    noise_mgal : float
        The processed noise's sigma (the output's stationary sigma), mGal.
    """

    order: int
    section_time_constant_s: float
    noise_mgal: float

    @classmethod
    def of_gravimeter(cls, gcfg, noise_mgal: float) -> "ShapingFilter":
        """The shaping filter of a gravimeter's processing filter.

        Parameters
        ----------
        gcfg : gravity.gravimeter.GravimeterConfig
            Its `filter_order` and `filter_time_constant_s`.
        noise_mgal : float
            The processed noise's sigma, mGal.
        """
        from rapins_grav.gravity.gravimeter_filter import section_time_constant_s

        return cls(int(gcfg.filter_order), float(section_time_constant_s(gcfg)), float(noise_mgal))

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """F (N, N), 1/s, and Qc (N, N), mGal^2/s, of s' = F s + w (module docstring), Qc scaled so that the
        output's stationary variance is noise_mgal^2."""
        n, tau = self.order, self.section_time_constant_s
        F = (-np.eye(n) + np.eye(n, k=-1)) / tau
        Q = np.zeros((n, n))
        Q[0, 0] = 1.0 / tau ** 2
        return F, Q * (self.noise_mgal ** 2 / _lyapunov(F, Q)[-1, -1])

    def stationary_covariance(self) -> np.ndarray:
        """P (N, N), mGal^2: the steady-state covariance of the states (the first epoch's prior); P[-1, -1] is
        noise_mgal^2."""
        return _lyapunov(*self.continuous())

    def discretize(self, dt_s) -> tuple[np.ndarray, np.ndarray]:
        """Exact discretization over steps dt_s.

        Parameters
        ----------
        dt_s : array_like (m,)
            Steps, s.

        Returns
        -------
        phi, q : np.ndarray (m, N, N)
            Transition (dimensionless) and process-noise covariance, mGal^2.
        """
        from rapins_grav.ins.linear_system import van_loan

        dt = np.atleast_1d(np.asarray(dt_s, dtype=float))
        F, Q = self.continuous()
        m = dt.size
        return van_loan(np.broadcast_to(F, (m,) + F.shape).copy(), np.broadcast_to(Q, (m,) + Q.shape).copy(), dt)

    def autocorrelation(self, lag_s) -> np.ndarray:
        """The output's autocorrelation C Phi(|L|) P C^T / C P C^T at lags L (array_like, s): dimensionless."""
        lag = np.abs(np.atleast_1d(np.asarray(lag_s, dtype=float)))
        phi, _ = self.discretize(lag)
        P = self.stationary_covariance()
        return (phi @ P)[:, -1, -1] / P[-1, -1]

    def reading_rows(self, offset_s) -> tuple[np.ndarray, np.ndarray]:
        """The rows a reading at t_j = t_k + offset puts on its epoch's block, and the variance they leave out.

        Parameters
        ----------
        offset_s : array_like (M,)
            t_j - t_k of each reading, s (either sign).

        Returns
        -------
        rows : np.ndarray (M, N)
            mGal per mGal: C Phi(offset) (offset >= 0) or C Phi_b(-offset) (offset < 0); e_N for offset 0.
        residual_var : np.ndarray (M,)
            mGal^2, the output's variance given the epoch's block (0 at offset 0).
        """
        off = np.atleast_1d(np.asarray(offset_s, dtype=float))
        u, inv = np.unique(off, return_inverse=True)
        phi, q = self.discretize(np.abs(u))
        P = self.stationary_covariance()
        rows, var = phi[:, -1, :].copy(), q[:, -1, -1].copy()
        back = u < 0
        if back.any():
            phib = P[None] @ np.transpose(phi[back], (0, 2, 1)) @ np.linalg.inv(P)[None]
            rows[back] = phib[:, -1, :]
            var[back] = (P[None] - phib @ P[None] @ np.transpose(phib, (0, 2, 1)))[:, -1, -1]
        return rows[inv.ravel()], np.clip(var, 0.0, None)[inv.ravel()]

    def extend(self, epoch_time_s, phi_ins, q_ins, p0_ins) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The transitions, process noise and prior of the error states extended by the block (appended last).

        Parameters
        ----------
        epoch_time_s : np.ndarray (K,)
            s.
        phi_ins, q_ins : np.ndarray (K-1, n, n)
            The error model's epoch transitions (engineering units).
        p0_ins : np.ndarray (n, n)
            Its prior covariance.

        Returns
        -------
        (Phi (K-1, n+N, n+N), Q (K-1, n+N, n+N), P0 (n+N, n+N)): block-diagonal in the two parts.
        """
        n, N = np.shape(p0_ins)[0], self.order
        u, inv = np.unique(np.diff(np.asarray(epoch_time_s, dtype=float)), return_inverse=True)
        ph, qd = self.discretize(u)
        k = np.shape(phi_ins)[0]
        phi = np.zeros((k, n + N, n + N))
        q = np.zeros((k, n + N, n + N))
        phi[:, :n, :n], q[:, :n, :n] = phi_ins, q_ins
        phi[:, n:, n:], q[:, n:, n:] = ph[inv.ravel()], qd[inv.ravel()]
        p0 = np.zeros((n + N, n + N))
        p0[:n, :n] = p0_ins
        p0[n:, n:] = self.stationary_covariance()
        return phi, q, p0


def _lyapunov(F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """P with F P + P F^T + Q = 0 (F stable), symmetrized."""
    import scipy.linalg

    P = scipy.linalg.solve_continuous_lyapunov(F, -Q)
    return 0.5 * (P + P.T)
