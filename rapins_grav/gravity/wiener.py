"""The navigation map: the map product Wiener-filtered against its own error, and the covariance of what remains.

A map product is the field plus an error, map = T + e, with e independent of T (not of the map). Where the field is
flat, a large part of the map's short-wavelength structure is error, and a navigator that takes the map at face
value fixes its position on error features with a confident covariance. The Bayesian answer is the posterior mean
of the field given the map, E[T | map] = W * map with the Wiener filter W(k) = P_T(k) / (P_T(k) + P_e(k)), whose
error T - W * map is a stationary field of spectrum P_e W (P_T, P_e: the field's and the error's power spectra).

P_e comes from the map's stated error model (sigma, correlation length); P_T is estimated from the map itself,
P_T = max(P_map - P_e, 0) with P_map the map's radially averaged, smoothed periodogram, so the filter needs nothing
the navigator would not have. Computed on a planar metric grid at the region's central latitude (the map subset
around the track, mirror-padded against edge effects). What the filter does to the navigation is in
docs/consistency.md.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from rapins_grav.ins.earth import radii


def _metric_steps(lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[float, float]:
    lat0 = math.radians(0.5 * (lat_deg[0] + lat_deg[-1]))
    r_m, r_n = radii(lat0)
    dy = math.radians(lat_deg[1] - lat_deg[0]) * float(r_m)
    dx = math.radians(lon_deg[1] - lon_deg[0]) * float(r_n) * math.cos(lat0)
    return dy, dx


def wiener_map(dg: xr.DataArray, error_cov, *, n_bins: int = 16):
    """Wiener-filter an anomaly grid against its own error (the module docstring gives the filter).

    Parameters
    ----------
    dg : xarray.DataArray
        The map, mGal, on ("lat", "lon") degrees.
    error_cov : callable
        Isotropic covariance of the map's error, `error_cov(r_m)` in mGal^2 at distances r in m.
    n_bins : int, optional
        Radial bins of the periodogram from which the field's spectrum is estimated.

    Returns
    -------
    filtered : xarray.DataArray
        The filtered map, mGal, on the same grid.
    r_m : ndarray, shape (R,)
        Distances, m.
    c_mgal2 : ndarray, shape (R,)
        Covariance of the filtered map's error at those distances, mGal^2.
    diagnostics : dict
        The error's sigma before and after the filter and the RMS change of the map, mGal.
    """
    v = np.asarray(dg.transpose("lat", "lon").values, dtype=float)
    lat = np.asarray(dg["lat"].values, float)
    lon = np.asarray(dg["lon"].values, float)
    dy, dx = _metric_steps(lat, lon)
    ny, nx = v.shape
    fill = np.where(np.isfinite(v), v, np.nanmean(v))
    mean = float(fill.mean())
    big = np.pad(fill - mean, ((ny // 2, ny // 2), (nx // 2, nx // 2)), mode="reflect")
    Ny, Nx = big.shape
    ky = 2 * np.pi * np.fft.fftfreq(Ny, dy)
    kx = 2 * np.pi * np.fft.fftfreq(Nx, dx)
    K = np.hypot(ky[:, None], kx[None, :])
    # the error's spectrum from its covariance on the periodic grid (lags wrap around)
    yy = np.minimum(np.arange(Ny), Ny - np.arange(Ny)) * dy
    xx = np.minimum(np.arange(Nx), Nx - np.arange(Nx)) * dx
    pe = np.maximum(np.real(np.fft.fft2(error_cov(np.hypot(yy[:, None], xx[None, :])))), 0.0)
    F = np.fft.fft2(big)
    pm = np.abs(F) ** 2 / (Ny * Nx)                      # the map's periodogram, same normalization as pe
    # radially averaged in log-spaced wavenumber bins, then P_T = max(P_map - P_e, 0) per bin
    kpos = K[K > 0]
    edges = np.geomspace(kpos.min(), K.max() * 1.0001, n_bins + 1)
    idx = np.clip(np.digitize(K, edges) - 1, 0, n_bins - 1)
    cnt = np.bincount(idx.ravel(), minlength=n_bins)
    pm_b = np.bincount(idx.ravel(), pm.ravel(), minlength=n_bins) / np.maximum(cnt, 1)
    pe_b = np.bincount(idx.ravel(), pe.ravel(), minlength=n_bins) / np.maximum(cnt, 1)
    pt_b = np.maximum(pm_b - pe_b, 0.0)
    kc = np.sqrt(edges[:-1] * edges[1:])
    ok = cnt > 0
    pt = np.exp(np.interp(np.log(np.maximum(K, kpos.min())), np.log(kc[ok]), np.log(pt_b[ok] + 1e-30)))
    w = pt / (pt + np.maximum(pe, 1e-30))
    w[K == 0] = 1.0
    filt = np.real(np.fft.ifft2(F * w))[ny // 2:ny // 2 + ny, nx // 2:nx // 2 + nx] + mean
    filt = np.where(np.isfinite(v), filt, np.nan)
    c = np.real(np.fft.ifft2(pe * w))
    n_r = min(Ny, Nx) // 2
    r_tab = np.arange(n_r) * min(dy, dx)
    # radial profile of the (isotropic) covariance from its two axes
    cy = np.interp(r_tab, yy[:Ny // 2], c[:Ny // 2, 0])
    cx = np.interp(r_tab, xx[:Nx // 2], c[0, :Nx // 2])
    c_tab = 0.5 * (cy + cx)
    out = dg.transpose("lat", "lon").copy(data=filt)
    out.attrs.update(dg.attrs)
    out.attrs["navigation_filter"] = "Wiener filter against the map's error model (rapins_grav.gravity.wiener)"
    diag = {"error_sigma_in_mgal": math.sqrt(float(error_cov(np.array(0.0)))),
            "error_sigma_out_mgal": math.sqrt(max(c_tab[0], 0.0)),
            "map_rms_change_mgal": float(np.sqrt(np.nanmean((filt - v) ** 2)))}
    return out, r_tab, c_tab, diag
