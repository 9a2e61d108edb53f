"""Tests of the classical map-matching baselines (TERCOM, ICCP, PMF, EKF) on synthetic FusionProblems whose
answer is known: analytic maps with exact gradients, small linear error models, a truth and INS = truth + error."""

from __future__ import annotations


import numpy as np
import pytest

from rapins_grav.estimation.baselines.ekf import ekf
from rapins_grav.estimation.baselines.iccp import iccp
from rapins_grav.estimation.baselines.pmf import pmf
from rapins_grav.estimation.baselines.tercom import tercom
from rapins_grav.ins.earth import OMEGA_EARTH, radii
from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem

from analytic_map import LAT0, LON0, R0, AnalyticMap, cv_model  # noqa: E402  (shared test map)


def build(rng, mp, *, phi, q, p0, x0, K, dt=60.0, per_epoch=4, sigma=1.0, c_fn=None, speed=5.0,
          heading_deg=40.0, turn_s=None, track_n0=0.0, prior_mean=None):
    """A FusionProblem with states [dN, dE, ...], truth x_k = Phi x_{k-1} + w (from x0), INS = truth + error.
    c_fn(lat_ins) -> (M, n) linear part (default zeros). Truth track from (track_n0, 0) m at heading_deg; with
    turn_s a zigzag between heading_deg and heading_deg + 90 deg, switching every turn_s. Returns (problem, x (K, n))."""
    n = phi.shape[0]
    x = np.empty((K, n))
    x[0] = x0
    lam, vec = np.linalg.eigh(q)
    L = vec * np.sqrt(np.clip(lam, 0, None))
    for k in range(K - 1):
        x[k + 1] = phi @ x[k] + L @ rng.standard_normal(n)
    t_ep = np.arange(K) * dt
    kj = np.repeat(np.arange(K), per_epoch)
    tj = t_ep[kj] + (np.tile(np.arange(per_epoch), K) + 0.5) * dt / per_epoch
    h1 = np.deg2rad(heading_deg)
    h2 = h1 + np.pi / 2
    if turn_s is None:
        t1, t2 = tj, np.zeros_like(tj)
    else:                                  # zigzag: heading h1, h2, h1, ... switching every turn_s
        n_full = np.floor(tj / turn_s)
        part = tj - n_full * turn_s
        odd = n_full % 2 == 1
        t1 = np.ceil(n_full / 2) * turn_s + np.where(odd, 0.0, part)
        t2 = np.floor(n_full / 2) * turn_s + np.where(odd, part, 0.0)
    n_m = track_n0 + speed * (t1 * np.cos(h1) + t2 * np.cos(h2))
    e_m = speed * (t1 * np.sin(h1) + t2 * np.sin(h2))
    lat_t = LAT0 + n_m / R0
    lon_t = LON0 + e_m / (R0 * np.cos(LAT0))
    lat_i = lat_t + x[kj, 0] / radii(lat_t)[0]
    r_m_i, r_n_i = radii(lat_i)
    lat_i = lat_t + x[kj, 0] / r_m_i
    lon_i = lon_t + x[kj, 1] / (r_n_i * np.cos(lat_i))
    c = np.zeros((kj.size, n)) if c_fn is None else c_fn(lat_i)
    z = mp(lat_t, lon_t)[0] + np.einsum("mi,mi->m", c, x[kj]) + sigma * rng.standard_normal(kj.size)
    prob = FusionProblem(
        epoch_time_s=t_ep, transition=np.repeat(phi[None], K - 1, 0), process_cov=np.repeat(q[None], K - 1, 0),
        prior_mean=np.zeros(n) if prior_mean is None else prior_mean, prior_cov=p0, meas_epoch=kj,
        meas_time_s=tj, meas_value_mgal=z, meas_lat_ins_rad=lat_i, meas_lon_ins_rad=lon_i, meas_linear=c,
        meas_sigma_mgal=np.full(kj.size, sigma), i_north=0, i_east=1, map_sample=mp, robust="none")
    return prob, x


def c_five(lat_i):
    """Linear part of the 5-state model [dN, dE, dVn, dVe, bias]: normal-gravity error, Eotvos, bias."""
    c = np.zeros((lat_i.size, 5))
    c[:, 0] = 0.8e-3 * np.sin(2 * lat_i)
    c[:, 3] = 2 * OMEGA_EARTH * np.cos(lat_i) / 1e-5
    c[:, 4] = 1.0
    return c


