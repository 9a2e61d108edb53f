"""Tests of the generic fusion core (problem, GTSAM smoothers, PCRB, NEES, basin search) on synthetic problems
whose answer is known: an analytic 2-D gravity map, a 5-state constant-velocity error model, a truth and an INS
track = truth + error, simulated measurements with known noise."""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.linalg

from rapins_grav.ins.earth import OMEGA_EARTH, radii
from rapins_grav.errors import InputError
from rapins_grav.estimation.ambiguity import basin_search
from rapins_grav.estimation.pcrb import nees, pcrb_filter, pcrb_smoother
from rapins_grav.estimation.problem import FusionProblem, sample_map_safe
from rapins_grav.estimation.batch import smooth_batch
from rapins_grav.estimation.fixed_lag import smooth_fixed_lag

from analytic_map import LAT0, LON0, R0, AnalyticMap, cv_model  # noqa: E402  (shared test map)


def make_case(rng, *, kind="waves", K=120, dt=60.0, per_epoch=4, sigma=1.0, pos_sigma=300.0, x0_err=None,
              prior_pos_sigma=None, robust="huber", blunder_frac=0.0, blunder_sigma=50.0, speed=5.0, turn_s=None,
              extent_m=np.inf, prior_mean=None, model=None):
    """Return (problem, truth error (K, n), true positions (lat, lon) at the measurements, map).
    model: optional (phi, q, prior sd) of an n >= 5 state model whose first 5 states are those of cv_model."""
    mp = AnalyticMap(kind, extent_m)
    if model is None:
        phi1, q1 = cv_model(dt)
        sd = np.array([pos_sigma, pos_sigma, 0.05, 0.05, 2.0])
    else:
        phi1, q1, sd = model
    ns = len(sd)
    p0 = np.diag(sd**2)
    if prior_pos_sigma is not None:
        p0[0, 0] = p0[1, 1] = prior_pos_sigma**2
    x = np.empty((K, ns))
    x[0] = rng.normal(0, sd) if x0_err is None else x0_err
    lam, vec = np.linalg.eigh(q1)
    L = vec * np.sqrt(np.clip(lam, 0, None))
    for k in range(K - 1):
        x[k + 1] = phi1 @ x[k] + L @ rng.standard_normal(ns)
    t_ep = np.arange(K) * dt
    M = K * per_epoch
    kj = np.repeat(np.arange(K), per_epoch)
    tj = t_ep[kj] + (np.tile(np.arange(per_epoch), K) + 0.5) * dt / per_epoch
    # truth track: heading 40 deg, after turn_s heading 130 deg
    hd1, hd2 = np.deg2rad(40), np.deg2rad(130)
    t1 = tj if turn_s is None else np.minimum(tj, turn_s)
    t2 = np.zeros_like(tj) if turn_s is None else np.maximum(tj - turn_s, 0)
    n_m = speed * (t1 * np.cos(hd1) + t2 * np.cos(hd2))
    e_m = speed * (t1 * np.sin(hd1) + t2 * np.sin(hd2))
    lat_t = LAT0 + n_m / R0
    lon_t = LON0 + e_m / (R0 * np.cos(LAT0))
    # INS = truth + error, in angles at the INS latitude (inverse of true_position)
    r_m, r_n = radii(lat_t)
    lat_i = lat_t + x[kj, 0] / r_m
    r_m_i, r_n_i = radii(lat_i)
    lat_i = lat_t + x[kj, 0] / r_m_i
    lon_i = lon_t + x[kj, 1] / (r_n_i * np.cos(lat_i))
    c = np.zeros((M, ns))
    c[:, 0] = 0.8e-3 * np.sin(2 * lat_i)          # normal-gravity error, mGal/m
    c[:, 3] = 2 * OMEGA_EARTH * np.cos(lat_i) / 1e-5   # Eotvos, mGal per m/s
    c[:, 4] = 1.0
    v_true = AnalyticMap(kind)(lat_t, lon_t)[0]       # the truth is not bounded by the map's extent
    z = v_true + np.einsum("mi,mi->m", c, x[kj]) + sigma * rng.standard_normal(M)
    if blunder_frac:
        nb = int(round(blunder_frac * M))
        idx = rng.choice(M, nb, replace=False)
        z[idx] += blunder_sigma * sigma * rng.choice([-1.0, 1.0], nb)
    prob = FusionProblem(
        epoch_time_s=t_ep, transition=np.repeat(phi1[None], K - 1, 0), process_cov=np.repeat(q1[None], K - 1, 0),
        prior_mean=np.zeros(ns) if prior_mean is None else prior_mean, prior_cov=p0, meas_epoch=kj, meas_time_s=tj,
        meas_value_mgal=z, meas_lat_ins_rad=lat_i, meas_lon_ins_rad=lon_i, meas_linear=c,
        meas_sigma_mgal=np.full(M, sigma), i_north=0, i_east=1, map_sample=mp, robust=robust,
        state_names=("dN", "dE", "dVn", "dVe", "bias") + tuple(f"gm{i}" for i in range(ns - 5)))
    return prob, x, (lat_t, lon_t), mp


