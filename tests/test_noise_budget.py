"""The equivalent-information white levels of the noise budget (estimation.noise_levels.information_levels,
docs/fusion.md "Equivalent-information white levels") and the budget measured against the truth
(studies.noise_budget)."""

import math

import numpy as np
import pytest

from rapins_grav.estimation.map_field import CovarianceModel
from rapins_grav.estimation.noise_levels import gaussian_correlation, information_levels

DELTA = 60.0


def _lowpass_rho(tau_s):
    """Autocorrelation of white noise through two first-order lags of time constant tau_s (continuous)."""
    return lambda t: (1.0 + np.abs(np.asarray(t, float)) / tau_s) * np.exp(-np.abs(np.asarray(t, float)) / tau_s)


def _toeplitz(rho, m, var):
    lag = np.abs(np.arange(m)[:, None] - np.arange(m)[None, :]) * DELTA
    return var * rho(lag)


def _gradient(m, period_s, seed=0):
    """A gradient along the track: a random-phase sum of sinusoids around `period_s` (mGal/m), both axes."""
    rng = np.random.default_rng(seed)
    t = np.arange(m) * DELTA
    g = np.zeros((m, 2))
    for _ in range(12):
        f = rng.uniform(0.7, 1.4) / period_s
        g += 1e-3 * np.column_stack([np.cos(2 * np.pi * f * t + rng.uniform(0, 6.3)),
                                     np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3))])
    return g


def _fit(g, C_true, w, c_e=None):
    """(actual, reported) trace of the covariance of a constant offset plus bias fitted with the white level w
    (and the map-error covariance c_e in the model) to readings with the noise covariance C_true."""
    m = g.shape[0]
    G = np.column_stack([g, np.ones(m)])
    C_m = w * np.eye(m) + (0.0 if c_e is None else c_e)
    WG = np.linalg.solve(C_m, G)
    P = np.linalg.inv(G.T @ WG)
    A = (P @ WG.T)[:2]
    return float(np.trace(A @ C_true @ A.T)), float(P[0, 0] + P[1, 1])


def test_white_term_keeps_its_variance():
    g = _gradient(600, 1200.0)
    lv = information_levels(g[:, 0], g[:, 1], DELTA, None, {"w": (0.49, lambda t: (np.asarray(t) == 0) * 1.0)}, 5.0)
    assert lv["w"] == pytest.approx(0.49, rel=1e-9)


@pytest.mark.parametrize("period_s", [600.0, 1500.0])
def test_information_level_makes_the_offset_fit_consistent(period_s):
    """A low-pass noise (integral time 4 tau = 480 s, 8 readings) under a gradient of 10-25 min periods: the
    zero-frequency white level reports a sigma too large (actual / reported well below 1), the information level a
    consistent one (within 6 %), and it lies below the zero-frequency level."""
    m, var, tau = 720, 0.5, 120.0
    rho = _lowpass_rho(tau)
    g = _gradient(m, period_s)
    C = _toeplitz(rho, m, var)
    zero = var * (2 * float(np.sum(rho(np.arange(60) * DELTA))) - 1)
    lv = information_levels(g[:, 0], g[:, 1], DELTA, None, {"g": (var, rho)}, 5.0)["g"]
    a0, r0 = _fit(g, C, zero)
    a1, r1 = _fit(g, C, lv)
    assert lv < 0.8 * zero
    assert a0 / r0 < 0.8
    assert a1 / r1 == pytest.approx(1.0, abs=0.06)


def test_map_error_weights_the_band_it_leaves():
    """With a correlated map error in the model (2 mGal, 10 km at 5 m/s) the low frequencies go to the map error:
    the level is the noise's spectrum over the band above them, and the fit with it stays consistent."""
    m, var = 720, 0.5
    rho = _lowpass_rho(77.0)
    cov = CovarianceModel((("markov2", 2.0, 10e3 * 1.678 / 2.146),))
    g = _gradient(m, 2400.0, seed=3)
    lv = information_levels(g[:, 0], g[:, 1], DELTA, cov, {"g": (var, rho)}, 5.0)["g"]
    t = np.arange(m) * DELTA
    c_e = cov(5.0 * np.abs(t[:, None] - t[None, :]))
    a1, r1 = _fit(g, _toeplitz(rho, m, var) + c_e, lv, c_e)
    a0, r0 = _fit(g, _toeplitz(rho, m, var) + c_e, var * 2 * 154.0 / DELTA, c_e)
    assert a0 / r0 < a1 / r1 - 0.04
    assert a1 / r1 == pytest.approx(1.0, abs=0.03)