def offset_case(off, *, seed=3, sigma=1.0, bias_mgal=3.0, K=120, kind="waves"):
    """A constant horizontal offset (no velocity error, frozen dynamics), a constant gravimeter bias, a track with a
    90 deg turn every 10 min: the answer of a window matcher is exactly `off`."""
    phi, _ = cv_model(60.0)
    q = np.diag([0.0, 0.0, 0.0, 0.0, 0.0])
    p0 = np.diag([2000.0**2, 2000.0**2, 0.05**2, 0.05**2, 4.0])
    mp = AnalyticMap(kind)
    prob, x = build(np.random.default_rng(seed), mp, phi=phi, q=q, p0=p0,
                    x0=np.array([off[0], off[1], 0.0, 0.0, bias_mgal]), K=K, sigma=sigma, c_fn=c_five, turn_s=600.0)
    return prob, x


def rms_h(sol, x, sl=slice(None)):
    return float(np.sqrt(np.mean(np.sum((sol.mean[sl, :2] - x[sl, :2]) ** 2, axis=1))))


# ----------------------------------------------------------------------------------------------------------------
# TERCOM


@pytest.mark.parametrize("metric", ["msd", "mad"])
def test_tercom_recovers_constant_offset(metric):
    off = np.array([1500.0, -1100.0])               # 1.9 km
    prob, x = offset_case(off)
    step = 100.0
    sol = tercom(prob, window_s=1800.0, search_radius_m=2500.0, grid_step_m=step, metric=metric)
    assert sol.converged, sol.message
    err = sol.mean[:, :2] - x[:, :2]
    assert np.max(np.abs(err)) <= 2 * step, np.max(np.abs(err))          # every epoch within two grid steps
    assert np.all(sol.mean[:, 2:] == 0) and np.all(np.isnan(sol.var[:, 2:]))
    # the spread covariance is honest: the error is within 3 sigma, and sigma is far below the search radius
    sd = np.sqrt(np.einsum("kii->ki", sol.pos_cov))
    assert np.all(np.abs(err) < 3 * sd + step / 2)
    assert np.max(sd) < 300.0
    # without de-meaning, the 3 mGal bias (comparable to the field's 6-12 mGal) is not removed: the MSD is worse
    raw = tercom(prob, window_s=1800.0, search_radius_m=2500.0, grid_step_m=step, metric=metric,
                 remove_bias=False)
    assert rms_h(raw, x) > rms_h(sol, x)


def test_tercom_flat_map_reports_large_uncertainty():
    prob, x = offset_case([500.0, 300.0], kind="flat")
    R = 2000.0
    sol = tercom(prob, window_s=1800.0, search_radius_m=R, grid_step_m=200.0)
    # no information: the likelihood is (nearly) uniform over the square, variance (2R)^2/12 per axis
    sd = np.sqrt(np.einsum("kii->ki", sol.pos_cov))
    assert np.all(sd > 0.8 * 2 * R / np.sqrt(12)), sd.min()
    cur = tercom(prob, window_s=1800.0, search_radius_m=R, grid_step_m=200.0, cov_method="curvature")
    assert np.all(np.sqrt(np.einsum("kii->ki", cur.pos_cov)) > 0.5 * 2 * R / np.sqrt(12))


# ----------------------------------------------------------------------------------------------------------------
# ICCP


@pytest.mark.parametrize("weighting", ["gradient", "none"])
def test_iccp_recovers_constant_offset(weighting):
    off = np.array([700.0, -500.0])
    prob, x = offset_case(off, sigma=0.3)
    sol = iccp(prob, window_s=1800.0, weighting=weighting)
    err = np.abs(sol.mean[:, :2] - x[:, :2])
    # classical (unweighted) ICCP is noisier: points of weak gradient take long noisy steps
    assert np.max(err) < (80.0 if weighting == "gradient" else 160.0), (np.max(err), sol.message)
    sd = np.sqrt(np.einsum("kii->ki", sol.pos_cov))
    assert np.max(sd) < 100.0


def test_iccp_from_tercom_start_on_large_offset():
    off = np.array([1500.0, -1100.0])
    prob, x = offset_case(off, sigma=0.3)
    coarse = tercom(prob, window_s=1800.0, search_radius_m=2500.0, grid_step_m=200.0)
    start = coarse.mean[0, :2]
    fine = iccp(prob, window_s=1800.0, initial_offset=start)
    assert rms_h(fine, x) < 0.6 * rms_h(coarse, x), (rms_h(fine, x), rms_h(coarse, x))
    assert rms_h(fine, x) < 60.0


