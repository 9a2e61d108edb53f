"""The filtering and smoothing PCRB of the spatial model by the chain given the nodes plus the nodes' posterior
(`estimation.pcrb_backward`), which `predict` uses instead of the live-node filter and GTSAM's Bayes tree: both are
the exact posterior covariances (a dense conditioning of the whole joint prior, independent arithmetic), the
smoothing one is the run's up to the factor graph's process-noise floor, the run's filtering one lies slightly
above (its re-entering nodes lose their correlations), and the checkpoint windows do not change a bit."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from rapins_grav.estimation.pcrb_backward import bounds, pcrb_split
from rapins_grav.ins.state_layout import INS

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


@functools.lru_cache(maxsize=1)
def _survey_rows(hours: float = 2.0):
    """(problem, H, node ids, H_n) of the survey's first `hours` along the true track, as `predict` makes them."""
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.measurement import true_jacobian
    from rapins_grav.mission.predict import predict_scenario

    cfg = load_scenario(ROOT / "scenarios" / "survey_lawnmower.toml", [f"duration_h={hours}"])
    pred = predict_scenario(cfg, seed=3)
    parts = pred.internals["parts"]
    H, ids, hn = true_jacobian(parts, pred.internals["traj"], pred.internals["env"])
    return parts.problem, H, ids, hn, pred


def _dense_posterior_blocks(p, H, ids, hn, states, filtering: bool = False):
    """The posterior covariance blocks of the epoch states by conditioning the joint Gaussian prior of all epoch
    states and nodes (state units, the problem's exact Q) on every row at once (`filtering`: on the rows up to the
    epoch)."""
    K, n, N = p.n_epochs, p.n_states, p.n_nodes
    f = p.map_field
    # the nodes' prior covariance from their Vecchia factors (mGal^2): n = B n + e, e ~ N(0, D)
    B = np.zeros((N, N))
    ok = f.parents >= 0
    np.add.at(B, (np.broadcast_to(np.arange(N)[:, None], f.parents.shape)[ok], f.parents[ok]), f.coef[ok])
    Li = np.linalg.inv(np.eye(N) - B)
    cov_n = Li @ np.diag(np.asarray(f.cond_sd_mgal) ** 2) @ Li.T
    # the chain's prior covariance, all pairs of epochs
    cov_x = np.zeros((K * n, K * n))
    P = p.prior_cov.copy()
    cov_x[:n, :n] = P
    for k in range(K - 1):
        phi, q = p.transition[k], p.process_cov[k]
        rows = slice(k * n, (k + 1) * n)
        cross = phi @ cov_x[rows, :(k + 1) * n]                    # Cov(x_k+1, x_j), j <= k
        cov_x[(k + 1) * n:(k + 2) * n, :(k + 1) * n] = cross
        cov_x[:(k + 1) * n, (k + 1) * n:(k + 2) * n] = cross.T
        P = phi @ P @ phi.T + q
        cov_x[(k + 1) * n:(k + 2) * n, (k + 1) * n:(k + 2) * n] = P
    M = p.n_meas
    Hx = np.zeros((M, K * n))
    Hn = np.zeros((M, N))
    for j in range(M):
        k = int(p.meas_epoch[j])
        Hx[j, k * n:(k + 1) * n] = H[j] / p.meas_sigma_mgal[j]
        np.add.at(Hn[j], ids[j], hn[j] / p.meas_sigma_mgal[j])
    cxh = cov_x @ Hx.T                                                 # Cov(x, y) (the nodes are independent of x)
    S = Hx @ cxh + Hn @ cov_n @ Hn.T + np.eye(M)
    sel = np.asarray(states)
    out = np.empty((K, sel.size, sel.size))
    for k in range(K):
        idx = k * n + sel
        r = np.searchsorted(p.meas_epoch, k, side="right") if filtering else M     # the rows conditioned on
        gain = np.linalg.solve(S[:r, :r], cxh[idx, :r].T)
        out[k] = cov_x[np.ix_(idx, idx)] - cxh[idx, :r] @ gain
    return out


