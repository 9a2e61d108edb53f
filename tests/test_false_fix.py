"""The reusable pieces of studies.false_fix on analytic problems where the answer is known."""

import numpy as np
import pytest

from rapins_grav.estimation.problem import FusionProblem, true_position
from rapins_grav.ins.earth import radii
from rapins_grav.studies import fix_diagnostics as fd

LAT0, LON0 = np.radians(30.0), np.radians(135.0)
R_M, R_N = (float(r) for r in radii(np.array(LAT0)))
COS0 = np.cos(LAT0)


def local(lat, lon):
    """Local north/east metres of (lat, lon) about the origin (the scale of the origin: the maps below are defined
    in these coordinates, so their gradients per metre are exact up to ~1e-3 over tens of km)."""
    return (np.asarray(lat) - LAT0) * R_M, (np.asarray(lon) - LON0) * R_N * COS0


def map_from(f, fn, fe):
    def sample(lat, lon):
        n, e = local(lat, lon)
        return f(n, e), fn(n, e), fe(n, e)
    return sample


def problem(map_sample, true_n, true_e, offset, sigma=0.5, seed=0, n_meas=240):
    """A 2-state problem (north, east error, constant): the INS track is the true track plus `offset` (INS - true)."""
    rng = np.random.default_rng(seed)
    lat_t, lon_t = LAT0 + true_n / R_M, LON0 + true_e / (R_N * COS0)
    lat_i, lon_i = lat_t + offset[0] / R_M, lon_t + offset[1] / (R_N * COS0)
    z = map_sample(lat_t, lon_t)[0] + sigma * rng.standard_normal(n_meas)
    K = n_meas
    return FusionProblem(
        epoch_time_s=np.arange(K) * 60.0, transition=np.tile(np.eye(2), (K - 1, 1, 1)),
        process_cov=np.zeros((K - 1, 2, 2)), prior_mean=np.zeros(2), prior_cov=np.eye(2) * 1e8,
        meas_epoch=np.arange(K), meas_time_s=np.arange(K) * 60.0, meas_value_mgal=z, meas_lat_ins_rad=lat_i,
        meas_lon_ins_rad=lon_i, meas_linear=np.zeros((K, 2)), meas_sigma_mgal=np.full(K, sigma), i_north=0,
        i_east=1, map_sample=map_sample, robust="none")


def diagonal_track(n_meas=240, length_m=60e3):
    s = np.linspace(0.0, length_m, n_meas)
    return s / np.sqrt(2), s / np.sqrt(2)


def test_grid_posterior_recovers_a_known_offset():
    # an isotropic field of bumps, 8 km scale, 10 mGal: identifiable everywhere
    f = lambda n, e: 10 * np.sin(n / 8e3) * np.cos(e / 6e3) + 4 * np.cos((n + e) / 11e3)  # noqa: E731
    fn = lambda n, e: 10 / 8e3 * np.cos(n / 8e3) * np.cos(e / 6e3) - 4 / 11e3 * np.sin((n + e) / 11e3)  # noqa: E731
    fe = lambda n, e: -10 / 6e3 * np.sin(n / 8e3) * np.sin(e / 6e3) - 4 / 11e3 * np.sin((n + e) / 11e3)  # noqa: E731
    ms = map_from(f, fn, fe)
    tn, te = diagonal_track()
    offset = (1800.0, -2600.0)
    p = problem(ms, tn, te, offset)
    u = np.arange(-6000.0, 6001.0, 100.0)
    post = fd.offset_posterior(p, np.arange(p.n_meas), np.zeros((p.n_meas, 2)), u, u)
    # the spread from the map's information (0.5 mGal over gradients ~1e-3 mGal/m, de-meaned): tens of metres;
    # the mean is within 3 of its own sigmas of the truth, and exactly on it without noise
    sd = np.sqrt(np.diag(post.cov_m2))
    assert np.all(sd < 200.0)
    assert np.all(np.abs(post.mean_m - offset) < 3 * sd + 50.0)     # + half a grid step
    assert post.modes[0][2] > 0.95
    exact = fd.offset_posterior(problem(ms, tn, te, offset, sigma=0.01), np.arange(p.n_meas),
                                np.zeros((p.n_meas, 2)), u, u)
    assert exact.mean_m == pytest.approx(offset, abs=1.0)
    # a wrong reference moves the posterior by exactly that reference
    post2 = fd.offset_posterior(p, np.arange(p.n_meas), np.tile([1000.0, 0.0], (p.n_meas, 1)), u, u)
    assert post2.mean_m == pytest.approx(post.mean_m - [1000.0, 0.0], abs=1e-6)