def true_jacobian(prob, lat_t, lon_t):
    """H rows at the TRUE positions (what the PCRB needs): -grad on dN/dE (with the exact chain factors), plus c."""
    _, dn, de = prob.map_sample(lat_t, lon_t)
    r_m_t, r_n_t = radii(lat_t)
    r_m_i, r_n_i = radii(prob.meas_lat_ins_rad)
    H = prob.meas_linear.copy()
    H[:, 0] -= dn * r_m_t / r_m_i
    H[:, 1] -= de * r_n_t * np.cos(lat_t) / (r_n_i * np.cos(prob.meas_lat_ins_rad))
    return H


def kalman_rts(prob):
    """Independent numpy Kalman filter + RTS smoother for the exactly linear (planar-map) problem.
    h(x) = map(INS) + H x with H from the plane's closed form."""
    mp = prob.map_sample
    lat_i = prob.meas_lat_ins_rad
    r_m_i, r_n_i = radii(lat_i)
    H = prob.meas_linear.copy()
    H[:, 0] -= mp.g_plane[0] * R0 / r_m_i
    H[:, 1] -= mp.g_plane[1] * R0 * np.cos(LAT0) / (r_n_i * np.cos(lat_i))
    n0, e0 = mp.local(lat_i, prob.meas_lon_ins_rad)
    h0 = 10.0 + mp.g_plane[0] * n0 + mp.g_plane[1] * e0
    K, n = prob.n_epochs, prob.n_states
    xf = np.zeros((K, n)); pf = np.zeros((K, n, n)); xp = np.zeros((K, n)); pp = np.zeros((K, n, n))
    x, P = prob.prior_mean.copy(), prob.prior_cov.copy()
    for k in range(K):
        if k:
            x = prob.transition[k - 1] @ x
            P = prob.transition[k - 1] @ P @ prob.transition[k - 1].T + prob.process_cov[k - 1]
        xp[k], pp[k] = x, P
        sel = prob.meas_epoch == k
        if sel.any():
            Hk = H[sel]
            R = np.diag(prob.meas_sigma_mgal[sel] ** 2)
            S = Hk @ P @ Hk.T + R
            G = P @ Hk.T @ np.linalg.inv(S)
            x = x + G @ (prob.meas_value_mgal[sel] - h0[sel] - Hk @ x)
            P = (np.eye(n) - G @ Hk) @ P
            P = 0.5 * (P + P.T)
        xf[k], pf[k] = x, P
    xs, ps = xf.copy(), pf.copy()
    for k in range(K - 2, -1, -1):
        F = prob.transition[k]
        C = pf[k] @ F.T @ np.linalg.inv(pp[k + 1])
        xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])
        ps[k] = pf[k] + C @ (ps[k + 1] - pp[k + 1]) @ C.T
    return xf, pf, xs, ps, H


# ----------------------------------------------------------------------------------------------------------------


def test_batch_equals_rts_on_linear_model():
    prob, _, _, _ = make_case(np.random.default_rng(1), kind="plane", K=80, robust="none")
    _, _, xs, ps, _ = kalman_rts(prob)
    sol = smooth_batch(prob)
    assert sol.converged and sol.message == ""
    sd = np.sqrt(np.einsum("kii->ki", ps))
    assert np.max(np.abs(sol.mean - xs) / sd) < 1e-5          # mean: within 1e-5 posterior sigma
    np.testing.assert_allclose(sol.var, np.einsum("kii->ki", ps), rtol=1e-5)
    np.testing.assert_allclose(sol.pos_cov, ps[:, :2, :2], rtol=1e-5, atol=1e-6 * ps[0, 0, 0])
    assert sol.iterations <= 3                                    # linear: one Gauss-Newton step (+1 to confirm)


