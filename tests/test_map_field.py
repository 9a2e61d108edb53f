"""The map error as a spatial field (estimation.map_field) and the consistency monitor (estimation.monitor), on
problems whose answer is known: the sparse prior's implied covariance against its target, the interpolation error
against a Monte Carlo of the field, a revisit that only the spatial model can use, a flat map that must leave the
INS covariance as it is, and the monitor's false-alarm rate and detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rapins_grav.estimation import map_field as mf
from rapins_grav.estimation.batch import smooth_batch
from rapins_grav.estimation.fixed_lag import smooth_fixed_lag
from rapins_grav.estimation.forward import ForwardFilter
from rapins_grav.estimation.monitor import Monitor, MonitorConfig, run_monitor
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.ins.earth import radii

from analytic_map import LAT0, LON0, R0, AnalyticMap, cv_model  # noqa: E402


def lawnmower(n_lines=5, length_m=60e3, spacing_m=10e3, step_m=300.0):
    """(lat, lon) rad of a north-south lawnmower track starting at (LAT0, LON0)."""
    pts = []
    s = np.arange(0.0, length_m + 1, step_m)
    for k in range(n_lines):
        n = s if k % 2 == 0 else s[::-1]
        pts.append(np.column_stack([n, np.full_like(n, k * spacing_m)]))
    p = np.vstack(pts)
    return LAT0 + p[:, 0] / R0, LON0 + p[:, 1] / (R0 * np.cos(LAT0))


def correlation_e_folding(field: mf.MapErrorField, C: np.ndarray) -> float:
    """Distance where the implied correlation between node pairs falls to 1/e (binned mean)."""
    ne = field.node_ne_m
    d = np.hypot(*(ne[:, None, :] - ne[None, :, :]).transpose(2, 0, 1)).ravel()
    s = np.sqrt(np.diag(C))
    rho = (C / np.outer(s, s)).ravel()
    edges = np.arange(0.0, 40e3, 1e3)
    mid, prof = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (d > a) & (d <= b)
        if sel.sum() > 20:
            mid.append(0.5 * (a + b))
            prof.append(rho[sel].mean())
    mid, prof = np.array(mid), np.array(prof)
    i = int(np.argmax(prof < math.exp(-1)))
    return float(np.interp(math.exp(-1), [prof[i], prof[i - 1]], [mid[i], mid[i - 1]]))


@pytest.mark.parametrize("cov", [mf.gaussian_covariance(2.0, 10e3),
                                 mf.CovarianceModel((("markov2", 2.0, 10e3),)),
                                 mf.CovarianceModel((("gaussian", 2.0, 10e3), ("markov2", 1.5, 20e3)))])
def test_sparse_prior_matches_target_sigma_and_length(cov):
    """The Vecchia factors' implied node covariance has the target's sigma (within 5 %) and 1/e distance (within
    10 %) over a survey's corridor."""
    lat, lon = lawnmower()
    f = mf.build_field(lat, lon, 3000.0, cov, cov.e_folding_m / 2.0)
    C = mf.implied_covariance(f)
    sd = np.sqrt(np.diag(C))
    assert f.n_nodes > 100
    np.testing.assert_allclose(np.median(sd), cov.sigma_mgal, rtol=0.05)
    assert np.all(np.abs(sd / cov.sigma_mgal - 1) < 0.10), (sd.min(), sd.max())
    assert correlation_e_folding(f, C) == pytest.approx(cov.e_folding_m, rel=0.10)


def test_gaussian_needs_a_surrogate():
    """Why the prior is a Matern surrogate: the Gaussian itself, factorized the same way, misses the node sigma."""
    lat, lon = lawnmower(3)
    g = mf.gaussian_covariance(2.0, 10e3)
    f = mf.build_field(lat, lon, 3000.0, g, g.e_folding_m / 3.0)
    par, coef, sd = mf.vecchia(f.node_ne_m, g, 12)
    f_g = mf.MapErrorField(**{**f.__dict__, "prior_cov": g, "parents": par, "coef": coef, "cond_sd_mgal": sd})
    s = np.sqrt(np.diag(mf.implied_covariance(f_g)))
    assert np.max(np.abs(s / 2.0 - 1)) > 0.10
    assert mf.sparse_surrogate(g).e_folding_m == pytest.approx(10e3, rel=1e-6)


