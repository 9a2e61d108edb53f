"""Where on a map gravity matching informs the position: the Fisher information per unit of track length, by
heading, and the classical suitability statistics in a moving window.

Information. A vehicle on a straight track of heading theta (unit vector u, north/east) at s (m along it) measures
z(s) = m(p0 + s u + d) + e(s) + n(s): the map m at the true position (offset d from the assumed one), a correlated map
error e (along-track covariance C(r), spectrum S(k) = int C(|x|) exp(-ikx) dx, mGal^2 m) and white noise n (density
N0 = sigma_w^2 V dt, mGal^2 m: the white budget per measurement times the track between measurements). The Fisher
information of d per unit of track length, for a record long against C's correlation length, is

    I(theta) = (1/2 pi) int G(k) G(k)^H / (N0 + S(k)) dk = < g_theta g_theta^T > / N0,

G the along-track spectrum of the gradient g = grad m, and g_theta the gradient of the map filtered along u by
H(k) = sqrt(N0 / (N0 + S(k . u))): a 2-D filter that depends on k . u only acts on every line parallel to u as the
1-D filter of the along-line wavenumber, so g_theta along any track of heading theta is exactly the whitened
gradient. The correlated error hides the long wavelengths (an offset looks like map error there) and leaves the
short ones, so a track that crosses short features (k along u) is informed, one along a contour is not: the heading
matters. The gradient is that of the Catmull-Rom interpolant (`interp.MapSampler`, as the fusion's Jacobian),
averaged over 4 points per cell and over a square moving window of `window_km`; within one correlation length of
the map's edge (where the filter would see the padding's mirror image) the window average uses the interior only. Heading-averaged, I is the
expected information of a track of random heading; the best and worst crossing headings are those of the largest
and smallest trace I(theta). Left out (the caller may add them): the INS error's own dynamics during the window,
the gravimeter bias (a constant, hidden by the map error at k = 0 anyway) and the Eotvos information on velocity.

Classical statistics (of the map as given, in the same window): standard deviation, roughness (RMS of the
node-to-node differences, mGal: resolution-dependent by definition), mean absolute gradient (mGal/km) and the
half-value distance of the local autocorrelation (km, NaN where it does not fall to 1/2 within the window).
Planar approximation at the grid's central latitude (metric steps as in `wiener`).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr
from scipy import ndimage

from rapins_grav.errors import InputError
from rapins_grav.gravity.interp import MapSampler
from rapins_grav.gravity.wiener import _metric_steps

HEADINGS_DEG = tuple(22.5 * np.arange(8))        # 0..157.5: theta and theta + 180 inform alike
DEFAULT_WINDOW_KM = 20.0                         # the field scale of the presets (half-value distance 20-30 km)
PER_KM = 1e3


def along_track_spectrum(cov, k_rad_m: np.ndarray) -> np.ndarray:
    """One-sided spectrum S(k) = 2 int_0^inf C(r) cos(k r) dr of a stationary process along a line.

    Trapezoid rule on a grid fine against 1 / max(k) and the covariance's length.

    Parameters
    ----------
    cov : callable
        Covariance `cov(r_m)`, mGal^2, at distances r in m.
    k_rad_m : ndarray
        Wavenumbers, rad/m.

    Returns
    -------
    ndarray
        S(k), mGal^2 m, shaped like `k_rad_m` (clipped at 0).
    """
    k = np.abs(np.asarray(k_rad_m, dtype=float))
    c0 = float(np.asarray(cov(np.array([0.0])))[0])
    if c0 <= 0.0:
        return np.zeros_like(k)
    r_end = 100.0
    while float(np.asarray(cov(np.array([r_end])))[0]) > 1e-9 * c0 and r_end < 1e8:
        r_end *= 1.5
    dr = min(r_end / 4000.0, 0.25 / max(float(k.max(initial=0.0)), 1e-12))
    r = np.arange(0.0, r_end + dr, dr)
    w = np.full(r.size, dr)
    w[0] = w[-1] = 0.5 * dr
    c = np.asarray(cov(r), dtype=float) * w
    out = np.empty(k.size)
    flat = k.ravel()
    for i in range(0, flat.size, 256):
        out[i:i + 256] = 2.0 * np.cos(np.outer(flat[i:i + 256], r)) @ c
    return np.maximum(out, 0.0).reshape(k.shape)


def _window_nodes(window_km: float, dy: float, dx: float) -> tuple[int, int]:
    return (max(1, int(round(window_km * 1e3 / dy)) | 1), max(1, int(round(window_km * 1e3 / dx)) | 1))


def _mean(a: np.ndarray, size) -> np.ndarray:
    return ndimage.uniform_filter(a, size=size, mode="nearest")


def _sampler_gradients(values: np.ndarray, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, ...]:
    """Mean over 4 points per node (offsets +-1/4 cell) of g_n^2, g_n g_e, g_e^2 of the Catmull-Rom interpolant,
    (mGal/m)^2."""
    da = xr.DataArray(values, dims=("lat", "lon"), coords={"lat": lat, "lon": lon})
    s = MapSampler.from_dataarray(da, name="information")
    dlat, dlon = lat[1] - lat[0], lon[1] - lon[0]
    acc = np.zeros((3,) + values.shape)
    cnt = np.zeros(values.shape)
    for a in (-0.25, 0.25):
        for b in (-0.25, 0.25):
            la, lo = np.meshgrid(np.radians(lat + a * dlat), np.radians(lon + b * dlon), indexing="ij")
            _, gn, ge, ok = s.sample(la, lo, outside="flag")
            gn, ge = np.where(ok, gn, 0.0), np.where(ok, ge, 0.0)
            acc[0] += gn * gn
            acc[1] += gn * ge
            acc[2] += ge * ge
            cnt += ok
    return tuple(acc / np.maximum(cnt, 1)[None])


def _edge_band(cov, ny, nx, dy, dx) -> np.ndarray:
    """True within one 1/e length of the correlated error from the grid's edge (at least 2 nodes, at most a quarter
    of the grid): there the whitening filter sees the mirror image of the map (the padding), whose symmetry hides
    the smoothed field's normal gradient and inflates the information (docs/planning.md)."""
    length = 0.0
    if cov is not None:
        c0 = float(np.asarray(cov(np.array([0.0])))[0])
        r = np.geomspace(10.0, 1e6, 400)
        c = np.asarray(cov(r), float)
        below = np.flatnonzero(c < c0 / math.e)
        length = float(r[below[0]]) if below.size and c0 > 0 else 0.0
    by = min(max(2, int(math.ceil(length / dy))), ny // 4)
    bx = min(max(2, int(math.ceil(length / dx))), nx // 4)
    band = np.zeros((ny, nx), dtype=bool)
    band[:by], band[-by:], band[:, :bx], band[:, -bx:] = True, True, True, True
    return band


def _masked_mean(a: np.ndarray, band: np.ndarray, size) -> np.ndarray:
    """Window mean of `a` over the nodes outside `band` (normalized convolution); nodes whose window holds none
    take the nearest defined value."""
    w = (~band).astype(float)
    num = _mean(np.where(band, 0.0, a), size)
    den = _mean(w, size)
    out = np.where(den > 1e-9, num / np.maximum(den, 1e-12), np.nan)
    bad = ~np.isfinite(out)
    if bad.any():
        idx = ndimage.distance_transform_edt(bad, return_distances=False, return_indices=True)
        out = out[tuple(idx)]
    return out


def information_map(nav_map: xr.DataArray, *, white_density_mgal2_m: float, along_track_cov=None,
                    window_km: float = DEFAULT_WINDOW_KM, headings_deg=HEADINGS_DEG) -> xr.Dataset:
    """Fisher information per km of track of the horizontal position, by heading, on a map's grid (module docstring).

    Parameters
    ----------
    nav_map, white_density_mgal2_m, along_track_cov, window_km, headings_deg
        The map the fusion reads (mGal on "lat", "lon" degrees); N0 of the white noise along the track (mGal^2 m);
        C(r_m) of the correlated map error, mGal^2 (None: none); the square window's side (km); headings (degrees).

    Returns
    -------
    xarray.Dataset
        info_nn/ne/ee (heading-averaged), info_heading_nn/ne/ee, trace, eigenvalues, best/worst headings; m^-2 per km.
    """
    if not (math.isfinite(white_density_mgal2_m) and white_density_mgal2_m > 0):
        raise InputError(f"the white noise density must be a positive number of mGal^2 m, got "
                         f"{white_density_mgal2_m!r}", key="white_density_mgal2_m")
    da = nav_map.transpose("lat", "lon")
    lat = np.asarray(da["lat"].values, float)
    lon = np.asarray(da["lon"].values, float)
    v = np.asarray(da.values, float)
    if v.shape[0] < 4 or v.shape[1] < 4:
        raise InputError(f"the map has {v.shape[0]} x {v.shape[1]} nodes; an information map needs at least 4 x 4",
                         key="map")
    dy, dx = _metric_steps(lat, lon)
    ny, nx = v.shape
    fin = np.isfinite(v)
    fill = np.where(fin, v, np.nanmean(v))
    mean = float(fill.mean())
    py, px = min(ny - 1, max(ny // 2, 8)), min(nx - 1, max(nx // 2, 8))
    big = np.pad(fill - mean, ((py, py), (px, px)), mode="reflect")
    F = np.fft.fft2(big)
    ky = 2 * np.pi * np.fft.fftfreq(big.shape[0], dy)
    kx = 2 * np.pi * np.fft.fftfreq(big.shape[1], dx)
    n0 = float(white_density_mgal2_m)
    k_tab = np.linspace(0.0, math.hypot(ky.max(), kx.max()) * 1.001, 2048)
    s_tab = along_track_spectrum(along_track_cov, k_tab) if along_track_cov is not None else np.zeros_like(k_tab)
    size = _window_nodes(window_km, dy, dx)
    heads = np.asarray(headings_deg, dtype=float)
    comp = np.empty((3, heads.size, ny, nx))
    band = _edge_band(along_track_cov, ny, nx, dy, dx)
    for i, th in enumerate(np.radians(heads)):
        ku = np.abs(ky[:, None] * math.cos(th) + kx[None, :] * math.sin(th))
        h = np.sqrt(n0 / (n0 + np.interp(ku, k_tab, s_tab)))
        filt = np.real(np.fft.ifft2(F * h))[py:py + ny, px:px + nx]
        for c, prod in enumerate(_sampler_gradients(filt, lat, lon)):
            comp[c, i] = _masked_mean(prod, band, size) / n0 * PER_KM
    comp[:, :, ~fin] = np.nan
    trace = comp[0] + comp[2]
    avg = comp.mean(axis=1)
    tr = avg[0] + avg[2]
    disc = np.sqrt(np.maximum(0.25 * (avg[0] - avg[2]) ** 2 + avg[1] ** 2, 0.0))
    safe = np.where(np.isfinite(trace), trace, -np.inf)
    best = np.argmax(safe, axis=0)
    worst = np.argmin(np.where(np.isfinite(trace), trace, np.inf), axis=0)
    unit = "m-2 km-1"
    coords = {"lat": ("lat", lat, {"units": "degrees_north"}), "lon": ("lon", lon, {"units": "degrees_east"}),
              "heading": ("heading", heads, {"units": "degrees", "long_name": "track heading, clockwise from north"})}
    dims = ("lat", "lon")
    ds = xr.Dataset(coords=coords)
    names = ("nn", "ne", "ee")
    for c, nm in enumerate(names):
        ds[f"info_{nm}"] = (dims, avg[c], {"units": unit, "long_name": f"position information {nm} per km of "
                                           f"track, averaged over headings"})
        ds[f"info_heading_{nm}"] = (("heading",) + dims, comp[c], {"units": unit, "long_name": f"position "
                                    f"information {nm} per km of track at each heading"})
    ds["info_trace"] = (dims, tr, {"units": unit, "long_name": "trace of the heading-averaged information"})
    ds["info_max"] = (dims, 0.5 * tr + disc, {"units": unit, "long_name": "largest eigenvalue (heading-averaged)"})
    ds["info_min"] = (dims, np.maximum(0.5 * tr - disc, 0.0), {"units": unit,
                                                                "long_name": "smallest eigenvalue (heading-averaged)"})
    ds["best_heading_deg"] = (dims, np.where(fin, heads[best], np.nan), {"units": "degrees", "long_name":
                              "crossing heading of the largest information trace (mod 180)"})
    ds["worst_heading_deg"] = (dims, np.where(fin, heads[worst], np.nan), {"units": "degrees", "long_name":
                               "crossing heading of the smallest information trace (mod 180)"})
    ds["info_trace_best"] = (dims, np.take_along_axis(trace, best[None], 0)[0], {"units": unit})
    ds["info_trace_worst"] = (dims, np.take_along_axis(trace, worst[None], 0)[0], {"units": unit})
    ds.attrs.update({"window_km": float(window_km), "white_density_mgal2_m": n0,
                     "information_units": "Fisher information of the horizontal position (m^-2) per km of track"})
    return ds


def suitability_statistics(dg: xr.DataArray, *, window_km: float = DEFAULT_WINDOW_KM) -> xr.Dataset:
    """The classical suitability statistics of an anomaly grid in a square moving window.

    Parameters
    ----------
    dg : xarray.DataArray
        Anomaly, mGal, on ("lat", "lon") degrees.
    window_km : float, optional
        Side of the window, km.

    Returns
    -------
    xarray.Dataset
        std_mgal, roughness_mgal (RMS of node-to-node differences), mean_abs_gradient_mgal_per_km and
        correlation_length_km (the half-value distance of the local autocorrelation; NaN where it does not fall to 1/2
        within the window), on the grid.
    """
    da = dg.transpose("lat", "lon")
    lat = np.asarray(da["lat"].values, float)
    lon = np.asarray(da["lon"].values, float)
    v = np.asarray(da.values, float)
    fin = np.isfinite(v)
    v = np.where(fin, v, np.nanmean(v))
    dy, dx = _metric_steps(lat, lon)
    size = _window_nodes(window_km, dy, dx)
    m1 = _mean(v, size)
    var = np.maximum(_mean(v * v, size) - m1 * m1, 0.0)
    d_n = np.diff(v, axis=0, append=v[-1:])
    d_e = np.diff(v, axis=1, append=v[:, -1:])
    d_n[-1] = d_n[-2]
    d_e[:, -1] = d_e[:, -2]
    rough = np.sqrt(_mean(0.5 * (d_n ** 2 + d_e ** 2), size))
    gn, ge = np.gradient(v, dy, dx)
    grad = _mean(np.hypot(gn, ge), size) * 1e3
    # local autocorrelation at lags along both axes, first crossing of 1/2
    max_lag_m = window_km * 1e3
    n_lag = max(1, int(max_lag_m / min(dy, dx)))
    lags_m = np.arange(1, n_lag + 1) * min(dy, dx)
    corr_len = np.full(v.shape, np.nan)
    rho_prev = np.ones(v.shape)
    lag_prev = 0.0
    done = np.zeros(v.shape, dtype=bool)
    pad_y, pad_x = int(math.ceil(max_lag_m / dy)) + 1, int(math.ceil(max_lag_m / dx)) + 1
    vp = np.pad(v, ((pad_y, pad_y), (pad_x, pad_x)), mode="reflect")
    for lag in lags_m:
        rho = np.zeros(v.shape)
        for axis, step in ((0, dy), (1, dx)):
            f = lag / step
            i0 = int(math.floor(f))
            t = f - i0
            sl = [slice(pad_y, pad_y + v.shape[0]), slice(pad_x, pad_x + v.shape[1])]
            a_sl, b_sl = list(sl), list(sl)
            off = (pad_y, pad_x)[axis]
            a_sl[axis] = slice(off + i0, off + i0 + v.shape[axis])
            b_sl[axis] = slice(off + i0 + 1, off + i0 + 1 + v.shape[axis])
            shifted = (1 - t) * vp[tuple(a_sl)] + t * vp[tuple(b_sl)]
            cov = _mean(v * shifted, size) - m1 * _mean(shifted, size)
            rho += 0.5 * cov / np.maximum(var, 1e-12)
        cross = (~done) & (rho <= 0.5)
        frac = (rho_prev - 0.5) / np.maximum(rho_prev - rho, 1e-12)
        corr_len[cross] = (lag_prev + frac * (lag - lag_prev))[cross] / 1e3
        done |= cross
        rho_prev, lag_prev = rho, lag
    for a in (var, rough, grad, corr_len):
        a[~fin] = np.nan
    dims = ("lat", "lon")
    coords = {"lat": ("lat", lat, {"units": "degrees_north"}), "lon": ("lon", lon, {"units": "degrees_east"})}
    return xr.Dataset({
        "std_mgal": (dims, np.sqrt(var), {"units": "mGal", "long_name": "standard deviation in the window"}),
        "roughness_mgal": (dims, rough, {"units": "mGal", "long_name": "RMS of node-to-node differences"}),
        "mean_abs_gradient_mgal_per_km": (dims, grad, {"units": "mGal km-1", "long_name": "mean |gradient|"}),
        "correlation_length_km": (dims, corr_len, {"units": "km", "long_name": "half-value distance of the local "
                                                   "autocorrelation (NaN: beyond the window)"}),
    }, coords=coords, attrs={"window_km": float(window_km)})


# ---------------------------------------------------------------------------------------------------------------
# reading an information map along a track


def information_along(info: xr.Dataset, lat_rad, lon_rad, heading_rad) -> np.ndarray:
    """The information per metre of track at points along a route.

    Bilinear in position, linear in heading between the stored headings (period 180 degrees).

    Parameters
    ----------
    info : xarray.Dataset
        An information map (`information_map`).
    lat_rad, lon_rad : array_like, shape (M,)
        Positions, rad.
    heading_rad : array_like, shape (M,)
        Track headings, rad from north.

    Returns
    -------
    ndarray, shape (M, 2, 2)
        Information matrix (north, east) per metre of track, m^-3.
    """
    lat = np.degrees(np.asarray(lat_rad, dtype=float)).ravel()
    lon = np.degrees(np.asarray(lon_rad, dtype=float)).ravel()
    hd = np.mod(np.degrees(np.broadcast_to(np.asarray(heading_rad, dtype=float), np.shape(lat_rad))).ravel(), 180.0)
    heads = np.asarray(info["heading"].values, float)
    step = 180.0 / heads.size
    u = hd / step
    i0 = np.floor(u).astype(int) % heads.size
    i1 = (i0 + 1) % heads.size
    t = u - np.floor(u)
    glat = np.asarray(info["lat"].values, float)
    glon = np.asarray(info["lon"].values, float)
    fy = np.clip((lat - glat[0]) / (glat[1] - glat[0]), 0, glat.size - 1.000001)
    fx = np.clip((lon - glon[0]) / (glon[1] - glon[0]), 0, glon.size - 1.000001)
    y0, x0 = np.floor(fy).astype(int), np.floor(fx).astype(int)
    ty, tx = fy - y0, fx - x0
    out = np.empty((lat.size, 2, 2))
    for c, (a, b) in enumerate(((0, 0), (0, 1), (1, 1))):
        f = np.nan_to_num(np.asarray(info[("info_heading_nn", "info_heading_ne", "info_heading_ee")[c]].values))

        def at(ih):
            return ((1 - ty) * (1 - tx) * f[ih, y0, x0] + (1 - ty) * tx * f[ih, y0, x0 + 1]
                    + ty * (1 - tx) * f[ih, y0 + 1, x0] + ty * tx * f[ih, y0 + 1, x0 + 1])

        val = ((1 - t) * at(i0) + t * at(i1)) / PER_KM
        out[:, a, b] = val
        out[:, b, a] = val
    return out
