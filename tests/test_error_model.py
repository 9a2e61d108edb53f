"""The linear RAPINS error model against closed forms and against the nonlinear navigator.

The linear model is propagated along the navigator's own computed track (`track_from_navigator`, what an estimator
may use), from the true initial error state of the run (`initial_state` with the realized sensors, and the initial
tilt from `initial_tilt_state`). Epochs every 120 s, two exactly discretized (Van Loan) pieces per epoch: F changes
only with the track, so this is as exact as 6 pieces per 60 s (measured: the same discrepancies to 0.1 %).
"""

import contextlib

import numpy as np
import pytest
from scipy import stats

from rapins_grav.ins import error_model as em
from rapins_grav.ins import linear_system
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.run import run_scenario
from rapins_grav.mission.scenario import parse_scenario
from rapins_grav.units import ARCMIN, ARCSEC, DEG_PER_H

EPOCH = 120


def _params(cfg, gains, speed_m_s):
    """The error model of the resolved configuration `cfg` with `gains`, at the speed `speed_m_s`."""
    sc = parse_scenario(cfg)
    return em.params_from_config(sc.sensors, gains, speed_m_s, step_s=sc.step_s)


@pytest.fixture(autouse=True)
def _single_threaded_blas():
    """Batched expm / small matmuls of the Van Loan discretization run 5-30x slower with 2 OpenBLAS threads on this
    loaded 2-core machine (measured: 720 expm of 96x96 in 2.65 s vs 0.33 s): limit BLAS to one thread here.
    threadpoolctl comes with scikit-learn (a verde dependency); without it the tests only run slower."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        ctx = contextlib.nullcontext()
    else:
        ctx = threadpool_limits(1)
    with ctx:
        yield
# the paper scenarios with their random parts removed: a constant current of 0.1 m/s east stands for the current
CONST = ["gyro.level.markov_sigma_deg_per_h=0", "gyro.rate.markov_sigma_deg_per_h=0", "log.current_sigma_m_s=0",
         "log.current_mean_e_m_s=0.1", "log.current_corr_length_km=1e9", "log.noise_m_s=0", "depth_gauge.noise_m=0",
         "duration_h=24"]
# every constant error source of the paper scenarios and its value
SOURCES = {"initial_errors.pitch_arcsec": 30.0, "initial_errors.roll_arcsec": 30.0,
           "initial_errors.azimuth_deg": 0.03, "gyro.level.bias_deg_per_h": 0.05,
           "gyro.level.scale_factor_ppm": 3000.0, "gyro.rate.bias_deg_per_h": 0.1,
           "gyro.rate.scale_factor_ppm": 3000.0, "accelerometer.bias_ug": 50.0,
           "accelerometer.scale_factor_ppm": 3000.0, "log.current_mean_e_m_s": 0.1,
           "log.scale_factor_sigma_ppm": 1000.0}


def _linear_vs_nonlinear(name, overrides=(), seed=None):
    """Run the navigator, propagate the linear model from the same initial errors; return both error histories
    at the epochs: dict of (linear, nonlinear) for N, E (m), phiE, phiN (arcsec), phiU (arcmin)."""
    cfg = load_scenario(f"scenarios/{name}.toml", CONST + list(overrides))
    rec = run_scenario(cfg, seed=seed, keep_internals=True).internals
    nav, traj, sens, gains, err = (rec[k] for k in ("nav", "traj", "sensors", "gains", "err"))
    p = _params(cfg, gains, float(np.mean(traj.speed)))
    idx = np.arange(0, traj.time_s.size, EPOCH)
    phi, q = em.epoch_transitions(p, em.track_from_navigator(nav), idx, substeps=2)
    ie = parse_scenario(cfg).initial_errors
    x0 = em.initial_state(ie, sens)
    x0[em.LAYOUT.index("phiE")], x0[em.LAYOUT.index("phiN")] = em.initial_tilt_state(ie, float(traj.heading_rad[0]))
    x, _ = linear_system.propagate(phi, q, x0)
    return {"N": (x[:, em.LAYOUT.index("dN")], err["err_north"][idx]), "E": (x[:, em.LAYOUT.index("dE")], err["err_east"][idx]),
            "phiE": (x[:, em.LAYOUT.index("phiE")], nav.tilt_enu[idx, 0] / ARCSEC),
            "phiN": (x[:, em.LAYOUT.index("phiN")], nav.tilt_enu[idx, 1] / ARCSEC),
            "phiU": (x[:, em.LAYOUT.index("phiU")], nav.tilt_enu[idx, 2] / ARCMIN)}


def _rel(pair):
    """Largest |linear - nonlinear| relative to the peak |nonlinear|, and that peak."""
    lin, non = pair
    peak = float(np.max(np.abs(non)))
    return float(np.max(np.abs(lin - non)) / peak), peak


def _report(label, res):
    print(label + ": " + ", ".join(f"{k} peak {_rel(v)[1]:.4g} rel {_rel(v)[0]:.4f}" for k, v in res.items()))


# ------------------------------------------------------------------------------------------------ Van Loan

def test_van_loan_scalar_gauss_markov_closed_form():
    """x' = -x/tau + w, E[w w] = 2 sigma^2 / tau: Phi = exp(-dt/tau), Qd = sigma^2 (1 - exp(-2 dt/tau))."""
    sigma, tau = 0.7, 300.0
    dts = np.array([0.1, 1.0, 60.0, 300.0, 3000.0])
    F = np.full((dts.size, 1, 1), -1.0 / tau)
    Q = np.full((dts.size, 1, 1), 2.0 * sigma**2 / tau)
    phi, qd = linear_system.van_loan(F, Q, dts)
    np.testing.assert_allclose(phi[:, 0, 0], np.exp(-dts / tau), rtol=1e-12)
    np.testing.assert_allclose(qd[:, 0, 0], sigma**2 * (1.0 - np.exp(-2.0 * dts / tau)), rtol=1e-9)