def test_interpolation_reproduces_quadratics_and_its_error_variance_matches_monte_carlo():
    lat, lon = lawnmower(2)
    cov = mf.gaussian_covariance(2.0, 10e3)
    h = 5000.0
    f = mf.build_field(lat, lon, 2000.0, cov, h)
    # a quadratic field of the node coordinates is read exactly (Catmull-Rom reproduces degree 2)
    q = lambda ne: 1.0 + 2e-4 * ne[:, 0] - 3e-4 * ne[:, 1] + 1e-8 * ne[:, 0] * ne[:, 1] + 2e-9 * ne[:, 0] ** 2
    rng = np.random.default_rng(0)
    pl = lat[::7] + rng.uniform(-1, 1, lat[::7].size) * 1500 / R0
    po = lon[::7] + rng.uniform(-1, 1, lat[::7].size) * 1500 / (R0 * np.cos(LAT0))
    ids, w, dn, de, inside = f.interpolate(pl, po)
    assert inside.all()
    r_m, r_n = radii(pl)
    pne = np.column_stack([(pl - f.lat0_rad) * r_m, (po - f.lon0_rad) * r_n * np.cos(pl)])
    np.testing.assert_allclose(np.sum(w * q(f.node_ne_m)[ids], 1), q(pne), atol=2e-3)
    # the interpolation error of a field with the target covariance: Monte Carlo against the formula
    grid = np.arange(0, 6) * h
    gy, gx = np.meshgrid(grid, grid, indexing="ij")
    nodes = np.column_stack([gy.ravel(), gx.ravel()])
    pts = np.column_stack([rng.uniform(2 * h, 3 * h, 300), rng.uniform(2 * h, 3 * h, 300)])
    allp = np.vstack([nodes, pts])
    D = np.hypot(*(allp[:, None, :] - allp[None, :, :]).transpose(2, 0, 1))
    L = np.linalg.cholesky(cov(D) + 1e-8 * np.eye(len(allp)))
    z = L @ rng.standard_normal((len(allp), 400))
    zn, zp = z[:36].reshape(6, 6, -1), z[36:]
    t = (pts - 2 * h) / h
    wu = mf._catmull_rom(t[:, 0])[0]
    wv = mf._catmull_rom(t[:, 1])[0]
    est = np.einsum("pi,pj,ijs->ps", wu, wv, zn[1:5, 1:5])
    mc = float(np.mean((est - zp) ** 2))
    assert mc == pytest.approx(mf.interpolation_error_variance(cov, h), rel=0.25)


def _line_there_and_back(K, dt, speed, loop_s):
    """Times (K,) and true positions of a track north along a line, a loop east and back, south along the line."""
    t = np.arange(K) * dt
    T = K * dt
    half = (T - loop_s) / 2
    n = np.where(t < half, speed * t, np.where(t < half + loop_s, speed * half, speed * (T - t)))
    e = np.where((t >= half) & (t < half + loop_s), 20e3 * np.sin(np.pi * (t - half) / loop_s), 0.0)
    return t, LAT0 + n / R0, LON0 + e / (R0 * np.cos(LAT0))


