"""The temporal PCRB recursions one epoch at a time: the checkpointed smoother is the full RTS recursion (and the
inverse of the full information matrix), a state block is the block of the full bound, and the smoother's peak
memory on a long problem stays at the checkpoints and one window, far below the (K, n, n) arrays it used to keep."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from rapins_grav.errors import InputError
from rapins_grav.estimation.pcrb import checkpoint_interval, pcrb_filter, pcrb_smoother
from rapins_grav.estimation.problem import FusionProblem


def linear_problem(rng, K: int, n: int = 4, per_epoch=(0, 1, 2), constant: bool = True
                   ) -> tuple[FusionProblem, np.ndarray]:
    """A random stable linear-Gaussian chain: (problem, H rows); some epochs without a measurement, some with two;
    with `constant`, the last state a random constant (no process noise: a singular Q)."""
    a = 0.3 * rng.standard_normal((n, n))
    phi = np.eye(n) + a / max(1.0, np.max(np.abs(np.linalg.eigvals(a))))
    lq = 0.2 * rng.standard_normal((n, n))
    q = lq @ lq.T + 1e-3 * np.eye(n)
    if constant:
        phi[-1] = 0.0
        phi[-1, -1] = 1.0
        q[-1] = q[:, -1] = 0.0
    counts = rng.choice(per_epoch, K)
    epoch = np.repeat(np.arange(K), counts)
    M = epoch.size
    H = rng.standard_normal((M, n))
    p = FusionProblem(epoch_time_s=60.0 * np.arange(K), transition=np.repeat(phi[None], K - 1, 0),
                      process_cov=np.repeat(q[None], K - 1, 0), prior_mean=np.zeros(n),
                      prior_cov=np.diag(rng.uniform(0.5, 4.0, n) ** 2), meas_epoch=epoch,
                      meas_time_s=60.0 * epoch + 1.0, meas_value_mgal=np.zeros(M), meas_lat_ins_rad=np.zeros(M),
                      meas_lon_ins_rad=np.zeros(M), meas_linear=np.zeros((M, n)),
                      meas_sigma_mgal=rng.uniform(0.5, 2.0, M), i_north=0, i_east=1, map_sample=lambda *a: None,
                      robust="none")
    return p, H


def dense_smoothing_bound(p: FusionProblem, H: np.ndarray) -> np.ndarray:
    """Diagonal blocks of the inverse of the full (K n x K n) information matrix of the chain (nonsingular Q):
    prior, process factors and the measurements."""
    K, n = p.n_epochs, p.n_states
    J = np.zeros((K * n, K * n))
    J[:n, :n] = np.linalg.inv(p.prior_cov)
    for k in range(K - 1):
        qi = np.linalg.inv(p.process_cov[k])
        a = np.hstack([-p.transition[k], np.eye(n)])          # x_{k+1} - Phi x_k
        J[k * n:(k + 2) * n, k * n:(k + 2) * n] += a.T @ qi @ a
    hw = H / p.meas_sigma_mgal[:, None]
    for j, k in enumerate(p.meas_epoch):
        J[k * n:(k + 1) * n, k * n:(k + 1) * n] += np.outer(hw[j], hw[j])
    C = np.linalg.inv(J)
    return np.array([C[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(K)])


def test_checkpointed_smoother_equals_full_recursion():
    p, H = linear_problem(np.random.default_rng(1), K=200)
    full = pcrb_smoother(p, H, window=p.n_epochs)      # one window: the unwindowed recursion
    for w in (1, 3, 14, 15, 64, 199):
        np.testing.assert_allclose(pcrb_smoother(p, H, window=w), full, rtol=1e-9, atol=0, err_msg=f"window {w}")
    np.testing.assert_allclose(pcrb_smoother(p, H), full, rtol=1e-9, atol=0)
    assert checkpoint_interval(200) == 15


def test_smoother_is_the_inverse_of_the_full_information_matrix():
    p, H = linear_problem(np.random.default_rng(2), K=40, constant=False)
    ps = pcrb_smoother(p, H)
    dense = dense_smoothing_bound(p, H)
    np.testing.assert_allclose(ps, dense, rtol=1e-6, atol=1e-9 * np.abs(dense).max())
    # the last epoch's smoothed bound is its filtered bound, every other one is below it
    pf = pcrb_filter(p, H)
    np.testing.assert_allclose(ps[-1], pf[-1], rtol=1e-12)
    assert np.all(np.einsum("kii->k", ps[:-1]) < np.einsum("kii->k", pf[:-1]))


def test_state_block_is_the_block_of_the_full_bound():
    p, H = linear_problem(np.random.default_rng(3), K=80)
    for fn in (pcrb_filter, pcrb_smoother):
        full = fn(p, H)
        np.testing.assert_array_equal(fn(p, H, states=[0, 1]), full[:, :2, :2])
        np.testing.assert_array_equal(fn(p, H, states=[3, 1]), full[:, [3, 1]][:, :, [3, 1]])
    with pytest.raises(InputError, match="states"):
        pcrb_smoother(p, H, states=[0, 4])
    with pytest.raises(InputError, match="window"):
        pcrb_smoother(p, H, window=0)


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_smoother_memory_is_bounded_on_a_long_problem():
    """K = 20,000 epochs of a 4-state chain: the position block of the checkpointed bound peaks at 1.7 MB
    (measured: the problem's whitened rows, the output and ~200 checkpoints), where the whole-array recursion kept
    four (K, n, n) arrays (information, filtered, predicted, smoothed: 10 MB) and one window (no checkpoints) keeps
    every epoch's filtered and predicted covariance (12 MB measured)."""
    K, n = 20_000, 4
    p, H = linear_problem(np.random.default_rng(4), K=K, n=n, per_epoch=(1,))
    peak = _peak_bytes(lambda: pcrb_smoother(p, H, states=[0, 1]))
    assert peak < 2.5e6, f"{peak / 1e6:.1f} MB"
    assert peak < 0.25 * 4 * K * n * n * 8