# ----------------------------------------------------------------------------------------------------------------
# PMF


def rw_case(rng, kind="plane", K=60, q_pos=40.0**2, q_b=1e-3, bias=True, prior_sd=300.0, sigma=1.0, **kw):
    """[dN, dE(, b)] random walk, the linear-Gaussian model a PMF must reproduce."""
    n = 3 if bias else 2
    phi = np.eye(n)
    q = np.diag([q_pos, q_pos, q_b * 60.0][:n])
    p0 = np.diag([prior_sd**2, prior_sd**2, 4.0][:n])
    c_fn = (lambda lat: np.tile([0.0, 0.0, 1.0], (lat.size, 1))) if bias else None
    x0 = rng.normal(0, np.sqrt(np.diag(p0)))
    return build(rng, AnalyticMap(kind), phi=phi, q=q, p0=p0, x0=x0, K=K, sigma=sigma, c_fn=c_fn, **kw)


def kalman_filter(prob, mp):
    """Reference Kalman filter for the exactly linear (planar-map) problem."""
    hn, he = mp.plane_H(prob.meas_lat_ins_rad)
    H = prob.meas_linear.copy()
    H[:, 0] += hn
    H[:, 1] += he
    h0 = mp(prob.meas_lat_ins_rad, prob.meas_lon_ins_rad)[0]
    K, n = prob.n_epochs, prob.n_states
    xs, Ps = np.empty((K, n)), np.empty((K, n, n))
    x, P = prob.prior_mean.copy(), prob.prior_cov.copy()
    for k in range(K):
        if k:
            x = prob.transition[k - 1] @ x
            P = prob.transition[k - 1] @ P @ prob.transition[k - 1].T + prob.process_cov[k - 1]
        for j in np.flatnonzero(prob.meas_epoch == k):
            S = H[j] @ P @ H[j] + prob.meas_sigma_mgal[j] ** 2
            G = P @ H[j] / S
            x = x + G * (prob.meas_value_mgal[j] - h0[j] - H[j] @ x)
            P = P - np.outer(G, H[j] @ P)
        xs[k], Ps[k] = x, P
    return xs, Ps


@pytest.mark.parametrize("bias", [False, True])
def test_pmf_equals_kalman_filter_linear_gaussian(bias):
    prob, x = rw_case(np.random.default_rng(21), bias=bias)
    xk, Pk = kalman_filter(prob, prob.map_sample)
    sol = pmf(prob, grid_points=61, bias="marginal" if bias else "none", process_noise="block",
              bias_sigma_mgal=2.0, bias_rw_mgal2_s=1e-3)
    sd = np.sqrt(np.einsum("kii->ki", Pk[:, :2, :2]))
    assert np.max(np.abs(sol.mean[:, :2] - xk[:, :2]) / sd) < 0.05
    np.testing.assert_allclose(sol.pos_cov[:, [0, 1], [0, 1]], Pk[:, [0, 1], [0, 1]], rtol=0.05)
    corr = lambda P: P[:, 0, 1] / np.sqrt(P[:, 0, 0] * P[:, 1, 1])
    assert np.max(np.abs(corr(sol.pos_cov) - corr(Pk[:, :2, :2]))) < 0.03


@pytest.mark.xfail(strict=False, reason="known open issue: the two modes' weights drift apart (one mode dies "
                   "within ~15-60 epochs) although the data are mirror-symmetric; suspected grid re-spacing/"
                   "resampling asymmetry, not yet fixed")