def test_fixed_lag_filtered_equals_kalman_filter():
    prob, _, _, _ = make_case(np.random.default_rng(2), kind="plane", K=60, robust="none")
    xf, pf, _, _, _ = kalman_rts(prob)
    sol = smooth_fixed_lag(prob, lag_s=600.0)
    assert sol.converged, sol.message
    sd = np.sqrt(np.einsum("kii->ki", pf))
    assert np.max(np.abs(sol.mean - xf) / sd) < 1e-5
    np.testing.assert_allclose(sol.var, np.einsum("kii->ki", pf), rtol=1e-5)
    np.testing.assert_allclose(sol.pos_cov, pf[:, :2, :2], rtol=1e-5, atol=1e-6 * pf[0, 0, 0])


def test_pcrb_equals_kalman_covariances_linear_gaussian():
    prob, _, (lat_t, lon_t), _ = make_case(np.random.default_rng(3), kind="plane", K=50, robust="none")
    _, pf, _, ps, H_lin = kalman_rts(prob)
    H = true_jacobian(prob, lat_t, lon_t)
    np.testing.assert_allclose(H, H_lin, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pcrb_filter(prob, H), pf, rtol=1e-7, atol=1e-9 * pf.max())
    np.testing.assert_allclose(pcrb_smoother(prob, H), ps, rtol=1e-7, atol=1e-9 * ps.max())


def test_monte_carlo_error_consistent_with_pcrb_and_nees():
    """Nonlinear map (correlation length ~2 km), prior 300 m: RMS position error vs the smoothing PCRB, and NEES."""
    seeds = np.random.SeedSequence(11).spawn(16)
    sq_err, bound, nees_all = [], [], []
    for ss in seeds:
        rng = np.random.default_rng(ss)
        prob, x, (lat_t, lon_t), _ = make_case(rng, kind="waves", K=90, robust="none")
        sol = smooth_batch(prob)
        assert sol.converged, sol.message
        e = sol.mean[:, :2] - x[:, :2]
        sq_err.append(np.sum(e**2, 1))
        bound.append(np.einsum("kii->k", pcrb_smoother(prob, true_jacobian(prob, lat_t, lon_t))[:, :2, :2]))
        nees_all.append(nees(e, sol.pos_cov))
    rms = np.sqrt(np.mean(sq_err))
    crb = np.sqrt(np.mean(bound))
    assert 1 / 1.5 < rms / crb < 1.5, (rms, crb)
    assert 0.5 * 2 <= np.mean(nees_all) <= 2 * 2, np.mean(nees_all)
    assert crb < 0.5 * 300.0 * np.sqrt(2)       # the map really informs: bound well below the prior


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_robust_kernel_rejects_blunders(kernel):
    rng_seed = 5
    clean, x, _, _ = make_case(np.random.default_rng(rng_seed), kind="waves", K=90, robust="none")
    dirty, _, _, _ = make_case(np.random.default_rng(rng_seed), kind="waves", K=90, robust="none",
                               blunder_frac=0.05, blunder_sigma=50.0)
    from dataclasses import replace
    rms = lambda s: np.sqrt(np.mean(np.sum((s.mean[:, :2] - x[:, :2]) ** 2, 1)))
    ref = rms(smooth_batch(clean))
    ls = rms(smooth_batch(dirty))
    rob_sol = smooth_batch(replace(dirty, robust=kernel))
    rob = rms(rob_sol)
    assert rob < 1.5 * ref, (rob, ref)
    assert ls > 2.5 * ref, (ls, ref)
    # the online smoother with GTSAM's robust noise model is not pulled off either
    fl = smooth_fixed_lag(replace(dirty, robust=kernel), lag_s=1800.0)
    fl_ls = smooth_fixed_lag(dirty, lag_s=1800.0)
    tail = slice(30, None)
    err = lambda s: np.sqrt(np.mean(np.sum((s.mean[tail, :2] - x[tail, :2]) ** 2, 1)))
    assert err(fl) < 0.6 * err(fl_ls), (err(fl), err(fl_ls))