def test_grid_posterior_is_bimodal_on_a_map_with_two_equally_good_offsets():
    # periodic in east with period 10 km: offsets 10 km apart predict the same measurements
    lam = 10e3
    f = lambda n, e: 6 * np.sin(n / 7e3) + 8 * np.cos(2 * np.pi * e / lam)  # noqa: E731
    fn = lambda n, e: 6 / 7e3 * np.cos(n / 7e3) + 0 * e  # noqa: E731
    fe = lambda n, e: -8 * 2 * np.pi / lam * np.sin(2 * np.pi * e / lam) + 0 * n  # noqa: E731
    ms = map_from(f, fn, fe)
    tn, te = diagonal_track()
    p = problem(ms, tn, te, (0.0, 0.5 * lam), seed=1)
    un = np.arange(-3000.0, 3001.0, 100.0)
    ue = np.arange(-0.75 * lam, 0.75 * lam + 1.0, 100.0)       # holds the two modes +-lam/2 and no third
    post = fd.offset_posterior(p, np.arange(p.n_meas), np.zeros((p.n_meas, 2)), un, ue)
    assert len(post.modes) == 2
    (n1, e1, m1), (n2, e2, m2) = post.modes
    assert sorted([e1, e2]) == pytest.approx([-0.5 * lam, 0.5 * lam], abs=150.0)
    assert abs(n1) < 150.0 and abs(n2) < 150.0
    assert 0.35 < m2 <= m1 < 0.65                               # equally good: each about half the mass
    # the Gaussian summary of a bimodal posterior is wide: its spread covers both modes
    assert np.sqrt(post.cov_m2[1, 1]) > 0.4 * lam
    # a prior centred on one of them (the INS) takes the ambiguity away
    post_p = fd.offset_posterior(p, np.arange(p.n_meas), np.zeros((p.n_meas, 2)), un, ue,
                                 prior_mean_m=[0.0, 0.5 * lam], prior_cov_m2=np.eye(2) * 2000.0 ** 2)
    assert post_p.modes[0][1] == pytest.approx(0.5 * lam, abs=150.0) and post_p.modes[0][2] > 0.9


def test_profile_cost_is_the_random_walk_cost_of_the_track():
    # no gravity: the minimum over nothing else is the prior + process cost of the pinned track itself
    K, q, p0 = 50, 25.0 ** 2, 100.0 ** 2
    rng = np.random.default_rng(3)
    track = np.cumsum(rng.normal(0, 25.0, (K, 2)), axis=0)
    ms = map_from(lambda n, e: 0 * n, lambda n, e: 0 * n, lambda n, e: 0 * n)
    p = FusionProblem(
        epoch_time_s=np.arange(K) * 60.0, transition=np.tile(np.eye(2), (K - 1, 1, 1)),
        process_cov=np.tile(np.eye(2) * q, (K - 1, 1, 1)), prior_mean=np.zeros(2), prior_cov=np.eye(2) * p0,
        meas_epoch=np.zeros(0, int), meas_time_s=np.zeros(0), meas_value_mgal=np.zeros(0),
        meas_lat_ins_rad=np.zeros(0), meas_lon_ins_rad=np.zeros(0), meas_linear=np.zeros((0, 2)),
        meas_sigma_mgal=np.zeros(0), i_north=0, i_east=1, map_sample=ms)
    c = fd.profile_cost(p, track, pin_sigma_m=1e-3)
    expect = 0.5 * (np.sum(track[0] ** 2) / p0 + np.sum(np.diff(track, axis=0) ** 2) / q)
    assert c["cost_dynamics"] == pytest.approx(expect, rel=1e-4)
    assert c["cost_gravity"] == 0.0


def test_map_hessian_and_curvature_term_of_a_quadratic_map():
    a, b = 2e-6, -1e-6                               # mGal/m^2
    f = lambda n, e: 0.5 * a * n ** 2 + b * n * e  # noqa: E731
    ms = map_from(f, lambda n, e: a * n + b * e, lambda n, e: b * n)
    n = np.array([0.0, 5e3, -3e3])
    lat, lon = true_position(LAT0 + n / R_M, np.full(3, LON0), np.zeros(3), np.zeros(3))
    H = fd.map_hessian(ms, lat, lon)
    assert H[:, 0, 0] == pytest.approx(a, rel=1e-3)
    assert H[:, 0, 1] == pytest.approx(b, rel=1e-3) and H[:, 1, 0] == pytest.approx(b, rel=1e-3)
    assert np.abs(H[:, 1, 1]).max() < 1e-3 * a
    s = 1000.0
    mean, sd = fd.curvature_term(H, np.tile(np.eye(2) * s ** 2, (3, 1, 1)))
    assert mean == pytest.approx(0.5 * a * s ** 2, rel=1e-3)
    # Monte Carlo of 0.5 e^T H e for e ~ N(0, s^2 I)
    e = np.random.default_rng(4).normal(0, s, (200_000, 2))
    qf = 0.5 * np.einsum("ri,ij,rj->r", e, H[0], e)
    assert sd[0] == pytest.approx(np.std(qf), rel=0.02)


def test_ins_consistency_of_draws_from_the_model():
    rng = np.random.default_rng(5)
    K, R = 6, 4000
    sig = np.linspace(100.0, 2000.0, K)
    cov = np.stack([np.array([[s ** 2, 0.3 * s ** 2], [0.3 * s ** 2, 0.8 * s ** 2]]) for s in sig])
    L = np.linalg.cholesky(cov)
    draws = np.einsum("kij,rkj->rki", L, rng.standard_normal((R, K, 2)))
    r = fd.ins_consistency(draws, cov)
    assert r["nees_mean"] == pytest.approx(2.0, abs=0.15)    # sd of the mean of R chi2(2) values: 2/sqrt(R) = 0.03
    assert r["var_ratio"] == pytest.approx(1.0, abs=0.1)
    # a model covariance half the truth's shows as NEES 4
    r2 = fd.ins_consistency(draws, 0.5 * cov)
    assert r2["nees_mean"] == pytest.approx(4.0, abs=0.3)