def test_pmf_splits_mass_on_symmetric_map():
    """Ridge map even in north; the truth runs east at n = +s, the INS error is 0, the prior is centred between the
    hypotheses 0 and 2s (the track at n = -s): the measurements cannot tell them apart, the mass splits."""
    s = 3000.0
    mp = AnalyticMap("ridge")
    phi, q = np.eye(2), np.diag([60.0**2, 60.0**2])
    prob, x = build(np.random.default_rng(5), mp, phi=phi, q=q, p0=np.diag([2500.0**2, 1500.0**2]),
                    x0=np.zeros(2), K=15, sigma=3.0, heading_deg=90.0, track_n0=s, prior_mean=np.array([s, 0.0]))
    # modes ~100 m wide: a spacing of <= 45 m resolves them, 161 points still span both
    sol, grid = pmf(prob, bias="none", grid_points=161, max_step_m=45.0, grid_step_m=5.0, return_grid=True)
    pts, w = grid.points_m, grid.mass
    e_t = x[-1]
    near0 = np.hypot(pts[..., 0] - e_t[0], pts[..., 1] - e_t[1]) < 500.0
    near2 = np.hypot(pts[..., 0] - 2 * s - e_t[0], pts[..., 1] - e_t[1]) < 500.0
    assert 0.35 < w[near0].sum() < 0.65 and 0.35 < w[near2].sum() < 0.65, (w[near0].sum(), w[near2].sum())
    assert w[near0].sum() + w[near2].sum() > 0.95
    assert abs(sol.mean[-1, 0] - s) < 0.3 * s                  # the mean lies between the modes
    assert np.sqrt(sol.pos_cov[-1, 0, 0]) == pytest.approx(s, rel=0.15)
    assert np.sqrt(sol.pos_cov[-1, 1, 1]) < 300.0              # along the track it is well determined


def test_pmf_flat_map_keeps_prior_uncertainty():
    prob, x = rw_case(np.random.default_rng(4), kind="flat", bias=True)
    sol = pmf(prob)
    ol = 300.0**2 + np.arange(prob.n_epochs) * 40.0**2
    np.testing.assert_allclose(sol.pos_cov[:, 0, 0], ol, rtol=0.05)
    np.testing.assert_allclose(sol.pos_cov[:, 1, 1], ol, rtol=0.05)


def test_pmf_tracks_nonlinear_map():
    prob, x = rw_case(np.random.default_rng(6), kind="waves", K=90, q_pos=10.0**2, prior_sd=500.0, turn_s=1800.0)
    sol = pmf(prob)
    tail = slice(30, None)
    e = sol.mean[tail, :2] - x[tail, :2]
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(sol.pos_cov[tail]), e)
    sd = np.sqrt(np.mean(np.einsum("kii->k", sol.pos_cov[tail])))
    assert sd < 0.5 * 500.0                             # the map informs: well below the prior
    assert rms_h(sol, x, tail) < 2 * sd
    assert np.mean(nees) < 4.0


def test_pmf_conditional_equals_kalman_filter_constant_velocity():
    """[dN, dE, dVn, dVe] with a random velocity error driving the position (planar map: exactly linear-Gaussian).
    The default "conditional" prediction (grid moved by the regression on the velocity error, one-epoch conditional
    noise) reproduces the 4-state Kalman filter; the memoryless "marginal" random walk does not."""
    phi, q = cv_model(60.0)
    phi, q = phi[:4, :4], q[:4, :4]
    p0 = np.diag([300.0**2, 300.0**2, 0.05**2, 0.05**2])
    rng = np.random.default_rng(1)
    mp = AnalyticMap("plane")
    prob, x = build(rng, mp, phi=phi, q=q, p0=p0, x0=rng.normal(0, np.sqrt(np.diag(p0))), K=60)
    xk, Pk = kalman_filter(prob, mp)
    sd = np.sqrt(np.einsum("kii->ki", Pk[:, :2, :2]))
    sol = pmf(prob, bias="none")
    assert np.max(np.abs(sol.mean[:, :2] - xk[:, :2]) / sd) < 0.05
    np.testing.assert_allclose(sol.pos_cov[:, [0, 1], [0, 1]], Pk[:, [0, 1], [0, 1]], rtol=0.05)
    corr = lambda P: P[:, 0, 1] / np.sqrt(P[:, 0, 0] * P[:, 1, 1])
    assert np.max(np.abs(corr(sol.pos_cov) - corr(Pk[:, :2, :2]))) < 0.03
    sol_rw = pmf(prob, bias="none", process_noise="marginal")
    assert np.max(np.abs(sol_rw.mean[:, :2] - xk[:, :2]) / sd) > 0.15       # no memory of the velocity error


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_pmf_gauss_markov_bias_stays_consistent(seed):
    """A stationary Gauss-Markov measurement bias (2 mGal, tau 30 min, like the RAPINS map-error state): its
    open-loop variance does not grow, so the old "marginal" bias rate (~0) freezes the bias and the filter is
    overconfident; the default "process" rate (c Q c^T per epoch ~ 2 s^2 / tau) keeps the NEES near its chi^2(2)
    mean of 2."""
    dt, tau, sb = 60.0, 1800.0, 2.0
    f = np.exp(-dt / tau)
    phi = np.diag([1.0, 1.0, f])
    q = np.diag([10.0**2, 10.0**2, sb**2 * (1 - f * f)])
    p0 = np.diag([500.0**2, 500.0**2, sb**2])
    rng = np.random.default_rng(seed)
    prob, x = build(rng, AnalyticMap("waves"), phi=phi, q=q, p0=p0, x0=rng.normal(0, np.sqrt(np.diag(p0))),
                    K=120, c_fn=lambda lat: np.tile([0.0, 0.0, 1.0], (lat.size, 1)), turn_s=1800.0)
    tail = slice(30, None)

    def nees_sd(sol):
        e = sol.mean[tail, :2] - x[tail, :2]
        nees = np.mean(np.einsum("ki,kij,kj->k", e, np.linalg.inv(sol.pos_cov[tail]), e))
        return nees, np.sqrt(np.mean(np.einsum("kii->k", sol.pos_cov[tail])))

    sol = pmf(prob)
    nees, sd = nees_sd(sol)
    assert sd < 0.5 * 500.0                             # the map informs
    assert nees < 4.0
    assert rms_h(sol, x, tail) < 2 * sd
    nees_old, _ = nees_sd(pmf(prob, bias_rate="marginal"))
    assert nees_old > 8.0                               # the frozen bias: overconfident