def test_basin_search_recovers_large_offset_and_batch_follows():
    off_true = np.array([6000.0, -5000.0])       # ~3 correlation lengths (wavelengths 8-20 km)
    prob, x, _, _ = make_case(np.random.default_rng(8), kind="waves", K=60, robust="huber",
                              x0_err=np.array([*off_true, 0.0, 0.0, 0.0]), prior_pos_sigma=5000.0,
                              turn_s=900.0)
    res = basin_search(prob, window_s=1800.0, search_sigma_m=4000.0, grid_step_m=250.0, prior_sigma_m=5000.0)
    assert np.hypot(res.offset_north_m - off_true[0], res.offset_east_m - off_true[1]) <= 2 * 250.0
    assert not res.ambiguous and res.figure_of_merit >= 0.9
    assert res.cost_surface.shape == (res.grid_north_m.size, res.grid_east_m.size)
    good = smooth_batch(prob, initial_offset=(res.offset_north_m, res.offset_east_m))
    naive = smooth_batch(prob)
    err = lambda s: np.sqrt(np.mean(np.sum((s.mean[:, :2] - x[:, :2]) ** 2, 1)))
    post_sd = np.sqrt(np.mean(np.einsum("kii->k", good.pos_cov)))     # ~180 m: the bound of this 1 h case
    assert err(good) < 1.5 * post_sd and err(good) < 300.0, (err(good), post_sd)
    assert err(naive) > 1000.0, err(naive)        # Gauss-Newton from the prior mean locks onto a wrong basin
    via_init = smooth_batch(prob, init="basin", basin_kwargs=dict(window_s=1800.0, search_sigma_m=4000.0,
                                                                  grid_step_m=250.0))
    np.testing.assert_allclose(via_init.mean, good.mean, atol=1e-3)


def test_basin_search_flat_map_is_ambiguous():
    prob, _, _, _ = make_case(np.random.default_rng(9), kind="flat", K=40, prior_pos_sigma=5000.0)
    res = basin_search(prob, window_s=1800.0, search_sigma_m=4000.0, grid_step_m=250.0, prior_sigma_m=5000.0)
    assert res.ambiguous
    # posterior = prior: merit = 1 - exp(-r^2 / 2 sigma^2) for r = 3 steps, up to grid discretization
    assert res.figure_of_merit == pytest.approx(1 - np.exp(-(750.0**2) / (2 * 5000.0**2)), rel=0.1)
    # only the weak normal-gravity term (0.8 sin 2 lat mGal/km on dN) shapes the de-meaned MSD (~1 mGal^2 noise)
    assert np.nanmax(res.cost_surface) - np.nanmin(res.cost_surface) < 0.01


def test_outside_map_is_flagged_not_fatal():
    mp = AnalyticMap("waves", extent_m=2000.0)
    lat = LAT0 + np.array([0.0, 1000.0, 5000.0, -300.0]) / R0
    lon = np.full(4, LON0)
    v, dn, de, inside = sample_map_safe(mp, lat, lon)
    assert inside.tolist() == [True, True, False, True]
    np.testing.assert_allclose(v[inside], mp(lat[inside], lon[inside])[0])
    # a track that leaves the map: the batch smoother still returns, names the epoch of the first dropped point
    prob, _, _, _ = make_case(np.random.default_rng(4), kind="waves", K=40, extent_m=6000.0, robust="huber")
    sol = smooth_batch(prob)
    assert "outside the map" in sol.message and "epoch" in sol.message
    assert np.all(np.isfinite(sol.mean)) and np.all(sol.var > 0)


def test_bad_input_raises_input_error():
    prob, _, _, _ = make_case(np.random.default_rng(0), kind="plane", K=10)
    from dataclasses import replace
    with pytest.raises(InputError, match="meas_sigma_mgal"):
        replace(prob, meas_sigma_mgal=-prob.meas_sigma_mgal)
    with pytest.raises(InputError, match="transition"):
        replace(prob, transition=prob.transition[:-1])
    with pytest.raises(InputError, match="meas_linear"):
        replace(prob, meas_linear=prob.meas_linear[:, :3])
    with pytest.raises(InputError, match="prior_cov"):
        replace(prob, prior_cov=-prob.prior_cov)
    bad = prob.meas_value_mgal.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="finite"):
        replace(prob, meas_value_mgal=bad)
    with pytest.raises(InputError, match="robust"):
        replace(prob, robust="tukey")
    with pytest.raises(InputError, match="H"):
        pcrb_filter(prob, np.zeros((3, 5)))
    with pytest.raises(InputError):
        basin_search(prob, window_s=600.0, search_sigma_m=100.0, grid_step_m=1000.0, prior_sigma_m=100.0)


