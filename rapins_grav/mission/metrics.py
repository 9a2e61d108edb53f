"""Summary statistics of navigation errors: RMS/max/final, drift rate, spectral peaks, CEP."""

from __future__ import annotations

import numpy as np

from rapins_grav.units import HOUR, NMI


def position_stats(err_north_m: np.ndarray, err_east_m: np.ndarray) -> dict:
    """RMS, max and final of the horizontal position error, m."""
    hor = np.hypot(err_north_m, err_east_m)
    ok = np.isfinite(hor)
    if not ok.any():
        return {"rms": float("nan"), "max": float("nan"), "final": float("nan")}
    hor = hor[ok]
    return {"rms": float(np.sqrt(np.mean(hor**2))), "max": float(hor.max()), "final": float(hor[-1])}


def drift_rate_nmi_per_h(time_s: np.ndarray, err_north_m: np.ndarray, err_east_m: np.ndarray,
                         until_s: float | None = None) -> float:
    """Least-squares slope through the origin of the horizontal error against time, nmi/h."""
    t = np.asarray(time_s)
    hor = np.hypot(err_north_m, err_east_m)
    m = np.isfinite(hor) if until_s is None else (np.isfinite(hor) & (t <= until_s))
    return float(np.sum(hor[m] * t[m]) / np.sum(t[m] ** 2) * HOUR / NMI)


def amplitude_spectrum(time_s: np.ndarray, x: np.ndarray, pad_factor: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum (units of x) of a uniformly sampled record, mean and linear trend removed,
    Hann window (amplitude-corrected), zero-padded `pad_factor` times for a fine frequency grid. Returns (f_hz, amp)."""
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(x, dtype=float)
    dt = float(t[1] - t[0])
    x = x - np.polyval(np.polyfit(t, x, 1), t)
    w = np.hanning(x.size)
    nfft = int(2 ** np.ceil(np.log2(x.size * pad_factor)))
    spec = np.fft.rfft(x * w, nfft)
    amp = 2.0 * np.abs(spec) / w.sum()
    return np.fft.rfftfreq(nfft, dt), amp


def spectral_peak_period_s(time_s, x, period_min_s: float, period_max_s: float) -> tuple[float, float]:
    """Period (s) and amplitude of the largest amplitude-spectrum peak with period in [period_min_s, period_max_s]."""
    f, amp = amplitude_spectrum(time_s, x)
    band = (f >= 1.0 / period_max_s) & (f <= 1.0 / period_min_s)
    i = np.argmax(np.where(band, amp, -np.inf))
    return float(1.0 / f[i]), float(amp[i])


def band_amplitude(time_s, x, period_s: float, rel_halfwidth: float = 0.1) -> float:
    """Largest spectral amplitude within +-rel_halfwidth of `period_s` (e.g. the Schuler line)."""
    return spectral_peak_period_s(time_s, x, period_s / (1 + rel_halfwidth), period_s * (1 + rel_halfwidth))[1]


def cep50(err_north_m: np.ndarray, err_east_m: np.ndarray) -> float:
    """Circular error probable: the median horizontal error, m."""
    hor = np.hypot(err_north_m, err_east_m)
    return float(np.nanmedian(hor))