def _diffusion_case():
    """A 61 x 61 posterior with cell-scale structure (a measurement-sharpened mass) and a sub-cell, correlated
    one-epoch covariance in index units (the sweep missions' PMF: sd 0.02-0.18 cells)."""
    x = np.arange(61) - 30.0
    w = np.exp(-0.5 * (x[:, None] ** 2 + x[None, :] ** 2) / 7.5**2)
    w = w * (1 + 0.5 * np.random.default_rng(0).standard_normal(w.shape) ** 2)
    s0, s1 = 0.05, 0.03
    return w / w.sum(), np.array([[s0 * s0, 0.9 * s0 * s1], [0.9 * s0 * s1, s1 * s1]])


def test_pmf_fast_fft_length_is_a_closer_linear_convolution(monkeypatch):
    """The diffusion's transform is circular over its length L: the fast odd length (75 for the 61-point grid)
    is closer to a (nearly) linear convolution, L = 301, than the padded grid's own prime length 67, and the even
    5-smooth length 72 is further than both (its Nyquist sample of the correlated Gaussian multiplier)."""
    import rapins_grav.estimation.baselines.pmf_diffusion as pd

    assert (pd.fft_length(61, 3), pd.fft_length(61, 3, "minimal")) == (75, 67)
    for n in range(11, 400, 2):
        L = pd.fft_length(n, 3)
        assert L >= n + 6 and L % 2 == 1 and pd._smooth_odd(L), (n, L)
    w, qi = _diffusion_case()
    default = pd._convolve(w, qi)

    def at(L):
        monkeypatch.setattr(pd, "fft_length", lambda n, pad, fft="fast": L)
        return pd._convolve(w, qi)

    wide = at(301)
    err = {L: np.abs(at(L) - wide).max() / w.max() for L in (67, 72, 75)}
    np.testing.assert_array_equal(at(75), default)
    assert err[75] < err[67] < err[72], err
    assert err[72] > 2.5 * err[75] and err[75] < 1e-4, err


def test_pmf_diffusion_keeps_mass_and_grows_variance_by_q():
    """The exact Gaussian multiplier: on a smooth mass inside the grid the convolution keeps the mass and adds
    exactly Q to the covariance (index units), a sub-cell Q included."""
    import rapins_grav.estimation.baselines.pmf as pm
    import rapins_grav.estimation.baselines.pmf_diffusion as pd

    x = np.arange(61) - 30.0
    w = np.exp(-0.5 * (x[:, None] ** 2 + x[None, :] ** 2) / 5.0**2)
    w /= w.sum()
    _, qi = _diffusion_case()
    for q in (qi, 40.0 * qi):
        out = pd._convolve(w, q)
        pts = np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1)
        _, cov_in = pm._moments(w, pts)
        _, cov_out = pm._moments(out / out.sum(), pts)
        assert abs(out.sum() - 1.0) < 1e-9
        np.testing.assert_allclose(cov_out - cov_in, q, atol=1e-5 * np.max(np.abs(q)))   # the tail leaving the grid


