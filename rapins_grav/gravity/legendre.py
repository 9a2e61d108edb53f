"""Fully normalized associated Legendre functions (4 pi normalization, no Condon-Shortley phase) by the forward column
recursion (Holmes & Featherstone 2002, unscaled: fine to degree ~1800 away from the poles), for the analysis and
the synthesis of global models (`gravity.model_recovery`, `gravity.model_synthesis`)."""

from __future__ import annotations

import math

import numpy as np


def recursion_constants(nmax: int):
    """The forward column recursion's coefficients of the fully normalized Legendre functions.

    Parameters
    ----------
    nmax : int
        The largest degree of the functions.

    Returns
    -------
    a, b, f : numpy.ndarray
        (nmax + 1, nmax + 1) the recursion's a_nm, b_nm and the derivative factor f_nm (dP_nm/dpsi =
        (f P_{n-1,m} - n t P_nm) / u); zero where undefined.
    """
    n = np.arange(nmax + 1, dtype=float)[:, None]
    m = np.arange(nmax + 1, dtype=float)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.sqrt((2 * n - 1) * (2 * n + 1) / ((n - m) * (n + m)))
        b = np.sqrt((2 * n + 1) * (n + m - 1) * (n - m - 1) / ((n - m) * (n + m) * (2 * n - 3)))
        f = np.sqrt((n * n - m * m) * (2 * n + 1) / (2 * n - 1))       # dP_nm/dpsi = (f P_{n-1,m} - n t P_nm) / u
    return np.nan_to_num(a), np.nan_to_num(b), np.nan_to_num(f)


def _sectorials(psi: np.ndarray, nmax: int) -> np.ndarray:
    """P_mm(sin psi) for all m, (rows, nmax + 1), in log space (no overflow; underflow to 0 near the poles)."""
    m = np.arange(nmax + 1)
    fac = np.ones(nmax + 1)
    if nmax >= 1:
        fac[1] = math.sqrt(3.0)
    fac[2:] = np.sqrt((2 * m[2:] + 1) / (2 * m[2:]))
    with np.errstate(divide="ignore"):
        return np.exp(np.cumsum(np.log(fac))[None, :] + m[None, :] * np.log(np.cos(psi))[:, None])


def legendre_rows(psi: np.ndarray, nmax: int):
    """Fully normalized Legendre functions at sin(psi), one degree at a time.

    Parameters
    ----------
    psi : numpy.ndarray
        (rows,) geocentric latitudes, rad (not at the poles).
    nmax : int
        The largest degree.

    Yields
    ------
    n : int
        The degree.
    p, p1 : numpy.ndarray
        (rows, nmax + 1): P_n,0..n and P_{n-1},0..n (zero for orders above the degree).
    """
    t = np.sin(psi)[:, None]
    a, b, _ = recursion_constants(nmax)
    pmm = _sectorials(psi, nmax)
    rows = psi.size
    p1 = np.zeros((rows, nmax + 1))
    p2 = np.zeros((rows, nmax + 1))
    for n in range(nmax + 1):
        p = np.zeros((rows, nmax + 1))
        p[:, n] = pmm[:, n]
        if n >= 1:
            p[:, n - 1] = math.sqrt(2 * n + 1) * t[:, 0] * p1[:, n - 1]
        if n >= 2:
            p[:, :n - 1] = a[n, :n - 1] * t * p1[:, :n - 1] - b[n, :n - 1] * p2[:, :n - 1]
        yield n, p, p1
        p2, p1 = p1, p
