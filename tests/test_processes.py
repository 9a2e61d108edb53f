"""Stochastic error processes: Gauss-Markov sigma/tau (step-independent), Wiener variance growth, reproducibility.

Statistical tolerances are set from the sampling error of the estimators (stated in each test) at about 4-5 sigma,
with fixed seeds so the tests are deterministic; the measured values are printed by `pytest -s`.
"""

import numpy as np
import pytest

from rapins_grav.ins import processes as proc
from rapins_grav.mission.config import SCHEMA, _resolve
from rapins_grav.mission.scenario import sensor_spec
from rapins_grav.ins.sensors import STREAMS, realize_sensor_errors, stream

SIGMA = 0.3
TAU = 100.0          # s
N_SERIES = 400
DURATION = 4000.0    # s: 40 correlation times per series


def _gm_ensemble(dt: float, seed0: int) -> np.ndarray:
    """N_SERIES independent stationary Gauss-Markov series (one independent stream each), shape (N_SERIES, n)."""
    n = int(DURATION / dt)
    ss = np.random.SeedSequence(seed0).spawn(N_SERIES)
    return np.stack([proc.gauss_markov(SIGMA, TAU, dt, n, np.random.default_rng(s)) for s in ss])


def _variance_and_rho(x: np.ndarray, lag: int) -> tuple[float, float]:
    """Pooled variance (zero-mean process) and the normalized autocorrelation at `lag` samples."""
    var = float(np.mean(x * x))
    rho = float(np.mean(x[:, :-lag] * x[:, lag:]) / var)
    return var, rho


@pytest.mark.parametrize("dt", [1.0, 25.0])
def test_gauss_markov_sigma_and_tau(dt):
    """Variance = sigma^2 and autocorrelation at lag tau = e^-1, at two steps (exact discretization).

    Sampling error: N_SERIES * DURATION / (2 tau) = 8000 effective independent samples give a relative standard error
    of ~1.6 % on the variance and ~0.01 on rho(tau); tolerances 6 % and 0.04 (about 4 sigma).
    """
    x = _gm_ensemble(dt, seed0=11)
    lag = int(round(TAU / dt))
    var, rho = _variance_and_rho(x, lag)
    print(f"dt={dt:g} s: sigma ratio {np.sqrt(var) / SIGMA:.4f}, rho(tau) {rho:.4f} (e^-1 = {np.exp(-1):.4f})")
    assert var == pytest.approx(SIGMA**2, rel=0.06)
    assert rho == pytest.approx(np.exp(-1.0), abs=0.04)
    # stationary from t = 0: the first sample across the ensemble has the stationary variance (400 samples:
    # relative standard error sqrt(2/400) = 7 %; tolerance 30 %, 4 sigma)
    assert np.var(x[:, 0]) == pytest.approx(SIGMA**2, rel=0.3)


def test_gauss_markov_statistics_do_not_depend_on_step():
    """The same process sampled at 1 s and at 25 s: variance and rho at lags tau/2, tau, 2 tau agree with each other
    and with exp(-lag/tau) (differences within the two estimators' combined sampling error, ~2 % and ~0.015)."""
    x1 = _gm_ensemble(1.0, seed0=21)
    x25 = _gm_ensemble(25.0, seed0=22)
    for lag_s in (50.0, 100.0, 200.0):
        v1, r1 = _variance_and_rho(x1, int(lag_s / 1.0))
        v25, r25 = _variance_and_rho(x25, int(lag_s / 25.0))
        assert v1 / v25 == pytest.approx(1.0, abs=0.08)
        assert r1 == pytest.approx(r25, abs=0.05)
        assert r25 == pytest.approx(np.exp(-lag_s / TAU), abs=0.04)


