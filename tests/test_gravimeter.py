"""Gravimeter sensor model and processing: Eotvos, normal gravity, error budget, filter, delay, noise, config."""

import math
import warnings

import numpy as np
import pytest

from rapins_grav.ins.earth import UNDERWATER_GRADIENT, eotvos, normal_gravity, radii
from rapins_grav.errors import InputError
from rapins_grav.gravity.gravimeter import (GravimeterConfig, gravimeter_config_from_dict, predicted_error_mgal,
                                            process_gravimeter, read_gravimeter, tilt_effect_mgal)
from rapins_grav.gravity.gravimeter_filter import (apply_processing_filter, filter_amplitude_response,
                                                   filter_group_delay_s, processed_noise_autocorrelation,
                                                   raw_noise_sigma_mgal, section_time_constant_s)
from rapins_grav.units import ARCSEC, DEG, KM, KNOT, MGAL

DT = 1.0


# ------------------------------------------------------------------------------------------------ Eotvos, normal gravity

def test_eotvos_matches_glicken():
    """Glicken: E = 7.503 V cos(lat) sin(alpha) + 0.004154 V^2 mGal (V knots, alpha heading from north).

    The Coriolis term is the same in both (2 Omega = 7.50278 mGal/knot, 0.003 % from 7.503), so it gets 0.5 %.
    Glicken's V^2 term is spherical (R = 6371.0 km); ours uses V_E^2/R_N + V_N^2/R_M, and R_M = 6335.4 km at the
    equator, so the curvature term alone may differ by up to 6371.0/6335.4 - 1 = 0.56 %: it gets 0.6 %. The
    tolerance is taken on |Coriolis| and the V^2 term separately, because on westward headings they cancel and a
    relative error of their (near-zero) sum means nothing. Where the Coriolis term dominates, 0.5 % of E holds.
    """
    v = np.linspace(1.0, 30.0, 30)[:, None, None]
    alpha = np.radians(np.arange(0.0, 360.0, 15.0))[None, :, None]
    lat = np.radians(np.arange(-80.0, 81.0, 5.0))[None, None, :]
    ours = eotvos(lat, v * KNOT * np.sin(alpha), v * KNOT * np.cos(alpha)) / MGAL
    lin = 7.503 * v * np.cos(lat) * np.sin(alpha)
    quad = 0.004154 * v**2
    glicken = lin + quad
    assert np.all(np.abs(ours - glicken) <= 0.005 * np.abs(lin) + 0.006 * quad)
    dominated = np.abs(lin) > 10.0 * quad
    assert np.all(np.abs(ours - glicken)[dominated] <= 0.005 * np.abs(glicken[dominated]))
    # 10 knots due east on the equator: 75.03 + 0.42 mGal
    e = float(eotvos(0.0, 10 * KNOT, 0.0)) / MGAL
    assert e == pytest.approx(75.03 + 0.4154, rel=1e-3)


def test_normal_gravity_boule_and_underwater_gradient():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # boule warns below the ellipsoid: our wrapper must not call it there
        g = normal_gravity(np.array([0.0, math.pi / 2, 0.3, 0.3]), np.array([0.0, 0.0, 0.0, -200.0])) / MGAL
    assert g[0] == pytest.approx(978032.53, abs=0.01)
    assert g[1] == pytest.approx(983218.49, abs=0.01)
    # below the ellipsoid: 0.2223 mGal per metre of depth (free-air 0.3086 minus 4 pi G rho_w, rho_w = 1030 kg/m^3)
    assert UNDERWATER_GRADIENT / MGAL == pytest.approx(0.2223, abs=2e-4)
    assert g[3] - g[2] == pytest.approx(0.2223 * 200.0, rel=1e-3)
    # above it: boule's free-air decrease, about 0.3086 mGal/m at mid latitudes
    up = (normal_gravity(0.3, 100.0) - normal_gravity(0.3, 0.0)) / MGAL
    assert up == pytest.approx(-30.86, rel=3e-3)


