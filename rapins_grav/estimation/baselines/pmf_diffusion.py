"""The point-mass filter's diffusion step: the grid's mass (and its bias moments) convolved with the horizontal
process noise N(0, Q) by the exact Gaussian Fourier multiplier on a zero-padded transform."""

from __future__ import annotations

import numpy as np

from rapins_grav.errors import InputError

FFT_LENGTHS = ("fast", "minimal")


def fft_length(N: int, pad: int, fft: str = "fast") -> int:
    """The transform length of a zero-padded convolution of an N-point axis with `pad` cells of padding each side.

    "fast" takes the smallest ODD length >= N + 2 pad whose prime factors are 3, 5 and 7 (pocketfft's fast radices;
    the extra cells are zeros after the grid). Odd, because an even length samples the Nyquist frequency, where the
    Gaussian multiplier with a correlation term exp(-Q_01 w0 w1) is not Hermitian: on a posterior with cell-scale
    structure an even length's convolution is further from the linear one than the neighbouring odd lengths'
    (tests/test_baselines.py::test_pmf_fast_fft_length_is_a_closer_linear_convolution; docs/sweeps.md, "Cost").

    Parameters
    ----------
    N, pad : int
        Grid points per axis and the padding per side, cells.
    fft : {"fast", "minimal"}
        "fast": as above (75 for the default 61-point grid); "minimal": N + 2 pad itself (61 + 6 = 67 for the sweep's
        sub-cell diffusion, a prime: a slow transform).

    Returns
    -------
    int
    """
    if fft not in FFT_LENGTHS:
        raise InputError(f"fft must be one of {FFT_LENGTHS}, got {fft!r}.", key="fft")
    L = N + 2 * pad
    if fft == "minimal":
        return L
    L += 1 - L % 2
    while not _smooth_odd(L):
        L += 2
    return L


def _smooth_odd(n: int) -> bool:
    """Whether the odd number n has no prime factor above 7."""
    for f in (3, 5, 7):
        while n % f == 0:
            n //= f
    return n == 1


def _convolve(f: np.ndarray, Qi: np.ndarray, fft: str = "fast") -> np.ndarray:
    """Convolution of a grid function (N, N), or of a stack of them (..., N, N) each alike, with N(0, Qi) (Qi in
    index units) by the exact Gaussian Fourier multiplier on a zero-padded grid; the part that leaves the grid is
    cut off.

    The transform is circular over its length L >= N + 2 pad (`fft_length`), pad = 5 sd + 2 cells: a linear
    convolution of the grid up to the kernel's tail beyond L - N cells, which wraps around. More padding (a fast
    length) only moves the wrap further out; the grid, its spacing and the kernel's multiplier are unchanged."""
    lam_max = float(np.linalg.eigvalsh(Qi)[-1])
    if lam_max < 1e-8:
        return f
    N = f.shape[-1]
    pad = int(min(N, np.ceil(5.0 * np.sqrt(lam_max)) + 2))
    L = fft_length(N, pad, fft)
    g = np.zeros(f.shape[:-2] + (L, L))
    g[..., pad:pad + N, pad:pad + N] = f
    F = np.fft.rfft2(g)
    w0 = 2 * np.pi * np.fft.fftfreq(L)[:, None]
    w1 = 2 * np.pi * np.fft.rfftfreq(L)[None, :]
    mult = np.exp(-0.5 * (Qi[0, 0] * w0 * w0 + 2 * Qi[0, 1] * w0 * w1 + Qi[1, 1] * w1 * w1))
    out = np.fft.irfft2(F * mult, s=(L, L))
    return out[..., pad:pad + N, pad:pad + N]


def _convolve_moments(w, mb, pb, Qi, fft="fast"):
    """Convolve the mass and the mass-weighted bias moments; recover the conditional moments (moment matching)."""
    w_c, m1, m2 = _convolve(np.stack([w, w * mb, w * (pb + mb * mb)]), Qi, fft)     # one transform of the three
    w_c = np.clip(w_c, 0.0, None)
    tot = w_c.sum()
    w_c /= tot
    m1 /= tot
    m2 /= tot
    tiny = w_c < 1e-300
    mb_g = float(np.sum(w * mb))
    pb_g = float(np.sum(w * (pb + mb * mb))) - mb_g**2
    safe = np.where(tiny, 1.0, w_c)
    mb_n = np.where(tiny, mb_g, m1 / safe)
    pb_n = np.where(tiny, pb_g, m2 / safe - mb_n**2)
    pb_floor = 1e-12 * max(pb_g, 1e-12)
    return w_c, mb_n, np.maximum(pb_n, pb_floor)
