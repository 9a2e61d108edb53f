"""Equivalent-information white levels of the measurement noise budget (fusion.noise_levels = "information", the
default; docs/fusion.md "Equivalent-information white levels").

A correlated term of the budget carried as white noise per reading is given the variance for which the position
offset the solver fits over the track has the variance it reports (`information_levels`); at zero frequency that
is the zero-frequency inflation variance x (correlation time / interval) of `measurement_model.noise_budget`, which
the "zero_frequency" setting keeps. `information_budget` builds the terms of a run's budget with the correlation
the model gives each.
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.estimation.map_field import sparse_surrogate
from rapins_grav.estimation.measurement_model import map_white_error

NOISE_LEVELS = ("zero_frequency", "information")   # fusion.noise_levels: how a correlated term becomes white
INFORMATION_ITERATIONS = 6      # fixed-point passes of `information_levels` (the levels change < 1e-3 after 4)


def gaussian_correlation(integral_time_s: float):
    """rho(t) = exp(-(t / a)^2) with a = integral_time_s / sqrt(pi): a Gaussian correlation whose two-sided
    integral is `integral_time_s` (s); the shape the model gives a term correlated over one map cell or one node
    spacing of travel (the zero-frequency inflation of `noise_budget` keeps only its integral)."""
    a = max(integral_time_s, 1e-9) / math.sqrt(math.pi)
    return lambda lag_s: np.exp(-(np.asarray(lag_s, dtype=float) / a) ** 2)


def _spectrum(rho_of_lag, lag_s: np.ndarray, n_fft: int) -> np.ndarray:
    """sum_L rho(L) cos(2 pi k L / n_fft) over the lags -L..L (rho a callable of the lags `lag_s`, 0, Delta, ..;
    fewer than n_fft / 2 of them) at the rfft frequencies k = 1 .. n_fft / 2: the per-reading spectrum."""
    r = np.asarray(rho_of_lag(lag_s), dtype=float)
    seq = np.zeros(n_fft)
    seq[:r.size] = r
    seq[n_fft - r.size + 1:] = r[:0:-1]
    return np.fft.rfft(seq).real[1:]


def information_levels(grad_n, grad_e, interval_s: float, map_error_cov, terms: dict, speed_m_s: float) -> dict:
    """The white variance per reading of each correlated term that gives the position the information it has
    (docs/fusion.md, "Equivalent-information white levels").

    A term of variance s^2 and autocorrelation rho carried as white noise of variance w per reading: a position
    offset dp fitted by generalized least squares to readings z_j = g_j . dp + (the correlated map error) + noise,
    with the model's spectrum S_m(f) = sum_i w_i + S_e(f) (S_e the map-error model's along-track spectrum: the map
    error absorbs the low frequencies), reports the variance (sum_f |G|^2 / S_m)^-1 and has the actual variance
    sum_f |G|^2 S_true / S_m^2 / (sum_f |G|^2 / S_m)^2 (long record, G the along-track spectrum of the map's
    gradient, S_true the terms' true spectra). They agree, term by term, when

        w_i = tr(M^-1 B_i M^-1) / tr(M^-1 D M^-1),     M = sum_f G G^H / S_m,   D = sum_f G G^H / S_m^2,
        B_i = sum_f G G^H S_i / S_m^2,                 S_i(f) = s_i^2 sum_L rho_i(L) e^(-2 pi i f L Delta)

    (G(f) the 2-vector of the north and east gradients' spectra; for one axis w_i = sum |G|^2 S_i / S_m^2 /
    sum |G|^2 / S_m^2): a weighted mean of the term's spectrum over the band the map's gradient and the map error
    leave to the position; at zero frequency S_i(0) = s_i^2 tau_i / Delta is the zero-frequency inflation. With
    these levels the reported trace of the offset's covariance is the actual one term by term (the map error's part
    is exact by construction). Solved by fixed-point
    iteration from the zero-frequency levels. Exact for a position error constant over the terms' correlation
    times (minutes) and a stationary track; the map's gradient is the navigation map's along the INS track (no
    truth).

    Parameters
    ----------
    grad_n, grad_e : array_like (M,)
        The navigation map's gradient at the readings, mGal/m (uniformly `interval_s` apart).
    interval_s : float
        The readings' interval, s.
    map_error_cov : CovarianceModel or None
        The correlated map error's covariance the model carries (its along-track covariance at speed_m_s).
    terms : dict
        {name: (variance mGal^2, rho callable of the lag in s)}.
    speed_m_s : float
        m/s.

    Returns
    -------
    dict
        {name: white variance per reading, mGal^2}.
    """
    g = np.column_stack([np.asarray(grad_n, dtype=float), np.asarray(grad_e, dtype=float)])
    m = g.shape[0]
    terms = {k: v for k, v in terms.items() if v[0] > 0}
    if m < 8 or not terms:
        return {k: v[0] for k, v in terms.items()}
    n_fft = 1 << int(math.ceil(math.log2(2 * m)))
    spec = np.fft.rfft(g - g.mean(axis=0), n=n_fft, axis=0)[1:]     # f = 0 is the bias's
    gg = np.real(spec[:, :, None] * np.conj(spec[:, None, :]))       # (F, 2, 2): G(f) G(f)^H
    s_e = np.zeros(gg.shape[0])
    if map_error_cov is not None:
        v = max(speed_m_s, 0.1)
        n_lag = int(min(m, 6.0 * map_error_cov.e_folding_m / v / interval_s + 1))
        lag = np.arange(n_lag) * interval_s
        s_e = np.clip(_spectrum(lambda t: map_error_cov(v * t), lag, n_fft), 0.0, None)
    true, levels = {}, {}
    for k, (var, rho) in terms.items():
        n_lag = 1
        while n_lag < m and abs(float(rho(n_lag * interval_s))) > 1e-6:
            n_lag *= 2
        lag = np.arange(min(n_lag, m)) * interval_s
        true[k] = var * np.clip(_spectrum(rho, lag, n_fft), 0.0, None)
        levels[k] = var * max(1.0, float(np.sum(rho(lag)) * 2 - 1))    # start: the zero-frequency level
    for _ in range(INFORMATION_ITERATIONS):
        s_m = sum(levels.values()) + s_e
        m_inv = np.linalg.inv(np.einsum("fij,f->ij", gg, 1.0 / s_m))
        tr = lambda wf: float(np.trace(m_inv @ np.einsum("fij,f->ij", gg, wf) @ m_inv))   # noqa: E731
        d = tr(1.0 / s_m ** 2)
        levels = {k: tr(true[k] / s_m ** 2) / d for k in terms}
    return levels


def information_budget(g, dt, measurement_interval_s: float, map_attrs, map_resolution_arcmin: float,
                       sigma_mgal: float, speed, white_corr, white_corr_len, cov, node: tuple | None, grad_n, grad_e,
                       shaping: bool) -> dict:
    """`information_levels` of the budget's correlated white terms (fusion.noise_levels = "information"), with the
    correlation each has in the model: the processed gravimeter noise its filter's exact autocorrelation (absent
    with the shaping states, which carry it), the map's white errors and a node spacing's interpolation error a
    Gaussian correlation of the integral the zero-frequency inflation uses (one map cell, one node spacing of
    travel: `gaussian_correlation`), the short correlated map error its Gaussian covariance along the track.

    Parameters
    ----------
    g, dt, measurement_interval_s, map_attrs, map_resolution_arcmin, sigma_mgal, speed, white_corr, white_corr_len
        As `noise_budget`.
    cov : CovarianceModel or None
        The correlated map error (the nodes' or the state's; its sparse surrogate is what the nodes' prior carries).
    node : tuple or None
        (spacing m, variance mGal^2) of the node field's interpolation error (`node_interpolation`), or None.
    grad_n, grad_e : array_like (M,)
        The navigation map's gradient at the readings along the INS track, mGal/m.
    shaping : bool
        The gravimeter noise is carried by shaping states.

    Returns
    -------
    dict
        {"gravimeter", "map_white", "short_correlated", "node_interpolation": white variance per reading, mGal^2}
        for the terms present.
    """
    from rapins_grav.gravity.gravimeter_filter import processed_noise_autocorrelation

    v = max(speed, 0.1)
    white_map2, cell_m = map_white_error(map_attrs, map_resolution_arcmin)
    terms = {"map_white": (white_map2, gaussian_correlation(cell_m / v)),
             "short_correlated": (float(white_corr),
                                  lambda t: np.exp(-(v * np.asarray(t, dtype=float) / max(white_corr_len, 1e-9)) ** 2))}
    if not shaping:
        terms["gravimeter"] = (sigma_mgal ** 2, lambda t: processed_noise_autocorrelation(g, t, dt))
    if node is not None:
        terms["node_interpolation"] = (node[1], gaussian_correlation(node[0] / v))
    along = sparse_surrogate(cov) if cov is not None else None
    return information_levels(grad_n, grad_e, measurement_interval_s, along, terms, speed)