def test_wiener_variance_grows_as_q2_t():
    """Var x(t) = q^2 t for a Wiener process started at x0: 4000 independent series give a relative standard error
    sqrt(2/4000) = 2.2 % per epoch; tolerance 10 %. The increments over disjoint intervals are uncorrelated."""
    q, dt, n = 0.02, 2.0, 1001
    ss = np.random.SeedSequence(5).spawn(4000)
    x = np.stack([proc.wiener(q, dt, n, np.random.default_rng(s), x0=1.5) for s in ss])
    t = np.arange(n) * dt
    assert np.all(x[:, 0] == 1.5)
    for k in (50, 250, 1000):
        ratio = np.var(x[:, k]) / (q * q * t[k])
        print(f"t={t[k]:g} s: var / (q^2 t) = {ratio:.4f}")
        assert ratio == pytest.approx(1.0, abs=0.10)
    d1 = x[:, 500] - x[:, 0]
    d2 = x[:, 1000] - x[:, 500]
    assert abs(np.corrcoef(d1, d2)[0, 1]) < 4.0 / np.sqrt(4000)


def test_white_and_random_constant():
    rng = np.random.default_rng(3)
    w = proc.white(0.7, 200_000, rng)
    assert np.std(w) == pytest.approx(0.7, rel=0.01)               # 0.16 % standard error
    assert abs(np.corrcoef(w[:-1], w[1:])[0, 1]) < 0.01
    c = np.array([proc.random_constant(2.0, np.random.default_rng(s)) for s in range(4000)])
    assert np.std(c) == pytest.approx(2.0, rel=0.05)                # 1.1 % standard error
    assert proc.random_constant(0.0, rng) == 0.0
    assert np.all(proc.gauss_markov(0.0, 10.0, 1.0, 10, rng) == 0.0)


def test_reproducible_from_seed_and_streams_independent():
    a = proc.gauss_markov(1.0, 50.0, 1.0, 1000, stream(7, "gyro"))
    b = proc.gauss_markov(1.0, 50.0, 1.0, 1000, stream(7, "gyro"))
    np.testing.assert_array_equal(a, b)
    draws = {name: stream(7, name).standard_normal(2000) for name in STREAMS}
    names = list(draws)
    for i, u in enumerate(names):
        for v in names[i + 1:]:
            assert not np.array_equal(draws[u], draws[v])
            # independent streams: sample correlation within 4.5/sqrt(2000) = 0.1 of 0
            assert abs(np.corrcoef(draws[u], draws[v])[0, 1]) < 0.1
    assert not np.array_equal(stream(7, "gyro").standard_normal(10), stream(8, "gyro").standard_normal(10))


def test_sensor_errors_reproducible_and_seed_dependent():
    raw = {"gyro": {"level": {"bias_sigma_deg_per_h": 0.01, "markov_sigma_deg_per_h": 0.01},
                    "rate": {"markov_sigma_deg_per_h": 1.0, "markov_tau_h": 0.02}},
           "accelerometer": {"bias_sigma_ug": 20.0}, "log": {"current_sigma_m_s": 0.1, "noise_m_s": 0.05}}
    cfg = _resolve(raw, SCHEMA, "", "<test>")
    cfg["_source"] = "<test>"
    t = np.arange(0.0, 3600.0, 1.0)
    depth = np.full(t.size, 100.0)
    s1 = realize_sensor_errors(sensor_spec(cfg, "<test>"), t, depth, 10.0, seed=3)
    s1b = realize_sensor_errors(sensor_spec(cfg, "<test>"), t, depth, 10.0, seed=3)
    s2 = realize_sensor_errors(sensor_spec(cfg, "<test>"), t, depth, 10.0, seed=4)
    for field in ("gyro_drift", "accel_bias", "current_e", "current_n", "log_noise", "depth_meas"):
        np.testing.assert_array_equal(getattr(s1, field), getattr(s1b, field))
        assert not np.array_equal(getattr(s1, field), getattr(s2, field))
    # the log's streams do not move when the gyro settings change (fixed stream numbers)
    raw2 = dict(raw, gyro={"level": {"markov_sigma_deg_per_h": 0.5}})
    cfg2 = _resolve(raw2, SCHEMA, "", "<test>")
    cfg2["_source"] = "<test>"
    s3 = realize_sensor_errors(sensor_spec(cfg2, "<test>"), t, depth, 10.0, seed=3)
    np.testing.assert_array_equal(s1.current_e, s3.current_e)
    np.testing.assert_array_equal(s1.accel_bias, s3.accel_bias)