# ----------------------------------------------------------------------------------------------------------------
# Benchmark: 24 h, 60 s epochs, n = 13 states, 4 measurements per epoch.


def benchmark_problem(rng, K=1440, dt=60.0, per_epoch=4, n=13):
    """A 13-state synthetic problem: the 5 states of cv_model plus 8 first-order Gauss-Markov states (tau 1-6 h)
    feeding the velocity errors, discretized exactly (Van Loan)."""
    F = np.zeros((n, n))
    F[0, 2] = F[1, 3] = 1.0
    taus = np.linspace(1, 6, n - 5) * 3600.0
    for i, tau in enumerate(taus):
        F[5 + i, 5 + i] = -1.0 / tau
        F[2 + (i % 2), 5 + i] = 2e-7 * (1 + i)       # m/s^2 per unit of the GM state (accelerometer-bias like)
    Gq = np.zeros((n, n))
    Gq[2, 2] = Gq[3, 3] = 1e-8
    Gq[4, 4] = 1e-5
    for i in range(n - 5):
        Gq[5 + i, 5 + i] = 2.0 / taus[i]
    A = np.block([[-F, Gq], [np.zeros((n, n)), F.T]]) * dt
    E = scipy.linalg.expm(A)
    phi = E[n:, n:].T
    q = phi @ E[:n, n:]
    q = 0.5 * (q + q.T)
    sd = np.r_[np.full(2, 300.0), np.full(2, 0.05), 2.0, np.ones(n - 5)]
    prob, x, _, _ = make_case(rng, kind="waves", K=K, dt=dt, per_epoch=per_epoch, robust="huber",
                              model=(phi, q, sd), turn_s=6 * 3600.0)
    return prob, x


def benchmark_fusion(seed=0, lag_s=3600.0) -> dict:
    """Wall-clock seconds of smooth_batch and smooth_fixed_lag on the 24 h / 60 s / n = 13 / 4-per-epoch problem."""
    prob, x = benchmark_problem(np.random.default_rng(seed))
    t0 = time.perf_counter()
    b = smooth_batch(prob)
    t_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    f = smooth_fixed_lag(prob, lag_s=lag_s)
    t_fl = time.perf_counter() - t0
    mission = prob.epoch_time_s[-1] - prob.epoch_time_s[0] + 60.0
    return {"batch_s": t_batch, "batch_iterations": b.iterations, "batch_converged": b.converged,
            "fixed_lag_s": t_fl, "fixed_lag_update_median_ms": 1e3 * float(np.median(f.update_time_s)),
            "fixed_lag_update_max_ms": 1e3 * float(np.max(f.update_time_s)),
            "realtime_factor_fixed_lag": mission / t_fl, "n_epochs": prob.n_epochs, "n_meas": prob.n_meas,
            "batch_pos_rms_m": float(np.sqrt(np.mean(np.sum((b.mean[:, :2] - x[:, :2]) ** 2, 1)))),
            "fixed_lag_pos_rms_m": float(np.sqrt(np.mean(np.sum((f.mean[:, :2] - x[:, :2]) ** 2, 1))))}


@pytest.mark.slow
def test_benchmark_fusion_is_1000x_faster_than_real_time():
    res = benchmark_fusion()
    print(res)
    assert res["batch_converged"]
    assert res["realtime_factor_fixed_lag"] > 1000.0
    assert res["batch_s"] < 86.4


def test_fixed_lag_runs_1000x_faster_than_real_time_short():
    """4 h of the 13-state benchmark problem (the full 24 h run is the slow test above): the mean wall time per
    60 s epoch must stay below 60 ms, i.e. 1000x faster than real time; the estimate must stay on the truth basin."""
    prob, x = benchmark_problem(np.random.default_rng(1), K=240)
    sol = smooth_fixed_lag(prob, lag_s=3600.0)
    assert sol.converged, sol.message
    assert np.mean(sol.update_time_s) < 0.060, np.mean(sol.update_time_s)
    # the filtered position sigma shrinks well below the 300 m prior once the map has been seen
    sd = np.sqrt(np.mean(sol.pos_cov[-60:, 0, 0]))
    assert sd < 150.0
    assert np.sqrt(np.mean((sol.mean[-60:, 0] - x[-60:, 0]) ** 2)) < 3 * sd
