"""Spherical-harmonic synthesis of a global model's fields (`gravity.models` describes the fields and their signs).

Fully normalized Legendre functions by the forward column recursion (Holmes & Featherstone 2002, unscaled), the WGS84
normal potential's even zonals, and the disturbance, anomaly, deflections and geoid on a grid (`synthesize`) or at
scattered points (`synthesize_points`) from a `gravity.models.Coefficients`.
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.gravity.legendre import legendre_rows, recursion_constants
from rapins_grav.gravity.models import MODELS, Coefficients
from rapins_grav.ins import earth
from rapins_grav.units import MGAL


ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0


def normal_zonals(nmax: int = 10) -> dict:
    """The even zonal coefficients of the WGS84 normal gravitational potential, fully normalized.

    From the defining constants of WGS84 (Heiskanen & Moritz 1967, 2-92; the J_2n series, 2-165), in WGS84's GM and a.

    Parameters
    ----------
    nmax : int
        The largest degree returned (the even degrees 2..nmax).

    Returns
    -------
    dict
        Degree 2k -> C_{2k,0} for 2 <= 2k <= nmax.
    """
    a, f, gm, om = earth.A_WGS84, earth.F_WGS84, earth.GM_WGS84, earth.OMEGA_EARTH
    b = a * (1.0 - f)
    e2 = 1.0 - (b / a) ** 2
    ep = math.sqrt(a * a - b * b) / b
    m = om * om * a * a * b / gm
    q0 = 0.5 * ((1.0 + 3.0 / ep ** 2) * math.atan(ep) - 3.0 / ep)
    j2 = e2 / 3.0 * (1.0 - 2.0 * m * ep / (15.0 * q0))
    out = {}
    for k in range(1, nmax // 2 + 1):
        j2n = (-1) ** (k + 1) * 3.0 * e2 ** k / ((2 * k + 1) * (2 * k + 3)) * (1.0 - k + 5.0 * k * j2 / e2)
        out[2 * k] = -j2n / math.sqrt(4 * k + 1)
    return out


def disturbing_coefficients(c: Coefficients, nmax: int | None = None):
    """The coefficients of the disturbing potential T = V - U in the model's (GM, a) scaling.

    Parameters
    ----------
    c : gravity.models.Coefficients
        The model's coefficients.
    nmax : int or None
        The truncation degree (None: c.max_degree).

    Returns
    -------
    dC, dS : numpy.ndarray
        (nmax + 1, nmax + 1), degrees 0 and 1 set to zero.
    """
    n = c.max_degree if nmax is None else nmax
    dC = c.C[:n + 1, :n + 1].copy()
    dS = c.S[:n + 1, :n + 1].copy()
    for deg, cn in normal_zonals(10).items():
        if deg <= n:
            dC[deg, 0] -= (earth.GM_WGS84 / c.gm_m3_s2) * (earth.A_WGS84 / c.radius_m) ** deg * cn
    dC[0, :] = 0.0
    dS[0, :] = 0.0
    if n >= 1:
        dC[1, :] = 0.0
        dS[1, :] = 0.0
    return dC, dS


def geocentric(lat_deg, h_m=0.0):
    """The geocentric radius and latitude of geodetic positions on WGS84.

    Parameters
    ----------
    lat_deg : array_like
        Geodetic latitude, degrees.
    h_m : array_like
        Geodetic height, m.

    Returns
    -------
    r_m : numpy.ndarray
        Geocentric radius, m.
    psi_rad : numpy.ndarray
        Geocentric latitude, rad.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    e2 = earth.E2_WGS84
    rn = earth.A_WGS84 / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
    p = (rn + h_m) * np.cos(lat)
    z = (rn * (1.0 - e2) + h_m) * np.sin(lat)
    return np.hypot(p, z), np.arctan2(z, p)