def test_van_loan_two_half_steps_equal_one_step():
    """For the full 24-state model (frozen at one sample of a damped run's track): Phi(dt) = Phi(dt/2)^2 and
    Qd(dt) = Phi(dt/2) Qd(dt/2) Phi(dt/2)^T + Qd(dt/2) (the semigroup property of the exact discretization)."""
    cfg = load_scenario("scenarios/paper_damped.toml", ["duration_h=1"])
    rec = run_scenario(cfg, keep_internals=True).internals
    p = _params(cfg, rec["gains"], 20.0)
    tr = em.track_from_navigator(rec["nav"], np.array([1800]))
    F, Q = em.continuous_model(p, tr)
    dt = 120.0
    phi1, q1 = linear_system.van_loan(F, Q, dt)
    ph, qh = linear_system.van_loan(F, Q, dt / 2)
    phi2 = ph[0] @ ph[0]
    q2 = ph[0] @ qh[0] @ ph[0].T + qh[0]
    np.testing.assert_allclose(phi2, phi1[0], rtol=1e-9, atol=1e-12 * np.abs(phi1).max())
    np.testing.assert_allclose(q2, q1[0], rtol=1e-8, atol=1e-10 * np.abs(q1).max())
    assert np.all(np.linalg.eigvalsh(q1[0]) > -1e-12 * np.abs(q1).max())   # a covariance


# ------------------------------------------------------------------------------------------------ linear vs nonlinear

def test_damped_linear_model_matches_navigator():
    """paper_damped with all its constant errors (a constant 0.1 m/s east current, the log's 0.1 % scale factor)
    for 24 h: linear and nonlinear agree within 5 % of the peak position and peak tilt (measured ~0.1 %: the
    damped errors stay small, so the linearization is accurate)."""
    res = _linear_vs_nonlinear("paper_damped")
    _report("damped", res)
    for k in ("N", "E", "phiE", "phiN", "phiU"):
        assert _rel(res[k])[0] < 0.05, k
    hor_lin = np.hypot(res["N"][0], res["E"][0])
    hor = np.hypot(res["N"][1], res["E"][1])
    assert np.max(np.abs(hor_lin - hor)) < 0.01 * hor.max()


def test_undamped_linear_model_matches_navigator_and_discrepancy_is_second_order():
    """Undamped with the paper's constant errors: position within 5 % of its peak (measured 0.6 % N, 3.6 % E).
    The tilt discrepancy (measured 13 %) comes from linearizing at 130 km / 100" errors: it is second order, so
    halving every error source halves the relative discrepancy (measured 12.9 % -> 6.5 %; asserted ratio 0.4-0.6)."""
    full = _linear_vs_nonlinear("paper_undamped")
    half = _linear_vs_nonlinear("paper_undamped", [f"{k}={v / 2}" for k, v in SOURCES.items()])
    _report("undamped", full)
    _report("undamped, half errors", half)
    for k in ("N", "E"):
        assert _rel(full[k])[0] < 0.05, k
    for k in ("phiE", "phiN", "N", "E"):
        ratio = _rel(half[k])[0] / _rel(full[k])[0]
        print(f"{k}: relative discrepancy {_rel(full[k])[0]:.4f} -> {_rel(half[k])[0]:.4f} (ratio {ratio:.3f})")
        assert 0.4 < ratio < 0.6, k
    assert max(_rel(full["phiE"])[0], _rel(full["phiN"])[0]) < 0.2


@pytest.mark.parametrize("source", [k for k in SOURCES if not k.startswith("log.")])
def test_undamped_each_error_source_alone(source):
    """Each constant error source alone, undamped: linear = nonlinear within 5 % of the peak, for position and tilt
    (measured <= 3.8 %; the rate-gyro bias, the largest, 3.8 % on phi_N). The accelerometer scale factor acts only
    through the tiny horizontal specific force (Coriolis, and the tilt itself: 3 m of position, 0.2" of tilt in
    24 h), where the second-order terms are of the same order: for it the absolute discrepancy is bounded instead
    (< 1 m, < 0.05")."""
    others = [f"{k}=0.0" for k in SOURCES if k != source]
    res = _linear_vs_nonlinear("paper_undamped", others)
    _report(source, res)
    if source == "accelerometer.scale_factor_ppm":
        for k in ("N", "E"):
            assert np.max(np.abs(res[k][0] - res[k][1])) < 1.0
        for k in ("phiE", "phiN"):
            assert np.max(np.abs(res[k][0] - res[k][1])) < 0.05
        return
    for k in ("N", "E", "phiE", "phiN"):
        assert _rel(res[k])[0] < 0.05, k


