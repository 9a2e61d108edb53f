"""`ins.linear_system.van_loan` discretizes only the states the noise reaches by the 2n x 2n Van Loan exponential:
the same Phi and Q_d as the whole system's exponential (`whole_van_loan`, the previous code) to rounding, on a
system with random constants (zero rows of F), a constant with noise that feeds nothing (a random walk) and dynamic
states driven by the constants; with every state reached, the whole exponential itself."""

from __future__ import annotations

import numpy as np

from rapins_grav.ins.linear_system import _noise_reach, van_loan, whole_van_loan


def test_reduced_van_loan_is_the_whole_one():
    rng = np.random.default_rng(4)
    m, n = 6, 7
    F = np.zeros((m, n, n))
    F[:, :4, :4] = rng.normal(0.0, 0.02, (m, 4, 4))      # dynamic states 0-3
    F[:, :4, 4:6] = rng.normal(0.0, 0.05, (m, 4, 2))     # driven by the constants 4, 5 (zero rows)
    F[:, 6, 6] = 0.0                                      # 6: a random walk that feeds nothing
    Q = np.zeros((m, n, n))
    L = rng.normal(0.0, 0.1, (m, 2, 2))
    Q[:, 1:3, 1:3] = L @ np.transpose(L, (0, 2, 1))       # noise on 1, 2 only (0 and 3 read them through F)
    Q[:, 6, 6] = 0.3
    assert _noise_reach(F, Q).tolist() == [0, 1, 2, 3, 6]
    dt = np.full(m, 60.0)
    phi, qd = van_loan(F, Q, dt)
    phi0, qd0 = whole_van_loan(F, Q, dt)
    np.testing.assert_allclose(phi, phi0, rtol=0, atol=1e-13 * np.abs(phi0).max())
    np.testing.assert_allclose(qd, qd0, rtol=0, atol=1e-13 * np.abs(qd0).max())
    assert np.all(qd[:, 4:6, :] == 0.0) and np.all(qd[:, :, 4:6] == 0.0)
    # every state reached: the whole exponential, the same bits
    Qf = Q + 0.01 * np.eye(n)[None]
    for a, b in zip(van_loan(F, Qf, dt), whole_van_loan(F, Qf, dt)):
        np.testing.assert_array_equal(a, b)
