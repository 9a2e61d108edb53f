"""Synthetic "true" gravity fields: the anomaly dg and the deflections of the vertical xi, eta at the sea surface.

The field lives on a local plane tangent at the area's central latitude lat0 (y north, x east, z up):
x = R_N(lat0) cos(lat0) (lon - lon_min), y = R_M(lat0) (lat - lat_min); the truth grid is regular in these metres,
so it is regular in degrees too (dlat = spacing / R_M, dlon = spacing / (R_N cos lat0)). Over a few degrees the
planar model's scale error (cos lat varies by ~1 %/deg at 30 deg) is far below the other approximations.

Everything is computed on a larger *periodic* padded grid and cropped, so that
  * a stationary random field has no wrap-around correlation inside the area, and
  * dg, xi and eta are derivatives of one disturbing potential T on the padded periodic domain (exact FFT
    derivatives, no edge artefacts inside the area).

Planar relations (z up, wavenumber k = |k|): dg = -dT/dz, so with upward continuation e^{-k z},
T_hat = dg_hat / k; geodetic deflections (Torge, Jekeli) xi = -(1/gamma) dT/dy, eta = -(1/gamma) dT/dx, i.e.
xi_hat = -(i k_y / gamma) T_hat, eta_hat = -(i k_x / gamma) T_hat, and the horizontal gravity components are
g_N = -gamma xi, g_E = -gamma eta (rapins_grav.ins.earth.gravity_vector_enu uses the same convention).
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
import scipy.fft as sfft
import xarray as xr

from rapins_grav.ins.earth import G_NEWTON, normal_gravity_ellipsoid, radii
from rapins_grav.gravity.area import HALF_VALUE_X_MARKOV2, MAX_TRUTH_POINTS, AreaSpec
from rapins_grav.gravity.area import truth_axes, truth_grid as _grid  # noqa: F401 (truth_axes re-exported)
from rapins_grav.units import ARCSEC, DEG, KM, MGAL

_WORKERS = 2


# ---------------------------------------------------------------------------------------------------------------
# grids


def _padded_shape(ny: int, nx: int, margin: int) -> tuple[int, int]:
    return sfft.next_fast_len(ny + 2 * margin, real=True), sfft.next_fast_len(nx + 2 * margin, real=True)


def _wavenumbers(shape, spacing_m):
    """|k|, k_y, k_x (rad/m) for an rfft2 of `shape`."""
    ky = 2 * np.pi * sfft.fftfreq(shape[0], spacing_m)[:, None]
    kx = 2 * np.pi * sfft.rfftfreq(shape[1], spacing_m)[None, :]
    return np.hypot(ky, kx), ky, kx


def _taper_1d(n: int, start: int, stop: int, keep_margin: int) -> np.ndarray:
    """Periodic window on 0..n-1: 1 on [start - keep_margin, stop + keep_margin), raised cosine to 0 mid-gap."""
    i = np.arange(n)
    lo, hi = start - keep_margin, stop + keep_margin
    gap = n - (hi - lo)
    if gap <= 2:
        return np.ones(n)
    d = np.where(i < lo, lo - i, np.where(i >= hi, i - hi + 1, 0))
    # distance on the circle into the gap from the nearer end of the kept interval
    d = np.minimum(d, np.where(d > 0, gap + 1 - d, 0))
    return 0.5 * (1.0 + np.cos(np.pi * np.clip(d / (0.5 * gap), 0.0, 1.0)))


# ---------------------------------------------------------------------------------------------------------------
# FFT kernels


def _shaped_noise(noise_hat: np.ndarray, k: np.ndarray, sigma: float, slope: float, rolloff_m: float,
                  shape, spacing_m: float) -> np.ndarray:
    """White noise (rfft2 of iid N(0,1)) shaped by sqrt(PSD) with PSD(k) ∝ (1 + (k L)^2)^(-slope/2).

    The discrete spectrum is normalized so that the expected variance on the padded periodic grid is sigma^2
    (the k = 0 term, the mean, is then removed). slope = 5 with L = r_half / 1.678 is the second-order Markov
    covariance sigma^2 (1 + r/L) e^{-r/L}, whose 2-D spectrum is 6 pi L^2 sigma^2 / (1 + k^2 L^2)^(5/2).
    """
    real = noise_hat.real.dtype                        # (float32 for a single-precision synthesis)
    psd = (1.0 + (k.astype(real, copy=False) * real.type(rolloff_m)) ** 2) ** real.type(-0.5 * slope)
    # variance of irfft2(noise_hat * sqrt(S)) = (1/N) sum over the *full* spectrum of S; rfft columns 1..n/2-1
    # stand for two full-spectrum columns each
    w = np.full(psd.shape[1], 2.0)
    w[0] = 1.0
    if shape[1] % 2 == 0:
        w[-1] = 1.0
    n = shape[0] * shape[1]
    var = float(np.sum(psd * w[None, :], dtype=float)) / n
    amp = np.sqrt(psd * real.type(sigma**2 / var))
    amp[0, 0] = 0.0
    return sfft.irfft2(noise_hat * amp, s=shape, workers=_WORKERS)


def _single_white(rng: np.random.Generator, shape, rows_per_block: int = 256) -> np.ndarray:
    """rng.standard_normal(shape) (the same double-precision draws, in order) stored in float32, a block of rows at
    a time (no double-precision array of the whole grid)."""
    out = np.empty(shape, dtype=np.float32)
    for i in range(0, shape[0], rows_per_block):
        out[i:i + rows_per_block] = rng.standard_normal((min(rows_per_block, shape[0] - i), shape[1]))
    return out


def _shaped_rows_single(noise_hat: np.ndarray, k2: np.ndarray, sigma: float, slope: float, rolloff_m: float,
                        shape, rows: slice) -> np.ndarray:
    """`_shaped_noise` in float32 (k2 = |k|^2, rad^2/m^2, float32) on the padded grid's `rows` only: the same
    normalization, the inverse transform's first axis over the whole spectrum and its second only for `rows`."""
    f32 = np.float32
    psd = k2 * f32(rolloff_m * rolloff_m)
    psd += f32(1.0)
    psd **= f32(-0.5 * slope)
    w = np.full(psd.shape[1], 2.0)
    w[0] = 1.0
    if shape[1] % 2 == 0:
        w[-1] = 1.0
    var = float(np.sum(psd * w[None, :], dtype=float)) / (shape[0] * shape[1])
    psd *= f32(sigma ** 2 / var)
    amp = np.sqrt(psd, out=psd)
    amp[0, 0] = 0.0
    half = sfft.ifft(noise_hat * amp, axis=0, workers=_WORKERS, overwrite_x=True)[rows]
    return sfft.irfft(half, n=shape[1], axis=1, workers=_WORKERS)


