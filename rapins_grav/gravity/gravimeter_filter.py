"""The gravimeter's processing filter: its design, its response and its application to a reading at the navigator
step (`gravity.gravimeter.process_gravimeter` runs it; the noise budget and the prediction use its formulas).
Its functions take the gravimeter's configuration, a `gravity.gravimeter.GravimeterConfig` (that module imports this
one).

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
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.errors import InputError


# The start-up transient is over when the step response is within this fraction of its final value.
STEP_SETTLE_FRACTION = 1e-3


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
    from scipy import special

    from rapins_grav.ins.recursive_filters import sosfilt

    lags = np.rint(np.abs(np.asarray(lag_s, dtype=float)) / dt_s).astype(np.int64)
    a = _pole(config, dt_s)
    n_h = int(np.ceil((special.gammainccinv(int(config.filter_order), 1e-12) + 5.0) / -math.log(a))) + 1
    imp = np.zeros(n_h + int(lags.max(initial=0)))
    imp[0] = 1.0
    h = sosfilt(filter_sos(config, dt_s), imp)
    h0 = h[:n_h]
    r0 = float(h0 @ h0)
    out = np.array([float(h0 @ h[lag:lag + n_h]) / r0 for lag in lags.ravel()])  # few lags: loop over lags only
    return out.reshape(lags.shape)


def uniform_step(time_s) -> tuple[np.ndarray, float]:
    """The times as a float array and their step, checked uniformly spaced and increasing.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Times of the samples, s (n >= 2).

    Returns
    -------
    t : ndarray, shape (n,)
        The times, s.
    dt : float
        Their (median) step, s.

    Raises
    ------
    InputError
        When the times are not such an array.
    """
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
    from rapins_grav.ins.recursive_filters import sosfilt, sosfilt_zi

    t, dt = uniform_step(time_s)
    x = np.asarray(x, dtype=float)
    if x.shape != t.shape:
        raise InputError(f"signal shape {x.shape} differs from time_s shape {t.shape}.", key="time_s")
    sos = filter_sos(config, dt)
    zi = sosfilt_zi(sos) * x[0]  # steady state for the first sample: no transient for a constant input
    y = sosfilt(sos, x, zi)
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