def test_predicted_error_sensitivities():
    r_m, _ = radii(np.array([0.0, 45 * DEG]))
    # Eotvos: 2 Omega cos(lat) per m/s east, at the equator 14.584 mGal/(m/s), plus the curvature term
    # (V + dV)^2 / R_N - V^2 / R_N = 1 / 6378137 m/s^2 = 0.0157 mGal at V = 0
    e = predicted_error_mgal(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    assert e == pytest.approx(14.584 + 0.0157, abs=1e-3)
    # 7.503 mGal per knot (+ 0.0042 curvature)
    assert predicted_error_mgal(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, KNOT, 0.0) == pytest.approx(7.507, abs=1e-3)
    # at 60 deg, 10 m/s true, 10.1 INS: 2 Omega cos(lat) dV + 2 V dV / R_N = 0.7292 + 0.0314 mGal
    e = predicted_error_mgal(60 * DEG, 60 * DEG, 0.0, 0.0, 10.0, 0.0, 10.1, 0.0)
    _, r_n60 = radii(60 * DEG)
    assert e == pytest.approx(0.1 * 14.584 * 0.5 + 2 * 10.0 * 0.1 / r_n60 / MGAL, abs=1e-3)
    # normal gravity: -0.81 sin(2 lat) mGal per km of north latitude error (INS too far north reads gamma too big)
    dlat = KM / r_m[1]
    e = predicted_error_mgal(45 * DEG, 45 * DEG + dlat, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert e == pytest.approx(-0.812, abs=0.005)
    # depth: an INS 1 m too deep subtracts 0.222 mGal too much normal gravity... error = -0.222 mGal
    e = predicted_error_mgal(0.3, 0.3, -100.0, -101.0, 0.0, 0.0, 0.0, 0.0)
    assert e == pytest.approx(-0.2223, abs=1e-3)
    # vertical acceleration: error = a_true - a_ins
    e = predicted_error_mgal(0.3, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, vert_acc_true=2e-5, vert_acc_ins=0.5e-5)
    assert e == pytest.approx(1.5, abs=1e-9)


def test_tilt_effect():
    te = float(tilt_effect_mgal(10 * ARCSEC, 0.1))
    # a_h theta = 0.4848 mGal, minus g theta^2 / 2 = 0.0012 mGal
    assert te == pytest.approx(0.1 * 10 * ARCSEC / MGAL - 9.81 * (10 * ARCSEC) ** 2 / 2 / MGAL, rel=1e-6)
    assert 0.47 < te < 0.50
    # no horizontal acceleration: the second-order term alone, -g theta^2/2 = -0.0415 mGal at 1 arcmin
    assert float(tilt_effect_mgal(60 * ARCSEC, 0.0)) == pytest.approx(-9.81 * (60 * ARCSEC) ** 2 / 2 / MGAL, rel=1e-6)
    # consistent with the navigator's model f_z = f_U cos(theta) + a_h sin(theta)
    th, a_h, f_u = 3e-4, -0.2, 9.79
    exact = (f_u * math.cos(th) + a_h * math.sin(th) - f_u) / MGAL
    assert float(tilt_effect_mgal(th, a_h, f_u)) == pytest.approx(exact, rel=1e-9)


# ------------------------------------------------------------------------------------------------------ filter

def test_filter_corner_amplitude_and_noise_formula():
    f_c = 1.0 / (2 * math.pi * 120.0)
    for n in (1, 2, 3, 4):
        cfg = GravimeterConfig(filter_order=n)
        # documented: cascade -3 dB at 1/(2 pi tau) whatever the order (discrete: within 1e-5)
        assert float(filter_amplitude_response(cfg, f_c, DT)) == pytest.approx(1 / math.sqrt(2), abs=2e-5)
        # the raw-noise formula (hypergeometric sum of h^2) equals the impulse-response sum
        from scipy import signal
        from rapins_grav.gravity.gravimeter_filter import filter_sos, noise_gain
        imp = np.zeros(30000)
        imp[0] = 1.0
        h = signal.sosfilt(filter_sos(cfg, DT), imp)
        assert noise_gain(cfg, DT) == pytest.approx(float(h @ h), rel=1e-9)
        assert filter_group_delay_s(cfg, DT) == pytest.approx(float(np.arange(h.size) @ h), rel=1e-9)
    # the same corner measured through the whole chain: a sinusoid at f_c, at rest on the equator
    cfg = GravimeterConfig(noise_mgal=0.0)
    t = np.arange(0.0, 6 * 3600.0 + DT, DT)
    lat = np.zeros_like(t)
    h = np.zeros_like(t)
    zero = np.zeros_like(t)
    amp = 10.0
    f_z = normal_gravity(lat, h) + amp * MGAL * np.sin(2 * math.pi * f_c * t)
    m = process_gravimeter(t, read_gravimeter(t, f_z, cfg, np.random.default_rng(0)), lat, h, zero, zero, cfg)
    basis = np.column_stack([np.sin(2 * math.pi * f_c * m.time_s), np.cos(2 * math.pi * f_c * m.time_s)])
    coef, *_ = np.linalg.lstsq(basis, m.dg_mgal, rcond=None)
    assert np.hypot(*coef) / amp == pytest.approx(1 / math.sqrt(2), rel=2e-3)


def test_delay_compensation_no_lag():
    cfg = GravimeterConfig(noise_mgal=0.0)
    t = np.arange(0.0, 8 * 3600.0 + DT, DT)
    # a slowly varying anomaly: band-limited sum of long periods (40-120 min)
    def dg(tt):
        return (15 * np.sin(2 * math.pi * tt / 7200.0) + 8 * np.sin(2 * math.pi * tt / 4100.0 + 1.0)
                + 5 * np.sin(2 * math.pi * tt / 2400.0 + 2.0))
    t_m, y = apply_processing_filter(t, dg(t), cfg)
    lags = np.arange(-400.0, 401.0, 1.0)
    xc = np.array([np.corrcoef(y, dg(t_m + lag))[0, 1] for lag in lags])  # 801 lags, vectorized inside
    assert abs(lags[np.argmax(xc)]) <= cfg.measurement_interval_s
    # without the compensation the peak sits at -D = -153 s: the test can fail
    d = filter_group_delay_s(cfg, DT)
    assert d == pytest.approx(153.46, abs=0.01)
    xc_raw = np.array([np.corrcoef(y, dg(t_m + d + lag))[0, 1] for lag in lags])
    assert abs(lags[np.argmax(xc_raw)] + d) <= 2.0
    # a ramp (e.g. a drift) comes out exactly on time: the delay is the exact discrete group delay
    t_m, y = apply_processing_filter(t, 1e-3 * t, cfg)
    # (the first kept samples still carry 5e-4 of the start-up lag 1e-3 * D = 0.15; gone after 1 h)
    assert np.max(np.abs(y - 1e-3 * t_m)) < 1e-3 * 1e-3 * d
    assert np.max(np.abs(y - 1e-3 * t_m)[t_m > 3600.0]) < 1e-9
    assert t_m[0] + d >= cfg.filter_time_constant_s and np.all(np.diff(t_m) == cfg.measurement_interval_s)


# ------------------------------------------------------------------------------------------------------ whole chain

def _survey(hours=48.0, v=5.0, heading_deg=60.0, lat0_deg=30.0, depth=100.0):
    """A vehicle on a rhumb line at depth, over a sinusoidal anomaly along track; INS errors 0.1 m/s E, 1 km N."""
    t = np.arange(0.0, hours * 3600.0 + DT, DT)
    al = heading_deg * DEG
    ve, vn = v * math.sin(al) * np.ones_like(t), v * math.cos(al) * np.ones_like(t)
    r_m, _ = radii(lat0_deg * DEG)
    lat = lat0_deg * DEG + vn * t / r_m
    h = -depth * np.ones_like(t)
    s = v * t
    dg_true = lambda tt: 20.0 * np.sin(2 * math.pi * v * tt / 100e3) + 5.0  # mGal, 100 km wavelength
    f_z = normal_gravity(lat, h) + dg_true(t) * MGAL - eotvos(lat, ve, vn, h)
    ins = dict(lat=lat + KM / r_m, h=h, ve=ve + 0.1, vn=vn)
    return t, f_z, dg_true, (lat, h, ve, vn), ins, s


def test_processed_error_mean_and_noise():
    cfg = GravimeterConfig()  # 0.5 mGal, tau 120 s, N = 2, 30 s
    t, f_z, dg_true, (lat, h, ve, vn), ins, _ = _survey()
    pred = predicted_error_mgal(lat, ins["lat"], h, ins["h"], ve, vn, ins["ve"], ins["vn"])
    # about +1.26 (Eotvos, 0.1 m/s at 30-34 deg) - 0.70 (1 km north at 30-34 deg) = +0.56 mGal
    assert 0.45 < pred.mean() < 0.65

    # noise-free: the processed error follows the prediction (residual: 100 km sinusoid attenuated by 6e-4 -> 0.012)
    clean = GravimeterConfig(noise_mgal=0.0)
    m0 = process_gravimeter(t, read_gravimeter(t, f_z, clean, np.random.default_rng(1)), ins["lat"], ins["h"],
                            ins["ve"], ins["vn"], clean)
    resid0 = m0.dg_mgal - dg_true(m0.time_s) - np.interp(m0.time_s, t, pred)
    assert np.max(np.abs(resid0)) < 0.02

    rng = np.random.default_rng(20240611)
    m = process_gravimeter(t, read_gravimeter(t, f_z, cfg, rng), ins["lat"], ins["h"], ins["ve"], ins["vn"], cfg)
    assert m.sigma_mgal == 0.5 and m.dg_mgal.size > 5700
    err = m.dg_mgal - dg_true(m.time_s)
    resid = err - np.interp(m.time_s, t, pred)
    # std of the mean of the correlated noise: sigma sqrt(D_int / T), D_int = dt / sum h^2 = 309 s -> 0.021 mGal
    assert abs(resid.mean()) < 0.08
    assert abs(err.mean() - pred.mean()) < 0.08
    # std: expected scatter of the sample std over 48 h of this correlated noise ~ 2.4 %; 10 % tolerance
    assert resid.std() == pytest.approx(cfg.noise_mgal, rel=0.10)
    # not white at 30 s: lag-1 correlation as modelled (0.94); at 300 s about 0.10
    r1 = np.corrcoef(resid[:-1], resid[1:])[0, 1]
    assert m.noise_correlation_at_interval == pytest.approx(0.9415, abs=1e-3)
    assert r1 == pytest.approx(m.noise_correlation_at_interval, abs=0.02)
    r10 = np.corrcoef(resid[:-10], resid[10:])[0, 1]
    assert r10 == pytest.approx(float(processed_noise_autocorrelation(cfg, 300.0, DT)), abs=0.1)


def test_bias_drift_scale_factor_pass_through():
    cfg = GravimeterConfig(noise_mgal=0.0, bias_mgal=3.0, drift_mgal_per_day=2.0, scale_factor_ppm=10.0)
    t = np.arange(0.0, 12 * 3600.0 + DT, DT)
    lat = np.full_like(t, 0.5)
    h = np.zeros_like(t)
    zero = np.zeros_like(t)
    g = normal_gravity(lat, h)
    m = process_gravimeter(t, read_gravimeter(t, g, cfg, np.random.default_rng(0)), lat, h, zero, zero, cfg)
    expect = 3.0 + 2.0 * m.time_s / 86400.0 + 10e-6 * g[0] / MGAL  # 10 ppm of g = 9.79 mGal
    assert np.max(np.abs(m.dg_mgal - expect)) < 1e-5  # ramp start-up residual ~ 2e-6


def test_raw_noise_and_random_walk_statistics():
    cfg = GravimeterConfig(noise_mgal=0.5)
    t = np.arange(0.0, 3600.0 + DT, DT)
    f = np.full_like(t, 9.8)
    r = (read_gravimeter(t, f, cfg, np.random.default_rng(3)) - f) / MGAL
    assert raw_noise_sigma_mgal(cfg, DT) == pytest.approx(8.788, abs=1e-3)
    assert r.std() == pytest.approx(raw_noise_sigma_mgal(cfg, DT), rel=0.05)
    # random walk: std after 1 h = 2 mGal over 400 independent streams (std error 3.5 %)
    rw = GravimeterConfig(noise_mgal=0.0, random_walk_mgal_per_sqrt_h=2.0)
    streams = np.random.SeedSequence(7).spawn(400)
    end = np.array([read_gravimeter(t, f, rw, np.random.default_rng(s))[-1] for s in streams]) - 9.8
    assert np.std(end / MGAL) == pytest.approx(2.0, rel=0.10)
    # reproducible from the seed
    a = read_gravimeter(t, f, cfg, np.random.default_rng(5))
    b = read_gravimeter(t, f, cfg, np.random.default_rng(5))
    assert np.array_equal(a, b)


# ------------------------------------------------------------------------------------------------------ config

@pytest.mark.parametrize("d, key", [
    ({"noise_mgal": -0.1}, "gravity.gravimeter.noise_mgal"),
    ({"measurement_interval_s": 0.0}, "gravity.gravimeter.measurement_interval_s"),
    ({"filter_time_constant_s": -5.0}, "gravity.gravimeter.filter_time_constant_s"),
    ({"filter_order": 0}, "gravity.gravimeter.filter_order"),
    ({"filter_order": 2.5}, "gravity.gravimeter.filter_order"),
    ({"random_walk_mgal_per_sqrt_h": -1.0}, "gravity.gravimeter.random_walk_mgal_per_sqrt_h"),
    ({"bias_mgal": "3"}, "gravity.gravimeter.bias_mgal"),
    ({"drift_mgal_per_day": float("nan")}, "gravity.gravimeter.drift_mgal_per_day"),
    ({"noise_sigma": 0.5}, "gravity.gravimeter.noise_sigma"),
])
def test_bad_config(d, key):
    with pytest.raises(InputError) as ei:
        gravimeter_config_from_dict(d, "mission.toml")
    assert ei.value.key == key and ei.value.file == "mission.toml"
    assert "mission.toml" in str(ei.value) and key in str(ei.value)


def test_good_config_and_bad_time():
    cfg = gravimeter_config_from_dict({"noise_mgal": 1.0, "filter_order": 3, "measurement_interval_s": 60}, "m.toml")
    assert cfg.filter_order == 3 and cfg.noise_mgal == 1.0
    assert section_time_constant_s(GravimeterConfig()) == pytest.approx(120.0 * math.sqrt(math.sqrt(2) - 1))
    t = np.array([0.0, 1.0, 2.5, 3.5])
    with pytest.raises(InputError) as ei:
        read_gravimeter(t, np.zeros(4), cfg, np.random.default_rng(0))
    assert ei.value.key == "time_s"
