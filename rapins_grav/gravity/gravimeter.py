"""The marine gravimeter on the RAPINS platform: sensor model and the processing done at sea.

Chain (all arrays at the navigator steps, uniform step dt, SI inside):

    f_z (true specific force along the platform z axis, m/s^2, positive up)
      -> read_gravimeter:     r = (1 + sf) f_z + bias + drift * t + random walk + white noise
      -> process_gravimeter:  x = r + E(INS) - gamma(INS) - a_U(INS)          (the anomaly at the raw rate)
                              y = low-pass(x)                                  (causal, cascade of first-order lags)
                              dg(t_m) = y(t_m + D)                             (delay compensation, D = group delay)
                              decimated to the measurement interval, start-up transient dropped

The processing filter (N first-order lags, its delay, noise gain, start-up transient and the processed noise's
autocorrelation) is designed and applied in `gravity.gravimeter_filter`, whose docstring derives it.

Sign conventions: f_z is positive up (at rest it reads +gamma + dg). The Eotvos correction E (rapins_grav.ins.earth.eotvos)
is what must be added to a moving reading (an eastbound vehicle reads less). Error = computed - true.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from rapins_grav.ins.earth import eotvos, normal_gravity
from rapins_grav.errors import InputError
from rapins_grav.fields import POS, SIGNED, Field, check_value
from rapins_grav.gravity.gravimeter_filter import (apply_processing_filter, filter_group_delay_s,
                                                   processed_noise_autocorrelation, raw_noise_sigma_mgal,
                                                   startup_transient_s, uniform_step)
from rapins_grav.units import HOUR, MGAL, MGAL_LIMIT, PPM

_KEY = "gravity.gravimeter."
DAY = 86400.0
MAX_FILTER_ORDER = 8


@dataclass(frozen=True)
class GravimeterConfig:
    """Gravimeter errors and the processing filter. Units in the field names; see the module docstring.

    noise_mgal                   1-sigma white noise of the PROCESSED measurement (after the filter), mGal
    drift_mgal_per_day           linear drift of the reading, mGal/day (drift(t) = rate * t, t since mission start)
    random_walk_mgal_per_sqrt_h  random walk of the reading, mGal/sqrt(h), starting at 0 at the first step
    bias_mgal                    constant offset, mGal (unknown to the navigator)
    scale_factor_ppm             scale-factor error on the whole reading, ppm (1 ppm of g ~ 0.98 mGal)
    filter_time_constant_s       tau: the cascade's -3 dB corner is at 1 / (2 pi tau), s
    filter_order                 number N of identical first-order lags in cascade, 1..8
    measurement_interval_s       decimation interval of the output, s
    """

    noise_mgal: float = 0.5
    drift_mgal_per_day: float = 0.0
    random_walk_mgal_per_sqrt_h: float = 0.0
    bias_mgal: float = 0.0
    scale_factor_ppm: float = 0.0
    filter_time_constant_s: float = 120.0
    filter_order: int = 2
    measurement_interval_s: float = 30.0

    def validate(self, source: str) -> None:
        """Check every field against `GRAVIMETER_SCHEMA`.

        Parameters
        ----------
        source : str
            The scenario file, for the message.

        Raises
        ------
        InputError
            On the first bad value, naming `source` and ``gravity.gravimeter.<field>``.
        """
        for f in fields(self):
            check_value(getattr(self, f.name), GRAVIMETER_SCHEMA[f.name], _KEY + f.name, source)


# Each gravimeter key's type and bounds (rapins_grav.fields): sizes far beyond any instrument are an input error, not
# an overflow (mGal values up to MGAL_LIMIT, the scale factor above -1e6 ppm, i.e. a positive gain, up to 1e6 ppm);
# the defaults are GravimeterConfig's (tests/test_scenario.py checks they agree).
GRAVIMETER_SCHEMA = {
    "noise_mgal": Field(float, 0.5, minimum=0.0, maximum=MGAL_LIMIT),
    "drift_mgal_per_day": Field(float, 0.0, **SIGNED(MGAL_LIMIT)),
    "random_walk_mgal_per_sqrt_h": Field(float, 0.0, minimum=0.0, maximum=MGAL_LIMIT),
    "bias_mgal": Field(float, 0.0, **SIGNED(MGAL_LIMIT)),
    "scale_factor_ppm": Field(float, 0.0, minimum=-1e6, exclusive_min=True, maximum=1e6),
    "filter_time_constant_s": Field(float, 120.0, **POS),
    "filter_order": Field(int, 2, minimum=1, maximum=MAX_FILTER_ORDER),
    "measurement_interval_s": Field(float, 30.0, **POS),
}


def gravimeter_config_from_dict(d: dict, source: str) -> GravimeterConfig:
    """Build and validate a GravimeterConfig from a `[gravity.gravimeter]` table.

    Parameters
    ----------
    d : dict
        The table; its keys are GravimeterConfig's field names (units in the names), absent ones take the defaults.
    source : str
        The scenario file, for the messages.

    Returns
    -------
    GravimeterConfig

    Raises
    ------
    InputError
        For a non-table, an unknown key or a value outside `GRAVIMETER_SCHEMA`, naming the file and the key.
    """
    if not isinstance(d, dict):
        raise InputError("expected a table of gravimeter settings.", file=source, key=_KEY.rstrip("."))
    names = {f.name for f in fields(GravimeterConfig)}
    for k in d:
        if k not in names:
            raise InputError(f"unknown key; expected one of {', '.join(sorted(names))}.", file=source,
                             key=_KEY + str(k))
    return GravimeterConfig(**{k: check_value(v, GRAVIMETER_SCHEMA[k], _KEY + k, source) for k, v in d.items()})


@dataclass(frozen=True)
class GravimeterMeasurements:
    """Processed gravimeter output.

    Attributes
    ----------
    time_s : ndarray, shape (M,)
        Measurement times (delay compensated), s since the mission's start, every `measurement_interval_s`.
    dg_mgal : ndarray, shape (M,)
        Processed gravity anomaly, mGal; it contains the bias, drift and scale factor and the INS-induced Eotvos and
        normal-gravity errors (`predicted_error_mgal`).
    sigma_mgal : float
        Modelled 1-sigma white noise of `dg_mgal` (= config.noise_mgal), mGal.
    filter_delay_s : float
        Group delay removed from the time stamps, s.
    startup_dropped_s : float
        Length of the start-up transient dropped (filter time from the first step), s.
    noise_correlation_at_interval : float
        Autocorrelation of the processed noise between successive measurements, dimensionless.
    """

    time_s: np.ndarray
    dg_mgal: np.ndarray
    sigma_mgal: float
    filter_delay_s: float
    startup_dropped_s: float = 0.0
    noise_correlation_at_interval: float = 0.0


# ----------------------------------------------------------------------------------------------------------- filter


# ------------------------------------------------------------------------------------------------------ sensor, chain

def read_gravimeter(time_s, f_z, config: GravimeterConfig, rng: np.random.Generator) -> np.ndarray:
    """Raw gravimeter reading at the navigator steps.

    r = (1 + sf) f_z + bias + drift_rate t + random walk + white noise, with t the time since the mission's start, the
    random walk starting at 0 at the first step and the white noise of sigma `raw_noise_sigma_mgal(config, dt)` so
    that the processed output has `config.noise_mgal`. The random walk and the white noise draw from two children of
    `rng` (`Generator.spawn`), one sample per step each, so the first k steps do not depend on the number of steps.

    Parameters
    ----------
    time_s : ndarray, shape (N,)
        Navigator step times, s, uniform.
    f_z : ndarray, shape (N,)
        True specific force along the platform z axis, m/s^2, positive up.
    config : GravimeterConfig
        The gravimeter (bias, drift, random walk, scale factor, noise).
    rng : numpy.random.Generator
        The run's gravimeter stream.

    Returns
    -------
    ndarray, shape (N,)
        The reading, m/s^2.
    """
    t, dt = uniform_step(time_s)
    f = np.asarray(f_z, dtype=float)
    if f.shape != t.shape:
        raise InputError(f"f_z shape {f.shape} differs from time_s shape {t.shape}.", key="f_z")
    r = (1.0 + config.scale_factor_ppm * PPM) * f + config.bias_mgal * MGAL
    r = r + config.drift_mgal_per_day * MGAL / DAY * t
    rw_rng, noise_rng = rng.spawn(2)
    if config.random_walk_mgal_per_sqrt_h > 0.0:
        inc = rw_rng.standard_normal(t.size - 1) * (config.random_walk_mgal_per_sqrt_h * MGAL * math.sqrt(dt / HOUR))
        r[1:] += np.cumsum(inc)
    if config.noise_mgal > 0.0:
        r = r + noise_rng.standard_normal(t.size) * (raw_noise_sigma_mgal(config, dt) * MGAL)
    return r


def process_gravimeter(time_s, reading, lat_ins_rad, h_ins_m, vel_e_ins, vel_n_ins, config: GravimeterConfig, *,
                       vert_acc_ins=None) -> GravimeterMeasurements:
    """Process the raw reading as at sea, with the INS state only (never the truth).

    The anomaly at the raw rate is x = reading + E(lat, V, h) - gamma(lat, h) - a_U (Eotvos, normal gravity, vertical
    acceleration), then low-passed, delay-compensated and decimated (`apply_processing_filter`).

    Parameters
    ----------
    time_s : ndarray, shape (N,)
        Navigator step times, s.
    reading : ndarray, shape (N,)
        Raw reading, m/s^2 (from `read_gravimeter`).
    lat_ins_rad : ndarray, shape (N,)
        INS latitude, rad.
    h_ins_m : ndarray, shape (N,)
        INS height, m (negative below the ellipsoid).
    vel_e_ins, vel_n_ins : ndarray, shape (N,)
        INS east and north velocity, m/s.
    config : GravimeterConfig
        The gravimeter and its processing (filter, decimation interval).
    vert_acc_ins : ndarray, shape (N,), optional
        Vertical acceleration dV_U/dt of the INS and depth gauge, m/s^2; None leaves the true a_U in the measurement.

    Returns
    -------
    GravimeterMeasurements
        Processed anomaly (mGal) at the decimated, delay-compensated times, its modelled noise and the filter's delay,
        start-up transient and noise correlation.
    """
    t, dt = uniform_step(time_s)
    cols = {"reading": reading, "lat_ins_rad": lat_ins_rad, "h_ins_m": h_ins_m, "vel_e_ins": vel_e_ins,
            "vel_n_ins": vel_n_ins}
    if vert_acc_ins is not None:
        cols["vert_acc_ins"] = vert_acc_ins
    arr = {}
    for k, v in cols.items():
        arr[k] = np.asarray(v, dtype=float)
        if arr[k].shape != t.shape:
            raise InputError(f"shape {arr[k].shape} differs from time_s shape {t.shape}.", key=k)
    lat, h = arr["lat_ins_rad"], arr["h_ins_m"]
    x = arr["reading"] + eotvos(lat, arr["vel_e_ins"], arr["vel_n_ins"], h) - normal_gravity(lat, h)
    if vert_acc_ins is not None:
        x = x - arr["vert_acc_ins"]
    t_meas, dg = apply_processing_filter(t, x / MGAL, config)
    rho = processed_noise_autocorrelation(config, config.measurement_interval_s, dt)
    return GravimeterMeasurements(
        time_s=t_meas, dg_mgal=dg, sigma_mgal=float(config.noise_mgal),
        filter_delay_s=filter_group_delay_s(config, dt), startup_dropped_s=startup_transient_s(config),
        noise_correlation_at_interval=float(rho))


# ------------------------------------------------------------------------------------------------------ error budget

def predicted_error_mgal(lat_true, lat_ins, h_true, h_ins, vel_e_true, vel_n_true, vel_e_ins, vel_n_ins, *,
                         vert_acc_true=None, vert_acc_ins=None) -> np.ndarray:
    """Deterministic error dg_meas - dg_true caused by the INS errors at the navigator steps (unfiltered).

    [E(ins) - E(true)] - [gamma(ins) - gamma(true)] + [a_U(true) - a_U(ins)], exact differences (no linearization):
    Eotvos error about 2 Omega cos(lat) dV_E (14.58 mGal per m/s, 7.50 mGal per knot at the equator), normal-gravity
    error about -0.81 sin(2 lat) mGal per km of north error, and +0.222 mGal per m of depth error below the ellipsoid
    (-0.309 mGal/m of height error above it). Apply `apply_processing_filter` to bring it to the measurement times.

    Parameters
    ----------
    lat_true, lat_ins : ndarray
        True and INS latitude, rad.
    h_true, h_ins : ndarray
        True and INS height, m.
    vel_e_true, vel_n_true, vel_e_ins, vel_n_ins : ndarray
        True and INS east and north velocity, m/s.
    vert_acc_true, vert_acc_ins : ndarray, optional
        True and INS vertical acceleration, m/s^2; a_U(true) stays in the measurement when the processing was not
        given `vert_acc_ins` (pass None).

    Returns
    -------
    ndarray
        The error, mGal.
    """
    lat_t, lat_i = np.asarray(lat_true, float), np.asarray(lat_ins, float)
    h_t, h_i = np.asarray(h_true, float), np.asarray(h_ins, float)
    # one call of normal_gravity (it calls boule) on the stacked true and INS positions
    g = normal_gravity(np.stack(np.broadcast_arrays(lat_i, lat_t)), np.stack(np.broadcast_arrays(h_i, h_t)))
    e_i = eotvos(lat_i, np.asarray(vel_e_ins, float), np.asarray(vel_n_ins, float), h_i)
    e_t = eotvos(lat_t, np.asarray(vel_e_true, float), np.asarray(vel_n_true, float), h_t)
    err = (e_i - e_t) - (g[0] - g[1])
    if vert_acc_true is not None:
        err = err + np.asarray(vert_acc_true, float)
    if vert_acc_ins is not None:
        err = err - np.asarray(vert_acc_ins, float)
    return err / MGAL


def tilt_effect_mgal(tilt_rad, horiz_accel_m_s2, f_up_m_s2=9.81) -> np.ndarray:
    """Tilt effect on the reading, f_z - f_U, for a platform tilted by theta toward the horizontal acceleration.

    The navigator's f_z = f_U cos(theta) + a_h sin(theta), so the effect is exactly a_h sin(theta) - f_U (1 -
    cos(theta)), about a_h theta - g theta^2 / 2. The first term dominates (10 arcsec at 0.1 m/s^2: 0.485 mGal); the
    second is 0.0012 mGal at 10 arcsec and always lowers the reading, so the error budget's magnitude is at worst
    |a_h theta| + g theta^2 / 2 (a_h and theta of opposite signs).

    Parameters
    ----------
    tilt_rad : array_like
        Tilt theta, rad.
    horiz_accel_m_s2 : array_like
        Horizontal acceleration a_h along the tilt, m/s^2.
    f_up_m_s2 : float, optional
        Vertical specific force f_U, m/s^2.

    Returns
    -------
    ndarray
        The effect, mGal.
    """
    th = np.asarray(tilt_rad, dtype=float)
    return (np.asarray(horiz_accel_m_s2, float) * np.sin(th) - f_up_m_s2 * 2.0 * np.sin(0.5 * th) ** 2) / MGAL