def test_gaussian_correlation_integral():
    rho = gaussian_correlation(370.0)
    t = np.arange(-5000, 5001) * 1.0
    assert float(np.sum(rho(t))) == pytest.approx(370.0, rel=1e-6)
    assert rho(0.0) == 1.0


@pytest.mark.slow
def test_information_levels_in_the_problem():
    """The rough survey's mission 2 (3 h): the information levels lower the gravimeter's and the node
    interpolation's white terms below their zero-frequency inflations and say so in the budget."""
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.measurement import build_problem
    from rapins_grav.mission.progress import Progress
    from rapins_grav.mission.run import simulate
    from rapins_grav.studies.noise_budget import SCENARIOS

    path, sets, _ = SCENARIOS["mission2"]
    out = {}
    for lv in ("zero_frequency", "information"):
        sc = check_scenario(load_scenario(path, [*sets, "duration_h=3", "output.figures=false",
                                                 f'fusion.noise_levels="{lv}"']))
        sim = simulate(sc, 101, Progress(stages=[], enabled=False), {})
        out[lv] = build_problem(sc, nav=sim.nav, env=sim.env, meas=sim.meas, gains=sim.gains).noise
    z, i = out["zero_frequency"], out["information"]
    assert i["noise_levels"] == "information" and "noise_levels" not in z
    assert 1.0 < i["gravimeter_inflation"] < 0.95 * z["gravimeter_inflation"]
    assert i["node_interpolation_inflation"] < z["node_interpolation_inflation"]
    assert i["white_sigma_mgal"] < z["white_sigma_mgal"]
    assert math.isclose(z["gravimeter_inflation"], math.sqrt(z["gravimeter_corr_time_s"] / 60.0), rel_tol=1e-9)


def test_offset_fit_of_a_consistent_white_model():
    """studies.noise_budget.offset_consistency on synthetic readings whose only noise is the white term the model
    carries, and a map error drawn from the model's own covariance: actual / reported is 1 within its sampling
    error (3 sigma), and the model's split of the reported variance sums to 1."""
    from rapins_grav.studies.noise_budget import offset_consistency

    rng = np.random.default_rng(7)
    m, sig = 6000, 1.2
    t = np.arange(m) * DELTA
    xy = np.column_stack([5.0 * t, np.zeros(m)])
    g = _gradient(m, 1200.0, seed=2)
    cov = CovarianceModel((("gaussian", 1.0, 10e3),))
    budget = {"gravimeter_sigma_mgal": sig, "gravimeter_inflation": 1.0, "map_white_sigma_mgal": 0.0,
              "map_white_inflation": 1.0}
    n_win = 30
    e = np.concatenate([np.linalg.cholesky(cov(np.abs(xy[a:a + n_win, None, 0] - xy[None, a:a + n_win, 0]))
                                           + 1e-9 * np.eye(n_win)) @ rng.standard_normal(n_win)
                        for a in range(0, m, n_win)])
    zero = np.zeros(m)
    parts = {"gravimeter": sig * rng.standard_normal(m), "signal_lowpass": zero, "map_product": zero,
             "node_subgrid": zero, "node_scale": e, "states": zero}
    d = {"parts": parts, "filtered": {k: v for k, v in parts.items() if k != "states"}, "gradient": g,
         "budget": budget, "delta_s": DELTA, "time_s": t, "xy_m": xy, "sigma_white_mgal": np.full(m, sig),
         "map_error_cov": cov, "rho_gravimeter": (np.arange(200) == 0) * 1.0}
    r = offset_consistency(d, n_win * DELTA, surrogate=False)["inflated"]
    ratio = r["err2"] / r["trP"]
    assert ratio == pytest.approx(1.0, abs=3 * math.sqrt(2.0 / (2 * r["n"])) + 0.02)
    assert sum(r["model"].values()) / r["trP"] == pytest.approx(1.0, rel=1e-6)
    assert r["gravimeter_expected"] / r["trP"] == pytest.approx(r["model"]["gravimeter"] / r["trP"], rel=1e-6)