def _revisit_problem(seed, spatial: bool):
    """CV error model [dN, dE, dVn, dVe, bias]; a localized 4 mGal map-error bump at 10 km up the line; the line
    is passed north, then (after a 3 h loop) south."""
    rng = np.random.default_rng(seed)
    dt, K, speed = 60.0, 360, 5.0
    phi1, q1 = cv_model(dt, q_v=1e-6, q_b=1e-7)
    sd = np.array([200.0, 200.0, 0.02, 0.02, 1.0])
    x = np.empty((K, 5))
    x[0] = rng.normal(0, sd)
    lam, vec = np.linalg.eigh(q1)
    L = vec * np.sqrt(np.clip(lam, 0, None))
    for k in range(K - 1):
        x[k + 1] = phi1 @ x[k] + L @ rng.standard_normal(5)
    t, lat_t, lon_t = _line_there_and_back(K, dt, speed, 3 * 3600.0)
    mp = AnalyticMap("waves")
    n_t = (lat_t - LAT0) * R0
    e_t = (lon_t - LON0) * R0 * np.cos(LAT0)
    bump = 4.0 * np.exp(-(((n_t - 10e3) ** 2 + e_t ** 2) / (6e3) ** 2))       # map - truth, mGal
    r_m, r_n = radii(lat_t)
    lat_i, lon_i = lat_t + x[:, 0] / r_m, lon_t + x[:, 1] / (r_n * np.cos(lat_t))
    sig = 0.5
    z = mp(lat_t, lon_t)[0] - bump + x[:, 4] + rng.normal(0, sig, K)
    c = np.zeros((K, 5))
    c[:, 4] = 1.0
    phi = np.repeat(phi1[None], K - 1, 0)
    q = np.repeat(q1[None], K - 1, 0)
    cov = mf.gaussian_covariance(4.0, 6e3)
    kw = dict(epoch_time_s=t, transition=phi, process_cov=q, prior_mean=np.zeros(5), prior_cov=np.diag(sd ** 2),
              meas_epoch=np.arange(K), meas_time_s=t, meas_value_mgal=z, meas_lat_ins_rad=lat_i,
              meas_lon_ins_rad=lon_i, meas_sigma_mgal=np.full(K, sig), i_north=0, i_east=1, map_sample=mp,
              robust="none")
    if spatial:
        field = mf.build_field(lat_i, lon_i, 1000.0, cov, 3000.0)
        return FusionProblem(meas_linear=c, map_field=field, **kw), x, bump, field
    # temporal: a Gauss-Markov map-error state (tau = 0.886 L / V), as version 0.1
    tau = 0.886 * 6e3 / speed
    a = math.exp(-dt / tau)
    phi6 = np.zeros((K - 1, 6, 6))
    q6 = np.zeros((K - 1, 6, 6))
    phi6[:, :5, :5], q6[:, :5, :5] = phi, q
    phi6[:, 5, 5], q6[:, 5, 5] = a, 16.0 * (1 - a * a)
    p0 = np.diag(np.r_[sd ** 2, 16.0])
    c6 = np.column_stack([c, -np.ones(K)])
    kw.update(transition=phi6, process_cov=q6, prior_mean=np.zeros(6), prior_cov=p0)
    return FusionProblem(meas_linear=c6, **kw), x, bump, None