def test_split_is_the_exact_posterior_and_the_runs_bound():
    from rapins_grav.estimation.pcrb import pcrb_filter_spatial, pcrb_smoother_spatial

    p, H, ids, hn, pred = _survey_rows()
    assert p.n_nodes > 0 and p.n_meas > 20
    filt_split, smooth = pcrb_split(p, H, ids, hn, states=INS.horizontal)
    exact = _dense_posterior_blocks(p, H, ids, hn, INS.horizontal)
    exact_fb = _dense_posterior_blocks(p, H, ids, hn, INS.horizontal, filtering=True)
    sig = lambda b: np.sqrt(b[:, 0, 0] + b[:, 1, 1])                    # noqa: E731
    for split, ref in ((smooth, exact), (filt_split, exact_fb)):
        np.testing.assert_allclose(split, ref, rtol=0, atol=1e-10 * float(np.max(ref)))
        np.testing.assert_allclose(sig(split), sig(ref), rtol=1e-10)
    # the run's: the Bayes tree, whose factor graph floors the process noise's eigenvalues (problem.COV_FLOOR)
    np.testing.assert_allclose(sig(smooth), sig(pcrb_smoother_spatial(p, H, ids, hn, states=INS.horizontal)),
                               rtol=1e-5)
    # the run's filtering bound against the exact one: a node that leaves the live block and comes back re-enters
    # without its correlations (pessimistic, slightly)
    filt = pcrb_filter_spatial(p, H, ids, hn, states=INS.horizontal)
    exact_f = sig(exact_fb)
    assert np.all(sig(filt) >= exact_f * (1 - 1e-9)) and np.allclose(sig(filt), exact_f, rtol=1e-3)
    # the later rows inform the earlier epochs: smoothing below filtering, well below mid-mission
    assert np.all(sig(smooth) <= exact_f * (1 + 1e-9))
    mid = p.n_epochs // 2
    assert sig(smooth)[mid] < 0.9 * exact_f[mid]


@pytest.mark.parametrize("window", [1, 5, None, 10_000])
@pytest.mark.parametrize("kept", [True, False])
def test_split_checkpoint_windows_are_bit_identical(window, kept, monkeypatch):
    """Every window, with the chain's covariances kept by the forward pass or recomputed from the checkpoints
    (`CHAIN_VALUES_MAX`), against the whole pass with them kept."""
    from rapins_grav.estimation import pcrb_backward

    p, H, ids, hn, _ = _survey_rows()
    assert 2 * p.n_epochs * p.n_states ** 2 <= pcrb_backward.CHAIN_VALUES_MAX
    whole = pcrb_split(p, H, ids, hn, states=INS.horizontal, window=p.n_epochs)
    if not kept:
        monkeypatch.setattr(pcrb_backward, "CHAIN_VALUES_MAX", 0)
    for a, b in zip(pcrb_split(p, H, ids, hn, states=INS.horizontal, window=window), whole):
        np.testing.assert_array_equal(a, b)
    if window == 5:          # all states, of which the horizontal block
        for a, b in zip(pcrb_split(p, H, ids, hn, window=window), whole):
            np.testing.assert_allclose(a[:, INS.horizontal][:, :, INS.horizontal], b, rtol=1e-12)


def test_bounds_chooses_and_predict_uses_it():
    from rapins_grav.estimation import pcrb_backward
    from rapins_grav.estimation.map_error import model_of

    p, H, ids, hn, pred = _survey_rows()
    model = model_of(p)
    filt, smooth = pcrb_split(p, H, ids, hn, states=INS.horizontal)
    np.testing.assert_allclose(pred.filtering, filt, rtol=1e-12)       # (predict's BLAS runs on one thread)
    np.testing.assert_allclose(pred.smoothing, smooth, rtol=1e-12)
    old = pcrb_backward.DENSE_NODES_MAX
    try:                                   # beyond the dense limit: the model's own bounds
        pcrb_backward.DENSE_NODES_MAX = p.n_nodes - 1
        f2, s2 = bounds(p, H, ids, hn, states=INS.horizontal)
        np.testing.assert_array_equal(f2, model.bound_filter(p, H, ids, hn, states=INS.horizontal))
        np.testing.assert_array_equal(s2, model.bound_smoother(p, H, ids, hn, states=INS.horizontal))
    finally:
        pcrb_backward.DENSE_NODES_MAX = old