def _lattice_sums(dC, dS, nmax, r, psi, a, progress=None):
    """Per row and order m: sums over degree of q^n C P, q^n S P, (n+1) q^n (C, S) P, q^n (C, S) dP/dpsi.
    `progress(fraction)`: called every ~2 % of the degree loop (degree n costs ~n + 1)."""
    rows, M = psi.size, nmax + 1
    _, _, fd = recursion_constants(nmax)
    t = np.sin(psi)[:, None]
    u = np.cos(psi)[:, None]
    q = (a / r)[:, None]
    out = {k: np.zeros((rows, M)) for k in ("TC", "TS", "RC", "RS", "DC", "DS")}
    qn = np.ones((rows, 1))
    work = 0.5 * (nmax + 1) * (nmax + 2)
    every = max(1, (nmax + 1) // 50)
    for n, p, p1 in legendre_rows(psi, nmax):
        if progress is not None and n % every == 0:
            progress(0.5 * n * (n + 1) / work)
        k = n + 1
        c, s = dC[n, :k], dS[n, :k]
        pq = p[:, :k] * qn
        out["TC"][:, :k] += pq * c
        out["TS"][:, :k] += pq * s
        out["RC"][:, :k] += (n + 1) * pq * c
        out["RS"][:, :k] += (n + 1) * pq * s
        dp = (fd[n, :k] * p1[:, :k] - n * t * p[:, :k]) / u * qn
        out["DC"][:, :k] += dp * c
        out["DS"][:, :k] += dp * s
        qn = qn * q
    return out


def _fields(c: Coefficients, lat_deg, h_m, r, psi, T, dTdr, dTdpsi, dTdlon) -> dict:
    """The output quantities from T and its spherical derivatives at geodetic latitudes `lat_deg` (broadcast)."""
    g_r = dTdr
    g_psi = dTdpsi / r
    g_lon = dTdlon / (r * np.cos(psi))
    d = np.radians(lat_deg) - psi                     # geodetic - geocentric latitude
    g_up = np.cos(d) * g_r + np.sin(d) * g_psi
    g_north = -np.sin(d) * g_r + np.cos(d) * g_psi
    lat_b = np.broadcast_to(np.radians(lat_deg), T.shape)
    h_b = np.broadcast_to(np.asarray(h_m, dtype=float), T.shape)
    gam = earth.normal_gravity(lat_b, h_b)
    dgam = earth.normal_gravity(lat_b, h_b + 1.0) - gam          # d gamma / dh, per metre (2e-7 relative error)
    dist = -g_up
    info = MODELS[c.model]
    return {"disturbance": dist / MGAL, "anomaly": (dist + dgam / gam * T) / MGAL,
            "xi": -g_north / gam * ARCSEC_PER_RAD, "eta": -g_lon / gam * ARCSEC_PER_RAD,
            "geoid": T / gam + info.zero_degree_geoid_m, "potential": T}


def synthesize(c: Coefficients, lat_deg, lon_deg, height_m: float = 0.0, *, nmax: int | None = None,
               chunk_rows: int | None = None, progress=None) -> dict:
    """The model's fields (`gravity.models`' module docstring) on a regular grid.

    Parameters
    ----------
    c : gravity.models.Coefficients
        The model's coefficients.
    lat_deg, lon_deg : array_like
        The grid's latitudes (rows) and longitudes (columns), degrees (strictly inside -90..90).
    height_m : float
        The geodetic height, m.
    nmax : int or None
        The truncation degree (None: c.max_degree).
    chunk_rows : int or None
        Latitude rows per chunk (None: about 2e6 / (nmax + 1)).
    progress : callable or None
        progress(fraction), called as the work advances (0..1).

    Returns
    -------
    dict
        2-D arrays keyed disturbance, anomaly (mGal), xi, eta (arcsec), geoid (m), potential (T, m^2/s^2).

    Raises
    ------
    InputError
        For a latitude at or beyond a pole.
    """
    nmax = c.max_degree if nmax is None else int(nmax)
    lat_deg = np.asarray(lat_deg, dtype=float)
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    if np.any(np.abs(lat_deg) >= 90.0):
        raise InputError("latitudes must be strictly inside -90..90 degrees (the poles are not supported)",
                         key="region")
    dC, dS = disturbing_coefficients(c, nmax)
    m = np.arange(nmax + 1)[:, None]
    cm, sm = np.cos(m * lon[None, :]), np.sin(m * lon[None, :])
    chunk = chunk_rows or max(1, int(2_000_000 // (nmax + 1)))
    out = {}
    n_chunks = max(1, -(-lat_deg.size // chunk))
    for i0 in range(0, lat_deg.size, chunk):
        la = lat_deg[i0:i0 + chunk]
        r, psi = geocentric(la, height_m)
        part = None if progress is None else (lambda f, j=i0 // chunk: progress((j + 0.9 * f) / n_chunks))
        L = _lattice_sums(dC, dS, nmax, r, psi, c.radius_m, part)
        k = (c.gm_m3_s2 / r)[:, None]
        T = k * (L["TC"] @ cm + L["TS"] @ sm)
        dTdr = -(k / r[:, None]) * (L["RC"] @ cm + L["RS"] @ sm)
        dTdpsi = k * (L["DC"] @ cm + L["DS"] @ sm)
        dTdlon = k * ((L["TS"] * m.T) @ cm - (L["TC"] * m.T) @ sm)
        f = _fields(c, la[:, None], height_m, r[:, None], psi[:, None], T, dTdr, dTdpsi, dTdlon)
        for key, v in f.items():
            out.setdefault(key, []).append(v)
        if progress is not None:
            progress((i0 // chunk + 1) / n_chunks)
    return {k: np.concatenate(v, axis=0) for k, v in out.items()}


def synthesize_points(c: Coefficients, lat_deg, lon_deg, height_m=0.0, *, nmax: int | None = None) -> dict:
    """The model's fields at scattered points.

    Parameters
    ----------
    c : gravity.models.Coefficients
        The model's coefficients.
    lat_deg, lon_deg, height_m : array_like
        Latitudes and longitudes (degrees) and geodetic heights (m), broadcast together.
    nmax : int or None
        The truncation degree (None: c.max_degree).

    Returns
    -------
    dict
        1-D arrays keyed as `synthesize`'s.
    """
    nmax = c.max_degree if nmax is None else int(nmax)
    lat_deg, lon_deg, h = (np.atleast_1d(np.asarray(v, dtype=float)) for v in np.broadcast_arrays(
        lat_deg, lon_deg, height_m))
    if np.any(np.abs(lat_deg) >= 90.0):
        raise InputError("latitudes must be strictly inside -90..90 degrees (the poles are not supported)",
                         key="points")
    dC, dS = disturbing_coefficients(c, nmax)
    r, psi = geocentric(lat_deg, h)
    L = _lattice_sums(dC, dS, nmax, r, psi, c.radius_m)
    m = np.arange(nmax + 1)[None, :]
    lon = np.radians(lon_deg)[:, None]
    cm, sm = np.cos(m * lon), np.sin(m * lon)
    k = c.gm_m3_s2 / r
    T = k * np.sum(L["TC"] * cm + L["TS"] * sm, axis=1)
    dTdr = -(k / r) * np.sum(L["RC"] * cm + L["RS"] * sm, axis=1)
    dTdpsi = k * np.sum(L["DC"] * cm + L["DS"] * sm, axis=1)
    dTdlon = k * np.sum(m * (L["TS"] * cm - L["TC"] * sm), axis=1)
    return _fields(c, lat_deg, h, r, psi, T, dTdr, dTdpsi, dTdlon)