def test_revisit_spatial_model_recovers_the_map_offset_the_temporal_model_cannot():
    """The bump is learned on the way north and known on the way back (3 h later, far beyond the temporal state's
    1 h memory): the spatial nodes there hold ~4 mGal and the position on the second pass is better than with the
    temporal model, on every one of 4 seeds."""
    for seed in range(4):
        ps, x, bump, field = _revisit_problem(seed, True)
        pt, _, _, _ = _revisit_problem(seed, False)
        bs = smooth_batch(ps, max_iterations=30)
        bt = smooth_batch(pt, max_iterations=30)
        assert bs.converged and bt.converged
        # the node nearest the bump's centre
        r_m, _ = radii(field.node_lat_rad)
        n_node = (field.node_lat_rad - LAT0) * R0
        e_node = (field.node_lon_rad - LON0) * R0 * np.cos(LAT0)
        i = int(np.argmin(np.hypot(n_node - 10e3, e_node)))
        assert bs.node_mean_mgal[i] == pytest.approx(4.0 * math.exp(-(((n_node[i] - 10e3) ** 2 + e_node[i] ** 2)
                                                                    / 6e3 ** 2)), abs=3 * bs.node_sd_mgal[i] + 0.3)
        second = slice(len(x) // 2 + 90, None)
        err = lambda s: np.sqrt(np.mean(np.sum((s.mean[second, :2] - x[second, :2]) ** 2, 1)))
        assert err(bs) < 0.8 * err(bt), (seed, err(bs), err(bt))


def test_flat_map_leaves_the_ins_covariance():
    """No map information (a constant field): the fused position covariance is the prior propagated (the INS alone),
    within 5 %, for the batch and the online solution, spatial and temporal model."""
    ps, x, _, _ = _revisit_problem(0, True)
    pt, _, _, _ = _revisit_problem(0, False)
    flat = AnalyticMap("flat")
    for p in (ps, pt):
        from dataclasses import replace

        q = replace(p, map_sample=flat)
        P = q.prior_cov.copy()
        ins = [P[:2, :2].copy()]
        for k in range(q.n_epochs - 1):
            P = q.transition[k] @ P @ q.transition[k].T + q.process_cov[k]
            ins.append(P[:2, :2].copy())
        ins = np.array(ins)
        for sol in (smooth_batch(q, max_iterations=10), smooth_fixed_lag(q, lag_s=3600.0)):
            np.testing.assert_allclose(np.sqrt(sol.pos_cov[:, 0, 0]), np.sqrt(ins[:, 0, 0]), rtol=0.05)
            np.testing.assert_allclose(np.sqrt(sol.pos_cov[:, 1, 1]), np.sqrt(ins[:, 1, 1]), rtol=0.05)


def _plane_innovations(true_sigma_factor: float, K: int = 20000, seed: int = 1, adapt: bool = False):
    """Innovations of the forward filter on a linear (plane-map) CV problem whose real noise is true_sigma_factor
    times the modelled one; with `adapt`, the monitor runs causally and its lambda scales the modelled variance of
    the following measurements (the online rule). Returns (t, nu, S, lambda per step)."""
    rng = np.random.default_rng(seed)
    dt = 60.0
    phi1, q1 = cv_model(dt, q_v=1e-6, q_b=1e-7)
    sd = np.array([200.0, 200.0, 0.02, 0.02, 1.0])
    mp = AnalyticMap("plane")
    x = rng.normal(0, sd)
    t = np.arange(K) * dt
    H = np.zeros(5)
    hn, he = mp.plane_H(LAT0)
    H[:] = [hn, he, 0, 0, 1.0]
    p = FusionProblem(epoch_time_s=t[:3], transition=np.repeat(phi1[None], 2, 0),
                      process_cov=np.repeat(q1[None], 2, 0), prior_mean=np.zeros(5), prior_cov=np.diag(sd ** 2),
                      meas_epoch=[0], meas_time_s=[0.0], meas_value_mgal=[0.0], meas_lat_ins_rad=[LAT0],
                      meas_lon_ins_rad=[LON0], meas_linear=np.zeros((1, 5)), meas_sigma_mgal=[1.0], i_north=0,
                      i_east=1, map_sample=mp)
    ff = ForwardFilter(p)
    ff.phi = np.repeat(ff.phi[:1], K, 0)
    ff.q = np.repeat(ff.q[:1], K, 0)
    lam, vec = np.linalg.eigh(q1)
    L = vec * np.sqrt(np.clip(lam, 0, None))
    mon = Monitor(MonitorConfig())
    nu, s, lam = np.empty(K), np.empty(K), np.ones(K)
    for k in range(K):
        if k:
            ff.predict()
            x = phi1 @ x + L @ rng.standard_normal(5)
        z = H @ x + rng.normal(0, true_sigma_factor)
        lam[k] = mon.scale if adapt else 1.0
        w = 1.0 / math.sqrt(lam[k])
        nu[k], s[k] = ff.update(H * ff.s * w, np.zeros(0, dtype=np.int64), np.zeros(0), resid=z * w)   # no nodes
        mon.add(float(t[k]), nu[k], s[k])
    return t, nu, s, lam


def test_monitor_false_alarm_rate_is_within_2x_of_design_on_a_correct_model():
    """Pooled over 4 missions of 333 h each (8000 windows): the rate of failed windows is within 2x of the design
    1 % (a single mission's rate scatters by +-0.5 %: its overlapping windows are ~300 independent ones)."""
    failed = windows = 0
    stat = []
    for seed in range(1, 5):
        t, nu, s, _ = _plane_innovations(1.0, seed=seed)
        m = run_monitor(t, nu, s, MonitorConfig(block_s=600.0, window_blocks=6, false_alarm=0.01)).summary()
        failed += m["failed_windows"]
        windows += m["windows"]
        stat.append(m["mean_statistic_per_block"])
    assert 0.005 <= failed / windows <= 0.02, failed / windows
    assert np.mean(stat) == pytest.approx(1.0, abs=0.05)


def test_monitor_fires_on_a_3x_wrong_noise_and_adapts_by_the_measured_ratio():
    """A gravimeter sigma 3x the model's: nearly every window fails; run causally, the adaptation settles at the
    true variance ratio (9) and the adapted innovations are consistent again."""
    t, nu, s, _ = _plane_innovations(3.0, K=3000)
    assert run_monitor(t, nu, s, MonitorConfig()).summary()["failed_fraction"] > 0.9
    t, nu, s, lam = _plane_innovations(3.0, K=6000, adapt=True)
    settled = lam[len(lam) // 2:]
    assert np.median(settled[settled > 1]) == pytest.approx(9.0, rel=0.35)
    z = nu[len(lam) // 2:] / np.sqrt(s[len(lam) // 2:])
    assert np.var(z) == pytest.approx(1.0, abs=0.35)


def test_batch_monitor_restores_consistency_under_a_3x_wrong_gravimeter_sigma():
    """The revisit problem with measurement noise 3x the model's: without the monitor the batch is overconfident;
    with it the alerts scale the variances and the mean NEES over 4 seeds drops by at least 40 %, below 2.8."""
    from dataclasses import replace

    from rapins_grav.estimation.pcrb import nees

    plain, adapted = [], []
    for seed in range(4):
        p, x, bump, _ = _revisit_problem(seed, True)
        rng = np.random.default_rng(100 + seed)
        z = p.meas_value_mgal + rng.normal(0, 2 * math.sqrt(2) * 0.5, p.n_meas)   # total sigma 3 x 0.5
        q = replace(p, meas_value_mgal=z)
        for out, mon in ((plain, None), (adapted, MonitorConfig())):
            s = smooth_batch(q, max_iterations=30, monitor=mon)
            out.append(float(np.mean(nees(s.mean[:, :2] - x[:, :2], s.pos_cov))))
            if mon is not None:
                assert s.monitor["failed_windows"] > 0
    print("NEES without / with the monitor:", np.round(plain, 2), np.round(adapted, 2))
    assert np.mean(plain) > 3.5, plain
    assert np.mean(adapted) < 0.6 * np.mean(plain) and np.mean(adapted) < 2.8, (plain, adapted)


def test_forward_filter_low_rank_and_retirement_match_the_dense_recursion():
    """The forward filter's pending low-rank updates and the retirement of nodes after their last use give the
    covariances of the plain dense recursion (every row folded in at once, every node kept) to rounding."""
    import rapins_grav.estimation.forward as fw

    p, _, _, field = _revisit_problem(1, True)
    rng = np.random.default_rng(3)
    ids, w, _, _, inside = field.interpolate(p.meas_lat_ins_rad, p.meas_lon_ins_rad)
    assert inside.all()
    H = np.zeros((p.n_meas, p.n_states))
    H[:, :2] = rng.normal(0.0, 2e-3, (p.n_meas, 2))
    H[:, 4] = 1.0
    below = fw.ForwardFilter.DENSE_BELOW
    try:
        fw.ForwardFilter.DENSE_BELOW = 0             # the pending low-rank updates at this small size too
        fast = fw.filtered_covariance(p, H, ids, -w)
    finally:
        fw.ForwardFilter.DENSE_BELOW = below
    retire = fw.retirement(field, ids, np.ones(p.n_meas, bool), np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1)))
    assert sum(r.size for r in retire) > 64          # the loop's nodes retire (and the block is compacted)
    rank, ret = fw.ForwardFilter.RANK, fw.retirement
    try:
        fw.ForwardFilter.RANK = 1
        fw.retirement = lambda f, ids, fed, bounds: [np.zeros(0, dtype=np.int64)] * (bounds.size - 1)
        dense = fw.filtered_covariance(p, H, ids, -w)
    finally:
        fw.ForwardFilter.RANK, fw.retirement = rank, ret
    scale = np.sqrt(np.einsum("kii->ki", dense))
    np.testing.assert_allclose(fast / (scale[:, :, None] * scale[:, None, :]),
                               dense / (scale[:, :, None] * scale[:, None, :]), atol=1e-9)