def _spectral_dg_rows_single(field: dict, spacing_m: float, shape, lon_pad: np.ndarray, mx: float, seed: int,
                             rows: slice) -> np.ndarray:
    """`_spectral_dg`'s field (m/s^2) in single precision (float32) on the padded grid's `rows` only, all its
    columns: the same white noise, its FFTs and shaping in float32; what a truth without deflections reads (its
    crop), at the memory traffic of single precision and of those rows."""
    rng = np.random.default_rng(seed)
    noise_hat = sfft.rfft2(_single_white(rng, shape), workers=_WORKERS)
    ky = (2 * np.pi * sfft.fftfreq(shape[0], spacing_m)).astype(np.float32)[:, None]
    kx = (2 * np.pi * sfft.rfftfreq(shape[1], spacing_m)).astype(np.float32)[None, :]
    k2 = ky * ky + kx * kx
    if "zones" not in field:
        slope, lr = _markov2_rolloff_m(field)
        dg = _shaped_rows_single(noise_hat, k2, field["sigma_mgal"], slope, lr, shape, rows)
    else:
        dg = np.zeros((len(range(*rows.indices(shape[0]))), shape[1]), dtype=np.float32)
        for z, w in zip(field["zones"], _zone_weights(lon_pad, field, mx)):
            slope, lr = _markov2_rolloff_m(z)
            dg += _shaped_rows_single(noise_hat, k2, z["sigma_mgal"], slope, lr, shape, rows) * w[None, :]
    dg *= np.float32(MGAL)
    return dg