# ------------------------------------------------------------------------------------------------ covariance

def test_covariance_matches_monte_carlo():
    """paper_damped with only the random parts that the model carries as Gauss-Markov states (the level and rate
    gyro Markov drifts, the 0.1 m/s current), 32 seeds, 24 h: the sample variance of each error (N, E, phiE, phiN,
    phiU) over seeds against the propagated covariance P at 6, 12 and 24 h.

    Each ratio s^2 / P is chi^2_32 / 32 if the model is right: accepted in its two-sided 99.9 % interval
    (0.37-2.03; 15 checks: family-wise false alarm ~1.5 %, and the seeds are fixed). Measured ratios printed.
    """
    keep = ("gyro.level.markov", "gyro.rate.markov", "log.current_sigma")
    zero = ["initial_errors.pitch_arcsec=0", "initial_errors.roll_arcsec=0", "initial_errors.azimuth_deg=0",
            "gyro.level.bias_deg_per_h=0", "gyro.level.scale_factor_ppm=0", "gyro.rate.bias_deg_per_h=0",
            "gyro.rate.scale_factor_ppm=0", "accelerometer.bias_ug=0", "accelerometer.scale_factor_ppm=0",
            "log.scale_factor_sigma_ppm=0", "log.noise_m_s=0", "depth_gauge.noise_m=0", "duration_h=24"]
    assert not any(z.startswith(keep) for z in zero)
    cfg = load_scenario("scenarios/paper_damped.toml", zero)
    n_seeds = 32
    samples = []
    for s in range(n_seeds):
        rec = run_scenario(cfg, seed=s, keep_internals=True).internals
        nav, err = rec["nav"], rec["err"]
        idx = np.arange(0, nav.time_s.size, EPOCH)
        samples.append(np.column_stack([err["err_north"][idx], err["err_east"][idx], nav.tilt_enu[idx, 0] / ARCSEC,
                                        nav.tilt_enu[idx, 1] / ARCSEC, nav.tilt_enu[idx, 2] / ARCMIN]))
    samples = np.array(samples)
    p = _params(cfg, rec["gains"], float(np.mean(rec["traj"].speed)))
    phi, q = em.epoch_transitions(p, em.track_from_navigator(nav), idx, substeps=2)
    p0 = np.zeros((em.N_STATES, em.N_STATES))
    for j, name in enumerate(("mgx", "mgy", "mgz")):         # the Markov states start stationary (as simulated)
        p0[em.LAYOUT.index(name), em.LAYOUT.index(name)] = (p.gyro_markov_sigma[j] / DEG_PER_H) ** 2
    p0[em.LAYOUT.index("cE"), em.LAYOUT.index("cE")] = p0[em.LAYOUT.index("cN"), em.LAYOUT.index("cN")] = p.current_sigma**2
    _, P = linear_system.propagate(phi, q, np.zeros(em.N_STATES), p0)
    cols = [em.LAYOUT.index(k) for k in ("dN", "dE", "phiE", "phiN", "phiU")]
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], n_seeds) / n_seeds
    for hours in (6, 12, 24):
        k = int(hours * 3600 / EPOCH)
        ratio = np.mean(samples[:, k, :] ** 2, axis=0) / np.array([P[k, c, c] for c in cols])
        sd = np.sqrt([P[k, c, c] for c in cols])
        print(f"{hours} h: model sd N {sd[0]:.0f} m, E {sd[1]:.0f} m, phiE {sd[2]:.2f}\", phiN {sd[3]:.2f}\", "
              f"phiU {sd[4]:.2f}'; sample/model variance {np.round(ratio, 2)} (accept {lo:.2f}-{hi:.2f})")
        assert np.all((ratio > lo) & (ratio < hi))


def test_epoch_transitions_do_not_depend_on_the_chunking():
    """The discretization works through the epochs in chunks (bounded memory for long missions); every interval is
    computed on its own, so any chunk size gives the same bits."""
    cfg = load_scenario("scenarios/paper_damped.toml", ["duration_h=1"])
    rec = run_scenario(cfg, keep_internals=True).internals
    p = _params(cfg, rec["gains"], float(np.mean(rec["traj"].speed)))
    tr = em.track_from_navigator(rec["nav"])
    idx = np.arange(0, tr.time_s.size, 60)
    ref = em.epoch_transitions(p, tr, idx, substeps=3, chunk=10**9)
    for chunk in (1, 7, 59):
        for a, b in zip(ref, em.epoch_transitions(p, tr, idx, substeps=3, chunk=chunk)):
            assert a.shape == b.shape == (idx.size - 1, em.N_STATES, em.N_STATES)
            assert np.array_equal(a, b)