def test_pmf_fft_lengths_give_the_same_filter():
    """The transform length changes no physics: on a nonlinear map the filter with the fast length follows the
    one with the prime length within a few hundredths of its standard deviation."""
    prob, x = rw_case(np.random.default_rng(6), kind="waves", K=90, q_pos=10.0**2, prior_sd=500.0, turn_s=1800.0)
    fast, minimal = pmf(prob), pmf(prob, fft="minimal")
    sd = np.sqrt(np.einsum("kii->ki", minimal.pos_cov))
    assert np.max(np.abs(fast.mean[:, :2] - minimal.mean[:, :2]) / sd) < 0.05
    np.testing.assert_allclose(np.sqrt(np.einsum("kii->ki", fast.pos_cov)), sd, rtol=0.05)


# ----------------------------------------------------------------------------------------------------------------
# EKF


def test_ekf_equals_kalman_filter_on_planar_map():
    phi, q = cv_model(60.0)
    p0 = np.diag([300.0**2, 300.0**2, 0.05**2, 0.05**2, 4.0])
    rng = np.random.default_rng(1)
    mp = AnalyticMap("plane")
    prob, x = build(rng, mp, phi=phi, q=q, p0=p0, x0=rng.normal(0, np.sqrt(np.diag(p0))), K=80, c_fn=c_five)
    xk, Pk = kalman_filter(prob, mp)
    for lin in ("gradient", "plane"):
        sol = ekf(prob, linearization=lin)
        sd = np.sqrt(np.einsum("kii->ki", Pk))
        assert np.max(np.abs(sol.mean - xk) / sd) < 1e-6, lin
        np.testing.assert_allclose(sol.var, np.einsum("kii->ki", Pk), rtol=1e-6)


@pytest.mark.parametrize("lin", ["gradient", "plane"])
def test_ekf_converges_on_nonlinear_map(lin):
    phi, q = cv_model(60.0)
    p0 = np.diag([300.0**2, 300.0**2, 0.05**2, 0.05**2, 4.0])
    rng = np.random.default_rng(2)
    prob, x = build(rng, AnalyticMap("waves"), phi=phi, q=q, p0=p0, x0=np.array([250.0, -200.0, 0.02, -0.02, 1.5]),
                    K=120, c_fn=c_five, turn_s=2400.0)
    sol = ekf(prob, linearization=lin)
    tail = slice(60, None)
    sd = np.sqrt(np.mean(np.einsum("kii->k", sol.pos_cov[tail])))
    assert sd < 200.0                                   # prior: 300 m per axis
    assert rms_h(sol, x, tail) < 2 * sd, (rms_h(sol, x, tail), sd)


# ----------------------------------------------------------------------------------------------------------------
# Bad input


def test_bad_input_raises_input_error():
    prob, _ = offset_case([100.0, 100.0], K=20)
    with pytest.raises(InputError, match="window_s"):
        tercom(prob, window_s=0.0)
    with pytest.raises(InputError, match="grid_step_m"):
        tercom(prob, grid_step_m=-5.0)
    with pytest.raises(InputError, match="grid_step_m"):
        tercom(prob, grid_step_m=5000.0, search_radius_m=1000.0)
    with pytest.raises(InputError, match="metric"):
        tercom(prob, metric="ncc")
    with pytest.raises(InputError, match="window_s"):
        iccp(prob, window_s=-1.0)
    with pytest.raises(InputError, match="weighting"):
        iccp(prob, weighting="w")
    with pytest.raises(InputError, match="grid_step_m"):
        pmf(prob, grid_step_m=0.0)
    with pytest.raises(InputError, match="grid_points"):
        pmf(prob, grid_points=10)
    with pytest.raises(InputError, match="bias"):
        pmf(prob, bias="demean")
    with pytest.raises(InputError, match="process_noise"):
        pmf(prob, process_noise="walk")
    with pytest.raises(InputError, match="bias_rate"):
        pmf(prob, bias_rate="fast")
    with pytest.raises(InputError, match="fft"):
        pmf(prob, fft="slow")
    with pytest.raises(InputError, match="linearization"):
        ekf(prob, linearization="ukf")
    with pytest.raises(InputError, match="gate_sigma"):
        ekf(prob, gate_sigma=0.0)