def _deflections_from_hat(dg_hat: np.ndarray, shape, spacing_m: float):
    """dT/dy and dT/dx (m/s^2 * m / m = m/s^2) on the periodic grid from rfft2 of dg (m/s^2)."""
    k, ky, kx = _wavenumbers(shape, spacing_m)
    k = k.copy()
    k[0, 0] = 1.0
    t_hat = dg_hat / k           # T_hat = dg_hat / k  (planar, dg = -dT/dz with e^{-kz} decay upward)
    t_hat[0, 0] = 0.0
    ky = ky.copy()
    kx = kx.copy()
    if shape[0] % 2 == 0:
        ky[shape[0] // 2, 0] = 0.0   # Nyquist: derivative undefined, drop it
    if shape[1] % 2 == 0:
        kx[0, -1] = 0.0
    dtdy = sfft.irfft2(1j * ky * t_hat, s=shape, workers=_WORKERS)
    dtdx = sfft.irfft2(1j * kx * t_hat, s=shape, workers=_WORKERS)
    return dtdy, dtdx


def deflections_from_anomaly(dg_mgal: np.ndarray, spacing_m: float, lat_deg: float | np.ndarray,
                             pad_fraction: float = 0.5):
    """Deflections of the vertical from a gridded gravity anomaly at constant height, by planar FFT.

    The grid is mirror-padded by `pad_fraction` of its size on every side and the padding cosine-tapered to zero, so
    the periodic FFT sees no jump at the edges; values within a few spacings of the edge are still less reliable than
    the interior. Geodetic signs: xi = -(1/gamma) dT/dy, eta = -(1/gamma) dT/dx, T_hat = dg_hat / k.

    Parameters
    ----------
    dg_mgal : ndarray, shape (ny, nx)
        Anomaly, mGal; rows north and columns east, both ascending.
    spacing_m : float
        Grid spacing, m, equal in both directions.
    lat_deg : float or ndarray, shape (ny,)
        Latitude for the normal gravity gamma, degrees (one value, or one per row).
    pad_fraction : float, optional
        Mirror padding on every side, as a fraction of the grid's size.

    Returns
    -------
    xi, eta : ndarray, shape (ny, nx)
        North-south and east-west deflections, arcsec.
    """
    dg = np.asarray(dg_mgal, dtype=float) * MGAL
    ny, nx = dg.shape
    py, px = int(math.ceil(pad_fraction * ny)), int(math.ceil(pad_fraction * nx))
    dg = dg - dg.mean()
    padded = np.pad(dg, ((py, py), (px, px)), mode="symmetric")
    shape = _padded_shape(*padded.shape, 0)
    padded = np.pad(padded, ((0, shape[0] - padded.shape[0]), (0, shape[1] - padded.shape[1])))
    win = _taper_1d(shape[0], py, py + ny, 0)[:, None] * _taper_1d(shape[1], px, px + nx, 0)[None, :]
    dtdy, dtdx = _deflections_from_hat(sfft.rfft2(padded * win, workers=_WORKERS), shape, spacing_m)
    gamma = normal_gravity_ellipsoid(np.asarray(lat_deg, dtype=float) * DEG)
    gamma = gamma[:, None] if np.ndim(gamma) == 1 else gamma
    xi = -dtdy[py:py + ny, px:px + nx] / gamma / ARCSEC
    eta = -dtdx[py:py + ny, px:px + nx] / gamma / ARCSEC
    return xi, eta


def parker_gravity_hat(h_m: np.ndarray, spacing_m: float, depth_m: float, density_contrast: float,
                       terms: int) -> np.ndarray:
    """2-D real FFT of the sea-surface anomaly of a topography, by Parker's (1973) series.

    F[dg] = 2 pi G drho e^(-k z0) sum_{n=1}^{terms} k^(n-1) / n! F[h^n], with the observation plane z0 = `depth_m` above
    the mean interface; the grid is treated as periodic (zero-pad or taper h beforehand).

    Parameters
    ----------
    h_m : ndarray, shape (ny, nx)
        Topography relative to the mean depth, m, positive up.
    spacing_m : float
        Grid spacing, m.
    depth_m : float
        Mean depth of the interface below the observation plane, m.
    density_contrast : float
        Density contrast across the interface, kg/m^3.
    terms : int
        Terms of the series.

    Returns
    -------
    ndarray, complex
        `numpy.fft.rfft2` layout of the anomaly, m/s^2.
    """
    shape = h_m.shape
    k, _, _ = _wavenumbers(shape, spacing_m)
    total = np.zeros((shape[0], shape[1] // 2 + 1), dtype=complex)
    hn = np.ones_like(h_m)
    kn = np.ones_like(k)
    fact = 1.0
    for n in range(1, terms + 1):
        hn = hn * h_m
        fact *= n
        total += kn / fact * sfft.rfft2(hn, workers=_WORKERS)
        kn = kn * k
    return 2.0 * np.pi * G_NEWTON * density_contrast * np.exp(-k * depth_m) * total


# ---------------------------------------------------------------------------------------------------------------
# field kinds


def _markov2_rolloff_m(params: dict) -> tuple[float, float]:
    """(slope, rolloff length in m) of a spectral parameter set."""
    if params["model"] == "markov2":
        return 5.0, params["correlation_length_km"] * KM / HALF_VALUE_X_MARKOV2
    return params["spectral_slope"], params["rolloff_length_km"] * KM


def _zone_weights(lon_pad: np.ndarray, field: dict, mx: float) -> list[np.ndarray]:
    """Raised-cosine partition of unity over longitude for the zones (one weight row per zone)."""
    zones = field["zones"]
    half = 0.5 * field["transition_km"] * KM / mx / DEG     # half transition width, degrees of longitude
    steps = []
    for z in zones[:-1]:
        s = np.clip((lon_pad - (z["lon_max_deg"] - half)) / (2 * half), 0.0, 1.0)
        steps.append(0.5 * (1.0 - np.cos(np.pi * s)))       # 0 west of the boundary, 1 east of it
    # explicit: w_0 = 1 - s_0, w_i = s_{i-1} - s_i, w_last = s_last
    weights = [1.0 - steps[0]] + [steps[i - 1] - steps[i] for i in range(1, len(steps))] + [steps[-1]]
    return weights


def _spectral_dg(field: dict, spacing_m: float, shape, lon_pad: np.ndarray, mx: float, seed: int, log):
    """Spectral field (m/s^2) on the padded grid; also whether it is exactly periodic there (single precision, the
    crop's rows only: `_spectral_dg_rows_single`)."""
    rng = np.random.default_rng(seed)
    white = rng.standard_normal(shape)
    noise_hat = sfft.rfft2(white, workers=_WORKERS)
    del white
    k, _, _ = _wavenumbers(shape, spacing_m)
    log("white noise")
    if "zones" not in field:
        slope, lr = _markov2_rolloff_m(field)
        return _shaped_noise(noise_hat, k, field["sigma_mgal"], slope, lr, shape, spacing_m) * MGAL, True
    weights = _zone_weights(lon_pad, field, mx)
    dg = np.zeros(shape, dtype=noise_hat.real.dtype)
    for z, w in zip(field["zones"], weights):
        slope, lr = _markov2_rolloff_m(z)
        dg += _shaped_noise(noise_hat, k, z["sigma_mgal"], slope, lr, shape, spacing_m) * w[None, :]
        log(f"zone sigma={z['sigma_mgal']:g} mGal")
    return dg * MGAL, False


def resolve_seamounts(area: AreaSpec, seed: int | None = None) -> list[dict]:
    """The seamounts of a geological area: the listed ones plus the chain drawn from the seed, deterministic.

    Parameters
    ----------
    area : AreaSpec
        A geological area.
    seed : int, optional
        Seed of the chain (default the area's).

    Returns
    -------
    list of dict
        Each: lat_deg, lon_deg (degrees), height_m (m), radius_km (km), shape.
    """
    f = area.field
    out = [dict(s) for s in f.get("seamounts", [])]
    if "chain" in f:
        c = f["chain"]
        ss = np.random.SeedSequence(area.seed if seed is None else seed).spawn(2)[1]
        rng = np.random.default_rng(ss)
        n = c["count"]
        frac = (np.arange(n) + 0.5) / n
        lat = c["from_lat_deg"] + frac * (c["to_lat_deg"] - c["from_lat_deg"])
        lon = c["from_lon_deg"] + frac * (c["to_lon_deg"] - c["from_lon_deg"])
        h = rng.uniform(c["height_min_m"], c["height_max_m"], n)
        r = rng.uniform(c["radius_min_km"], c["radius_max_km"], n)
        lat0 = 0.5 * (area.lat_min_deg + area.lat_max_deg) * DEG
        r_m, r_n = radii(lat0)
        jit = rng.normal(0.0, 1.0, (2, n)) * c["jitter_km"] * KM
        lat = lat + jit[0] / float(r_m) / DEG
        lon = lon + jit[1] / float(r_n * math.cos(lat0)) / DEG
        for i in range(n):
            out.append({"lat_deg": float(lat[i]), "lon_deg": float(lon[i]), "height_m": float(h[i]),
                        "radius_km": float(r[i]), "shape": c["shape"]})
    return out


def _edifice(h: np.ndarray, yc: np.ndarray, xc: np.ndarray, y0: float, x0: float, height: float, radius: float,
             shape: str) -> None:
    """Add one seamount (in place) on a window around it; yc, xc: padded grid coordinates (m, 1-D)."""
    reach = (3.5 if shape == "gaussian" else 1.0) * radius
    iy = slice(max(0, int(np.searchsorted(yc, y0 - reach))), int(np.searchsorted(yc, y0 + reach)) + 1)
    ix = slice(max(0, int(np.searchsorted(xc, x0 - reach))), int(np.searchsorted(xc, x0 + reach)) + 1)
    r = np.hypot(yc[iy, None] - y0, xc[None, ix] - x0) / radius
    h[iy, ix] += height * (np.exp(-r * r) if shape == "gaussian" else np.maximum(0.0, 1.0 - r))


def seafloor_topography(area: AreaSpec, spacing_m: float, shape, y_pad: np.ndarray, x_pad: np.ndarray,
                        seed: int) -> np.ndarray:
    """Sea-floor height above the mean depth on the padded planar grid of a geological area.

    Fractal roughness plus the area's seamounts and ridge (its `[field]` table).

    Parameters
    ----------
    area : AreaSpec
        A geological area.
    spacing_m : float
        Grid spacing, m.
    shape : tuple of int
        Shape (ny, nx) of the padded grid.
    y_pad, x_pad : ndarray
        Planar north and east coordinates of the padded grid's rows and columns, m.
    seed : int
        Seed of the roughness and of the seamounts' placement.

    Returns
    -------
    ndarray, shape `shape`
        Height, m, positive up.
    """
    f = area.field
    lat0 = 0.5 * (area.lat_min_deg + area.lat_max_deg) * DEG
    r_m, r_n = radii(lat0)
    my, mx = float(r_m), float(r_n * math.cos(lat0))
    h = np.zeros(shape)
    if f["roughness_rms_m"] > 0:
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
        k, _, _ = _wavenumbers(shape, spacing_m)
        noise_hat = sfft.rfft2(rng.standard_normal(shape), workers=_WORKERS)
        h += _shaped_noise(noise_hat, k, f["roughness_rms_m"], f["roughness_slope"],
                           f["roughness_rolloff_km"] * KM, shape, spacing_m)
    for s in resolve_seamounts(area, seed):
        y0 = (s["lat_deg"] - area.lat_min_deg) * DEG * my
        x0 = (s["lon_deg"] - area.lon_min_deg) * DEG * mx
        _edifice(h, y_pad, x_pad, y0, x0, s["height_m"], s["radius_km"] * KM, s["shape"])
    if "ridge" in f:
        r = f["ridge"]
        ya, xa = (r["from_lat_deg"] - area.lat_min_deg) * DEG * my, (r["from_lon_deg"] - area.lon_min_deg) * DEG * mx
        yb, xb = (r["to_lat_deg"] - area.lat_min_deg) * DEG * my, (r["to_lon_deg"] - area.lon_min_deg) * DEG * mx
        dy, dx = yb - ya, xb - xa
        seg2 = max(dy * dy + dx * dx, 1e-9)
        py, px = y_pad[:, None] - ya, x_pad[None, :] - xa
        t = np.clip((py * dy + px * dx) / seg2, 0.0, 1.0)
        d = np.hypot(py - t * dy, px - t * dx) / (r["width_km"] * KM)
        h += r["height_m"] * np.exp(-d * d)
    return h


# ---------------------------------------------------------------------------------------------------------------


def _margin_points(field: dict, spacing_m: float) -> int:
    """Padding on each side (grid points): several correlation lengths / depths, at least 30 km."""
    if field["kind"] == "spectral":
        sets = field.get("zones", [field])
        scale = max(_markov2_rolloff_m(z)[1] for z in sets)
        m = max(8.0 * scale, 30 * KM)
    else:
        radius = max([s["radius_km"] for s in field.get("seamounts", [])] + [0.0]) * KM
        if "chain" in field:
            radius = max(radius, field["chain"]["radius_max_km"] * KM)
        m = max(4.0 * field["mean_depth_m"], 4.0 * radius, 4.0 * field["roughness_rolloff_km"] * KM, 30 * KM)
    return int(math.ceil(m / spacing_m))


def _truth_dataset(area: AreaSpec, variables: dict, lat, lon, lat0: float, spacing: float, seed: int) -> xr.Dataset:
    """The truth's Dataset: `variables` on (lat, lon) degrees, with the attributes `synthesize_truth` documents."""
    field = area.field
    attrs = {"area": area.name, "area_source": area.source, "field_kind": field["kind"], "seed": seed,
             "spacing_m": spacing, "lat0_deg": lat0 / DEG,
             "projection": "local plane at lat0: x = R_N cos(lat0) (lon - lon_min), y = R_M (lat - lat_min)",
             "height": "sea surface (0 m)",
             "deflection_convention": "geodetic: xi = -(1/gamma) dT/dy, eta = -(1/gamma) dT/dx; "
                                      "g_N = -gamma xi, g_E = -gamma eta",
             "field_json": json.dumps(field, sort_keys=True)}
    for key, val in field.items():
        if isinstance(val, (int, float, str)) and not isinstance(val, bool):
            attrs[f"field_{key}"] = val
    return xr.Dataset(variables, coords={"lat": ("lat", lat, {"units": "degrees_north"}),
                                         "lon": ("lon", lon, {"units": "degrees_east"})}, attrs=attrs)


def synthesize_truth(area: AreaSpec, *, spacing_m: float | None = None, seed: int | None = None,
                     progress: bool = False, deflections: bool = True, single: bool = False) -> xr.Dataset:
    """The true field of `area` on its regular lat/lon grid at the sea surface.

    Returns an xarray Dataset with 1-D ascending coords "lat", "lon" (degrees) and variables (dims ("lat", "lon")):
    dg (gravity anomaly, mGal), xi (north-south deflection, arcsec), eta (east-west deflection, arcsec), with the
    geodetic signs of the module docstring. Deterministic from `seed` (default: the area's seed). Global attributes
    record the area, field kind, seed, spacing and the field parameters (`field_json` holds the whole table).
    `spacing_m` defaults to area.truth_spacing_m. The crop mean of dg is removed (a constant has no deflection).
    `deflections=False` leaves xi and eta out (and their FFTs: a bound reads the map made from dg only); dg is the
    same array either way. `single=True` (with `deflections=False`, spectral fields) runs the FFTs and the shaping of
    the same white noise in single precision: the same realization to single-precision rounding (float64 out), at
    half the memory traffic; what a bound reads (`gravity.environment.build_environment(map_only=True)`).
    """
    t_start = time.perf_counter()

    def log(msg: str) -> None:
        if progress:
            print(f"[truth {area.name}] {time.perf_counter() - t_start:6.2f} s  {msg}", file=sys.stderr, flush=True)

    spacing = float(area.truth_spacing_m if spacing_m is None else spacing_m)
    if not spacing > 0:
        raise ValueError(f"spacing_m must be positive, got {spacing_m!r}")
    seed = int(area.seed if seed is None else seed)
    field = area.field
    lat, lon, lat0, my, mx = _grid(area, spacing)
    ny, nx = lat.size, lon.size
    margin = _margin_points(field, spacing)
    shape = _padded_shape(ny, nx, margin)
    if shape[0] * shape[1] > 2 * MAX_TRUTH_POINTS:
        raise ValueError(f"the padded truth grid would have {shape[0] * shape[1]:.3g} points at {spacing:g} m; "
                         "use a coarser spacing_m")
    # place the crop at offset (margin, margin); padded planar coordinates relative to (lat_min, lon_min)
    y_pad = (np.arange(shape[0]) - margin) * spacing
    x_pad = (np.arange(shape[1]) - margin) * spacing
    lon_pad = area.lon_min_deg + x_pad / mx / DEG
    crop = (slice(margin, margin + ny), slice(margin, margin + nx))
    log(f"grid {ny} x {nx} (padded {shape[0]} x {shape[1]}) at {spacing:g} m")

    if field["kind"] == "spectral" and single and not deflections:   # the crop alone (the taper leaves it as it is)
        dg = _spectral_dg_rows_single(field, spacing, shape, lon_pad, mx, seed, crop[0])[:, crop[1]]
        dg -= dg.mean()
        crop = (slice(None), slice(None))
        log("white noise, shaped (single precision, the crop's rows)")
    elif field["kind"] == "spectral":
        dg, periodic = _spectral_dg(field, spacing, shape, lon_pad, mx, seed, log)
        dg -= dg[crop].mean()
        if not periodic:
            # zone weights are not periodic: taper the padding to zero so the FFT sees a smooth periodic field
            keep = margin // 2
            dg *= _taper_1d(shape[0], margin, margin + ny, keep)[:, None]
            dg *= _taper_1d(shape[1], margin, margin + nx, keep)[None, :]
        dg_hat = sfft.rfft2(dg, workers=_WORKERS) if deflections else None
    else:
        h = seafloor_topography(area, spacing, shape, y_pad, x_pad, seed)
        keep = margin // 2
        h *= _taper_1d(shape[0], margin, margin + ny, keep)[:, None]
        h *= _taper_1d(shape[1], margin, margin + nx, keep)[None, :]
        log(f"sea floor: height {h[crop].min():.0f}..{h[crop].max():.0f} m about {field['mean_depth_m']:g} m depth")
        drho = field["crust_density_kg_m3"] - field["water_density_kg_m3"]
        dg_hat = parker_gravity_hat(h, spacing, field["mean_depth_m"], drho, field["parker_terms"])
        dg = sfft.irfft2(dg_hat, s=shape, workers=_WORKERS)
        log(f"Parker, {field['parker_terms']} terms")
    dg_c = dg[crop].astype(float) - dg[crop].mean(dtype=float)
    variables = {"dg": (("lat", "lon"), dg_c / MGAL, {"units": "mGal",
                                                      "long_name": "gravity anomaly at the sea surface"})}
    if deflections:
        dtdy, dtdx = _deflections_from_hat(dg_hat, shape, spacing)
        log("deflections")
        gamma = normal_gravity_ellipsoid(lat * DEG)[:, None]
        variables["xi"] = (("lat", "lon"), -dtdy[crop] / gamma / ARCSEC,
                           {"units": "arcsec", "long_name": "north-south deflection of the vertical"})
        variables["eta"] = (("lat", "lon"), -dtdx[crop] / gamma / ARCSEC,
                            {"units": "arcsec", "long_name": "east-west deflection of the vertical"})

    ds = _truth_dataset(area, variables, lat, lon, lat0, spacing, seed)
    log("done")
    return ds
