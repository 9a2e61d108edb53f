"""The marine gravimeter on the RAPINS platform: sensor model and the processing done at sea.

Chain (all arrays at the navigator steps, uniform step dt, SI inside):

    f_z (true specific force along the platform z axis, m/s^2, positive up)
      -> read_gravimeter:     r = (1 + sf) f_z + bias + drift * t + random walk + white noise
      -> process_gravimeter:  x = r + E(INS) - gamma(INS) - a_U(INS)          (the anomaly at the raw rate)
                              y = low-pass(x)                                  (causal, cascade of first-order lags)
                              dg(t_m) = y(t_m + D)                             (delay compensation, D = group delay)
                              decimated to the measurement interval, start-up transient dropped

The filter (documented design, used for the noise budget, the delay and the tests):
  * `filter_order` = N identical first-order lags, each y[k] = a y[k-1] + (1 - a) u[k] with a = exp(-dt / tau_s)
    (the exact discretization of tau_s y' + y = u for an input held over each step; unity gain at DC).
  * The section time constant is tau_s = tau * sqrt(2**(1/N) - 1), so that the *cascade* has its -3 dB corner
    (amplitude 1/sqrt(2)) at f_c = 1 / (2 pi tau), tau = `filter_time_constant_s`, whatever the order.
    For N = 2, tau = 120 s: tau_s = 77.2 s, f_c = 1.33 mHz (a 12 min period).
  * Group delay at DC (first moment of the impulse response) D = N a / (1 - a) dt  (= N tau_s - N dt/2 + O(dt^2)),
    exact for the discrete filter: a ramp comes out exactly shifted by D, so shifting the time stamps by -D removes
    the lag of any slowly varying signal (the residual phase error is 2/3 N (omega tau_s)^3).
  * Output noise: white raw noise of variance s_raw^2 gives s_out^2 = s_raw^2 sum_k h[k]^2 with
        sum_k h[k]^2 = (1 - a)^(2N) * 2F1(N, N; 1; a^2)
    (h[k] = (1 - a)^N C(k+N-1, N-1) a^k; for N = 1 this is (1-a)/(1+a), for N = 2 (1-a)(1+a^2)/(1+a)^3).
    So the raw white noise is  s_raw = noise_mgal / sqrt((1 - a)^(2N) 2F1(N, N; 1; a^2)).
    N = 2, tau = 120 s, dt = 1 s: sum h^2 = 3.24e-3, s_raw = 17.6 noise_mgal (8.8 mGal for 0.5 mGal).
  * The processed noise is NOT white at the measurement interval: its autocorrelation is
    rho(L) = sum_k h[k] h[k+L] / sum_k h^2 (continuous N = 2: (1 + t/tau_s) exp(-t/tau_s)); 0.94 at 30 s for the
    defaults; rho falls below 0.1 only after ~ 3.9 tau_s (300 s). `processed_noise_autocorrelation` gives it.
  * Start-up: the filter state starts at steady state for the first input sample (so a constant input has no
    transient), and the outputs of the first T_drop seconds are dropped, where T_drop is the time the cascade's
    step response needs to settle within 1e-3 (N = 2: 9.23 tau_s = 713 s for the defaults). The initial error is
    the first sample's raw noise (s_raw, ~ 9 mGal), so what is left after T_drop is < 0.01 mGal.
  * Decimation: the filtered sequence is interpolated linearly at t_m + D on the grid t_m = t_0 + j * interval
    (the filtered signal is smooth at dt: rho(dt) = 1 - 1e-4), keeping the t_m with t_0 + T_drop <= t_m + D <= t_end.
    The cascade is the anti-alias filter: it attenuates the 30 s Nyquist frequency 1/60 Hz to 1.5 % (N = 2).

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
from rapins_grav.units import HOUR, MGAL, MGAL_LIMIT, PPM

_KEY = "gravity.gravimeter."
DAY = 86400.0
MAX_FILTER_ORDER = 8
# The start-up transient is over when the step response is within this fraction of its final value.
STEP_SETTLE_FRACTION = 1e-3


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
        """Raise InputError(file=source, key='gravity.gravimeter.<field>') on the first bad value
        (`GRAVIMETER_SCHEMA`)."""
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
    """Build and validate a GravimeterConfig from a `[gravity.gravimeter]` table (keys = field names)."""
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

def section_time_constant_s(config: GravimeterConfig) -> float:
    """Time constant of each first-order section of the processing filter, tau sqrt(2^(1/N) - 1), so that the cascade
    of N sections is 3 dB down at 1 / (2 pi tau).

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter; its processing filter is `filter_order` first-order lags of cascade time constant
        `filter_time_constant_s`.

    Returns
    -------
    float
        Section time constant, s.
    """
    n = int(config.filter_order)
    return config.filter_time_constant_s * math.sqrt(2.0 ** (1.0 / n) - 1.0)


def _pole(config: GravimeterConfig, dt_s: float) -> float:
    return math.exp(-dt_s / section_time_constant_s(config))


def filter_sos(config: GravimeterConfig, dt_s: float) -> np.ndarray:
    """The discrete processing filter as second-order sections (the layout of `scipy.signal.sosfilt`), one first-order
    lag per row.

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter whose filter is discretized (`filter_order`, `filter_time_constant_s`).
    dt_s : float
        Sampling step of the raw readings, s.

    Returns
    -------
    ndarray, shape (N, 6)
        The sections; unit gain at DC.
    """
    a = _pole(config, dt_s)
    sos = np.zeros((int(config.filter_order), 6))
    sos[:, 0] = 1.0 - a
    sos[:, 3] = 1.0
    sos[:, 4] = -a
    return sos


def filter_group_delay_s(config: GravimeterConfig, dt_s: float) -> float:
    """Exact DC group delay of the discrete cascade, N a / (1 - a) dt (a: the section's pole).

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter (its filter's order and time constant).
    dt_s : float
        Step of the discrete cascade, s.

    Returns
    -------
    float
        Group delay, s.
    """
    a = _pole(config, dt_s)
    return int(config.filter_order) * a / (1.0 - a) * dt_s


def noise_gain(config: GravimeterConfig, dt_s: float) -> float:
    """Output over input variance of white noise through the discrete cascade: sum_k h[k]^2 = (1 - a)^(2N)
    2F1(N, N; 1; a^2).

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter whose processing filter the noise passes.
    dt_s : float
        Sampling step, s (the section's pole is exp(-dt_s / tau_s)).

    Returns
    -------
    float
        Variance gain, dimensionless.
    """
    from scipy import special

    n = int(config.filter_order)
    a = _pole(config, dt_s)
    return float((1.0 - a) ** (2 * n) * special.hyp2f1(n, n, 1.0, a * a))


def raw_noise_sigma_mgal(config: GravimeterConfig, dt_s: float) -> float:
    """White noise of the raw reading that gives the processed output its `noise_mgal`.

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter; `noise_mgal` is the processed output's noise.
    dt_s : float
        Sampling step of the raw readings, s.

    Returns
    -------
    float
        1-sigma of the raw reading's white noise, mGal.
    """
    return config.noise_mgal / math.sqrt(noise_gain(config, dt_s))


def startup_transient_s(config: GravimeterConfig) -> float:
    """Time for the processing cascade's step response to come within STEP_SETTLE_FRACTION of its final value.

    Step residual of N lags: exp(-x) sum_{k<N} x^k / k!, x = t / tau_s (the regularized upper gamma Q(N, x)); the
    continuous form is used (the discrete one differs by O(dt / tau_s)).

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter; its filter's order N and section time constant tau_s set the transient.

    Returns
    -------
    float
        Transient, s, dropped from the start of the processed series.
    """
    from scipy import special

    n = int(config.filter_order)
    x = special.gammainccinv(n, STEP_SETTLE_FRACTION)
    return float(x * section_time_constant_s(config))


def filter_amplitude_response(config: GravimeterConfig, freq_hz, dt_s: float) -> np.ndarray:
    """Amplitude response |H(f)| of the discrete cascade.

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter whose processing filter is evaluated.
    freq_hz : array_like
        Frequencies, Hz.
    dt_s : float
        Sampling step, s (frequencies up to 1 / (2 dt_s) mean something).

    Returns
    -------
    ndarray
        |H(f)|, dimensionless (1 at DC), shaped like `freq_hz`.
    """
    w = 2.0 * math.pi * np.asarray(freq_hz, dtype=float) * dt_s
    a = _pole(config, dt_s)
    h1 = (1.0 - a) / np.abs(1.0 - a * np.exp(-1j * w))
    return h1 ** int(config.filter_order)


def processed_noise_autocorrelation(config: GravimeterConfig, lag_s, dt_s: float) -> np.ndarray:
    """Autocorrelation of the processed (filtered) white noise: sum h[k] h[k+L] / sum h[k]^2.

    Parameters
    ----------
    config : GravimeterConfig
        The gravimeter whose processed noise is correlated by its filter.
    lag_s : array_like
        Lags, s, rounded to whole steps.
    dt_s : float
        Sampling step, s; the lags are whole multiples of it.

    Returns
    -------
    ndarray
        Correlation coefficient at each lag, dimensionless (1 at lag 0), shaped like `lag_s`.
    """
    from scipy import signal, special

    lags = np.rint(np.abs(np.asarray(lag_s, dtype=float)) / dt_s).astype(np.int64)
    a = _pole(config, dt_s)
    n_h = int(np.ceil((special.gammainccinv(int(config.filter_order), 1e-12) + 5.0) / -math.log(a))) + 1
    imp = np.zeros(n_h + int(lags.max(initial=0)))
    imp[0] = 1.0
    h = signal.sosfilt(filter_sos(config, dt_s), imp)
    h0 = h[:n_h]
    r0 = float(h0 @ h0)
    out = np.array([float(h0 @ h[lag:lag + n_h]) / r0 for lag in lags.ravel()])  # few lags: loop over lags only
    return out.reshape(lags.shape)


def _uniform_step(time_s) -> tuple[np.ndarray, float]:
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"expected a 1-D array of at least 2 times, got shape {t.shape}.", key="time_s")
    d = np.diff(t)
    dt = float(np.median(d))
    if not dt > 0.0 or np.max(np.abs(d - dt)) > 1e-6 * dt:
        raise InputError(f"the gravimeter needs uniformly spaced, increasing times (median step {dt:g} s, "
                         f"worst deviation {np.max(np.abs(d - dt)):g} s).", key="time_s")
    return t, dt


def apply_processing_filter(time_s, x, config: GravimeterConfig) -> tuple[np.ndarray, np.ndarray]:
    """The processing filter, delay compensation, start-up drop and decimation applied to a signal at the steps.

    Linear in x (the start-up initialization too), so the fusion can use it to bring any per-step error (e.g.
    `predicted_error_mgal`) to the measurement times.

    Parameters
    ----------
    time_s : ndarray, shape (N,)
        Step times, s.
    x : ndarray, shape (N,)
        The signal, in any unit.
    config : GravimeterConfig
        The gravimeter's processing (filter, decimation interval).

    Returns
    -------
    t_meas : ndarray, shape (M,)
        Measurement times (delay compensated), s.
    x_meas : ndarray, shape (M,)
        The filtered, decimated signal, in the unit of `x`.
    """
    from scipy import signal

    t, dt = _uniform_step(time_s)
    x = np.asarray(x, dtype=float)
    if x.shape != t.shape:
        raise InputError(f"signal shape {x.shape} differs from time_s shape {t.shape}.", key="time_s")
    sos = filter_sos(config, dt)
    zi = signal.sosfilt_zi(sos) * x[0]  # steady state for the first sample: no transient for a constant input
    y, _ = signal.sosfilt(sos, x, zi=zi)
    delay = filter_group_delay_s(config, dt)
    t_drop = startup_transient_s(config)
    step = config.measurement_interval_s
    t0, t1 = t[0], t[-1]
    j0 = math.ceil((t_drop - delay) / step - 1e-9)
    j1 = math.floor((t1 - t0 - delay) / step + 1e-9)
    j = np.arange(max(j0, 0), j1 + 1)
    t_meas = t0 + j * step
    x_meas = np.interp(t_meas + delay, t, y)
    return t_meas, x_meas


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
    t, dt = _uniform_step(time_s)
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
    t, dt = _uniform_step(time_s)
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
