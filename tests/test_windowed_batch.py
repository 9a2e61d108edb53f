"""The windowed batch smoother (estimation.windowed_batch) against the whole batch (estimation.batch) on problems
short enough for both, with windows forced small: exact on a linear-Gaussian problem, within measured tolerances with
the map-error nodes, never building a system longer than one window, and dispatched only above its threshold."""

from __future__ import annotations

import numpy as np
import pytest

from rapins_grav.estimation import graph
from rapins_grav.estimation import map_field as mf
from rapins_grav.estimation import windowed_batch as wb
from rapins_grav.estimation.batch import smooth_batch
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.ins.earth import radii

from analytic_map import LAT0, LON0, R0, AnalyticMap, cv_errors, cv_model  # noqa: E402
from test_fusion_core import make_case  # noqa: E402


def _spatial_problem(seed: int, K: int = 360, revisit: bool = False):
    """CV error model [dN, dE, dVn, dVe, bias] over K epochs of 60 s, a map error field of 2 mGal / 6 km read by nodes
    every 3 km; the track runs north at 5 m/s (with `revisit`, it turns back half way along the same line)."""
    rng = np.random.default_rng(seed)
    dt, speed = 60.0, 5.0
    phi1, q1 = cv_model(dt, q_v=1e-6, q_b=1e-7)
    x = cv_errors(rng, phi1, q1, np.array([300.0, 300.0, 0.02, 0.02, 1.0]), K)
    sd = np.array([300.0, 300.0, 0.02, 0.02, 1.0])
    t = np.arange(K) * dt
    n_t = speed * (np.minimum(t, t[-1] / 2) - np.maximum(t - t[-1] / 2, 0.0)) if revisit else speed * t
    lat_t, lon_t = LAT0 + n_t / R0, np.full(K, LON0)
    r_m, r_n = radii(lat_t)
    lat_i, lon_i = lat_t + x[:, 0] / r_m, lon_t + x[:, 1] / (r_n * np.cos(lat_t))
    mp, sig = AnalyticMap("waves"), 0.5
    c = np.zeros((K, 5))
    c[:, 4] = 1.0                                               # the gravimeter bias
    field = mf.build_field(lat_i, lon_i, 1000.0, mf.gaussian_covariance(2.0, 6e3), 3000.0)
    return FusionProblem(epoch_time_s=t, transition=np.repeat(phi1[None], K - 1, 0),
                         process_cov=np.repeat(q1[None], K - 1, 0), prior_mean=np.zeros(5),
                         prior_cov=np.diag(sd ** 2), meas_epoch=np.arange(K), meas_time_s=t,
                         meas_value_mgal=mp(lat_t, lon_t)[0] + x[:, 4] + rng.normal(0, sig, K),
                         meas_lat_ins_rad=lat_i, meas_lon_ins_rad=lon_i, meas_linear=c,
                         meas_sigma_mgal=np.full(K, sig), i_north=0, i_east=1, map_sample=mp, map_field=field)


def _horizontal(sol):
    return sol.mean[:, :2], np.sqrt(sol.pos_cov[:, 0, 0] + sol.pos_cov[:, 1, 1])


def test_linear_gaussian_problem_windowed_equals_the_whole_batch():
    """A planar map and no robust kernel: the problem is linear-Gaussian, where forward messages (filtered priors)
    and backward messages on the window boundaries are exact, so 1 h windows over 4 h give the whole batch's means
    and marginal variances to rounding."""
    prob, _, _, _ = make_case(np.random.default_rng(3), kind="plane", K=240, per_epoch=2, robust="none")
    full = smooth_batch(prob, max_iterations=10)
    win = smooth_batch(prob, max_iterations=10, window_h=1.0, windowed_above_h=0.0)
    assert full.converged and win.converged, win.message
    sd = np.sqrt(full.var)
    assert np.max(np.abs(win.mean - full.mean) / sd) < 1e-6
    assert np.max(np.abs(win.var / full.var - 1.0)) < 1e-6


@pytest.mark.parametrize("revisit", [False, True])
def test_spatial_nodes_windowed_agrees_with_the_whole_batch_within_measured_tolerances(revisit):
    """With map-error nodes (4 h, 1 h windows) the windows hold only the nodes their rows read and recompute a new
    node's prior on the parents present. Along a line the means agree within 0.06 sigma (RMS over the epochs;
    measured 0.014 and 0.028 on seeds 0, 1) and the sigma within 1 % at every epoch (measured -0.6 % .. +0.3 %).
    There and back, the nodes met 2 h before were retired and are created again from the prior: the loop closure is
    lost and the map error of the two passes is treated as independent, which is NOT conservative: the windowed
    sigma is smaller, by 4 % in RMS and 8 % at worst (measured 0.956 / 0.921 and 0.964 / 0.921; bounds 0.94 /
    0.90), and the means differ by 0.12 sigma RMS (bound 0.2)."""
    tol = dict(mean=0.2, rms_low=0.94, min_low=0.90, high=1.25) if revisit else \
        dict(mean=0.06, rms_low=0.99, min_low=0.99, high=1.01)
    for seed in range(2):
        p = _spatial_problem(seed, K=240, revisit=revisit)
        full = smooth_batch(p, max_iterations=30)
        win = smooth_batch(p, max_iterations=30, window_h=1.0, windowed_above_h=0.0)
        assert full.converged and win.converged, win.message
        (mf_, sf), (mw, sw) = _horizontal(full), _horizontal(win)
        d = np.hypot(*(mw - mf_).T)
        assert np.sqrt(np.mean((d / sf) ** 2)) < tol["mean"], (seed, np.sqrt(np.mean((d / sf) ** 2)))
        ratio = np.sqrt(np.mean(sw ** 2) / np.mean(sf ** 2))
        assert tol["rms_low"] < ratio < tol["high"], (seed, ratio)
        assert tol["min_low"] < np.min(sw / sf) and np.max(sw / sf) < tol["high"], (seed, np.min(sw / sf))
        assert win.node_mean_mgal.shape == (p.n_nodes,) and np.all(np.isfinite(win.node_sd_mgal))


def test_no_system_longer_than_one_window(monkeypatch):
    """Bounded memory: every GTSAM system the windowed batch builds spans at most one window (+1 boundary epoch)
    and the nodes its rows read, whatever the mission's length."""
    sizes = []
    init = graph.Normalized.__init__

    def recording(self, p):
        sizes.append((p.n_epochs, p.n_nodes))
        init(self, p)

    monkeypatch.setattr(graph.Normalized, "__init__", recording)
    p = _spatial_problem(0, K=300)
    sol = smooth_batch(p, max_iterations=30, window_h=1.0, windowed_above_h=0.0)
    assert sol.converged
    assert sizes and max(k for k, _ in sizes) <= 61
    assert max(n for _, n in sizes) < 0.5 * p.n_nodes


def test_dispatch_only_above_the_threshold():
    """Short missions stay one system (the default window and 0 give the same numbers); beyond WINDOWED_ABOVE
    windows the engine is the windowed one."""
    p = _spatial_problem(1, K=120)
    a = smooth_batch(p, max_iterations=30)
    b = smooth_batch(p, max_iterations=30, window_h=0.0)
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.var, b.var)
    assert not wb.windowed(p, 24.0)
    assert wb.windowed(p, 0.4) and not wb.windowed(p, 0.6) and wb.windowed(p, 0.6, above_h=0.0)
    assert not wb.windowed(p, 0.0, above_h=0.0)


def test_a_window_factorizes_by_qr_after_its_first_failed_cholesky():
    """A window's system that GTSAM's Cholesky finds indeterminate is factorized by QR from then on (the map-error
    model's fall-back, `map_error.SpatialMapError.eliminate`), without a failed Cholesky at every iteration; a
    window whose Cholesky succeeds keeps it, and the whole batch's systems are not touched."""
    import gtsam

    from rapins_grav.estimation.map_error import model_of
    from rapins_grav.estimation.windows import Window

    p = _spatial_problem(0, K=60)
    calls = []

    def call(order, *how):                    # a system whose Cholesky fails
        calls.append("qr" if how else "cholesky")
        if not how:
            raise RuntimeError("Indeterminant linear system detected")
        return "solved"

    win = Window(p, np.arange(p.n_nodes))
    g = win.base_graph()
    for _ in range(3):
        assert model_of(p).eliminate(win, g, win.factorization(call)) == "solved"
    assert calls == ["cholesky", "qr", "qr", "qr"] and win.qr
    ok = Window(p, np.arange(p.n_nodes))
    calls.clear()
    for _ in range(2):
        model_of(p).eliminate(ok, g, ok.factorization(lambda order, *how: calls.append(how) or "solved"))
    assert calls == [(), ()] and not ok.qr
    assert not hasattr(graph.Normalized(p), "factorization")
