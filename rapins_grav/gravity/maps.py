"""Map products: what a navigator carries, made from the truth field, and their NetCDF I/O.

A map is never the truth. `make_map` makes a product the way altimetry/ship grids are: the truth anomaly is
low-passed to the map's resolution, sampled on the map's nodes, and a spatially correlated map error is added.

Resolution. `resolution_arcmin` is the node spacing Δ of the product, the same in latitude and longitude
(arcminutes; 1' of latitude ≈ 1.852 km). The anti-alias filter is a Gaussian low-pass whose half-power wavelength
is 2Δ (the Nyquist wavelength of the product): transfer function H(k) = exp(-k² σ² / 2) with |H|² = 1/2 at
k = 2π / (2Δ), i.e. σ = sqrt(ln 2) Δ / π ≈ 0.265 Δ. A block average over a Δ cell has a standard deviation
Δ / sqrt(12) ≈ 0.289 Δ, so this is the smooth, ringing-free equivalent of the cell averaging that altimetry-derived
grids have. The filter is applied in geographic coordinates (σ in arcminutes on both axes), because Δ is.

The filter is a spatial convolution truncated at 4σ, and the product covers the truth area minus a margin of that
radius plus the 2-node bicubic stencil, so no node of the product depends on padded or extrapolated values.

Map error. A stationary Gaussian random field with standard deviation `map_error_mgal` and Gaussian correlation
C(r) = σ² exp(-(r / L)²), L = `map_error_corr_km` (the correlation falls to 1/e at r = L); made by convolving white
noise from `numpy.random.default_rng(seed)` with a Gaussian kernel of standard deviation L/2 (metric, at the map's
centre latitude) on a grid padded by the kernel radius, normalized with the discrete kernel's energy so the node
standard deviation is exactly σ in expectation.

Error budget attributes (mGal), estimated at up to 20 000 random truth nodes inside the product:
- interp_error_mgal: RMS of (bicubic interpolant of the error-free map - low-passed truth): the error of reading a
  value between the map's nodes, which the fusion adds to its noise budget;
- omission_error_mgal: RMS of (truth - low-passed truth): the signal finer than the map's resolution, which a
  gravimeter sees (less its own filtering) and the map cannot represent.
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError

MIN_RESOLUTION_ARCMIN = 0.1
MAX_RESOLUTION_ARCMIN = 10.0
FILTER_TRUNCATE = 4.0                                # Gaussian kernel cut at 4 sigma
SIGMA_PER_SPACING = math.sqrt(math.log(2.0)) / math.pi   # sigma / Δ for a half-power wavelength of 2Δ
_CHECK_POINTS = 20_000


def lowpass_sigma_arcmin(resolution_arcmin: float) -> float:
    """Standard deviation of the Gaussian anti-alias kernel of a map product.

    Parameters
    ----------
    resolution_arcmin : float
        Node spacing of the product, arcmin; the kernel's half-power wavelength is twice the spacing.

    Returns
    -------
    float
        Kernel standard deviation, arcmin.
    """
    return SIGMA_PER_SPACING * float(resolution_arcmin)


def _regular_axis(c: np.ndarray, name: str, where: str) -> float:
    d = np.diff(c)
    if c.size < 4 or np.any(d <= 0):
        raise InputError(f"truth coordinate '{name}' must be ascending with at least 4 nodes", file=where)
    step = (c[-1] - c[0]) / (c.size - 1)
    if np.max(np.abs(d - step)) > 1e-6 * step + 1e-12:
        raise InputError(f"truth coordinate '{name}' is not regularly spaced", file=where)
    return float(step)


def lowpass(truth_dg: xr.DataArray, resolution_arcmin: float) -> xr.DataArray:
    """The truth anomaly convolved with a map product's Gaussian anti-alias kernel, on the truth's grid.

    Values within `lowpass_margin_deg` of the border are not trustworthy.

    Parameters
    ----------
    truth_dg : xarray.DataArray
        Truth anomaly, mGal, on ("lat", "lon") degrees.
    resolution_arcmin : float
        Node spacing of the product, arcmin.

    Returns
    -------
    xarray.DataArray
        The low-passed anomaly, mGal, on the same grid.
    """
    from scipy import ndimage

    dlat = _regular_axis(np.asarray(truth_dg["lat"].values, float), "lat", "truth")
    dlon = _regular_axis(np.asarray(truth_dg["lon"].values, float), "lon", "truth")
    s_deg = lowpass_sigma_arcmin(resolution_arcmin) / 60.0
    out = ndimage.gaussian_filter(np.asarray(truth_dg.transpose("lat", "lon").values, float),
                                  sigma=(s_deg / dlat, s_deg / dlon), mode="nearest", truncate=FILTER_TRUNCATE)
    return truth_dg.transpose("lat", "lon").copy(data=out)


def lowpass_margin_deg(truth: xr.Dataset, resolution_arcmin: float) -> tuple[float, float]:
    """Margin a map product keeps from the truth's border: the low-pass kernel's radius plus the bicubic stencil.

    Parameters
    ----------
    truth : xarray.Dataset
        The truth field (coordinates "lat", "lon" in degrees).
    resolution_arcmin : float
        Node spacing of the product, arcmin.

    Returns
    -------
    lat_margin, lon_margin : float
        Margins, degrees.
    """
    return _margin_deg(np.asarray(truth["lat"].values, float), np.asarray(truth["lon"].values, float),
                       resolution_arcmin)


def _margin_deg(tlat: np.ndarray, tlon: np.ndarray, resolution_arcmin: float) -> tuple[float, float]:
    dlat = float(tlat[1] - tlat[0])
    dlon = float(tlon[1] - tlon[0])
    s_deg = lowpass_sigma_arcmin(resolution_arcmin) / 60.0
    # gaussian_filter's kernel radius in nodes is int(truncate * sigma + 0.5)
    r_lat = int(FILTER_TRUNCATE * s_deg / dlat + 0.5)
    r_lon = int(FILTER_TRUNCATE * s_deg / dlon + 0.5)
    return (r_lat + 2) * dlat, (r_lon + 2) * dlon


def product_axes(tlat: np.ndarray, tlon: np.ndarray, resolution_arcmin: float) -> tuple[np.ndarray, np.ndarray]:
    """Node axes of a product made from a truth grid: integer multiples of the spacing inside the truth area minus the
    filter margin. Needs only the truth's axes (the coverage check before a run uses it without synthesizing the truth).

    Parameters
    ----------
    tlat, tlon : ndarray
        The truth's regular, ascending latitude and longitude axes, degrees.
    resolution_arcmin : float
        Node spacing of the product, arcmin.

    Returns
    -------
    lat, lon : ndarray
        The product's node axes, degrees.
    """
    m_lat, m_lon = _margin_deg(tlat, tlon, resolution_arcmin)
    step = float(resolution_arcmin) / 60.0
    k_lat = np.arange(math.ceil((tlat[0] + m_lat) / step - 1e-9), math.floor((tlat[-1] - m_lat) / step + 1e-9) + 1)
    k_lon = np.arange(math.ceil((tlon[0] + m_lon) / step - 1e-9), math.floor((tlon[-1] - m_lon) / step + 1e-9) + 1)
    return k_lat * step, k_lon * step


def correlated_error(lat_deg: np.ndarray, lon_deg: np.ndarray, sigma_mgal: float, corr_km: float,
                     rng: np.random.Generator) -> np.ndarray:
    """A Gaussian random field on a (lat, lon) node grid with covariance sigma^2 exp(-(r / L)^2): the map error.

    Parameters
    ----------
    lat_deg, lon_deg : ndarray
        Node latitudes and longitudes, degrees, regular and ascending.
    sigma_mgal : float
        1-sigma of the field, mGal.
    corr_km : float
        Correlation length L (1/e distance), km.
    rng : numpy.random.Generator
        The run's map-error stream.

    Returns
    -------
    ndarray, shape (lat_deg.size, lon_deg.size)
        The field, mGal.
    """
    from scipy import ndimage

    ny, nx = lat_deg.size, lon_deg.size
    if sigma_mgal == 0.0:
        return np.zeros((ny, nx))
    lat0 = math.radians(0.5 * (lat_deg[0] + lat_deg[-1]))
    r_m, r_n = radii(lat0)
    dy = math.radians(lat_deg[1] - lat_deg[0]) * r_m
    dx = math.radians(lon_deg[1] - lon_deg[0]) * r_n * math.cos(lat0)
    s_m = 0.5 * corr_km * 1e3          # white noise * Gaussian(s) has covariance exp(-r² / (4 s²)) = exp(-(r/L)²)
    sig = (s_m / dy, s_m / dx)
    py = int(FILTER_TRUNCATE * sig[0] + 0.5) + 1
    px = int(FILTER_TRUNCATE * sig[1] + 0.5) + 1
    noise = rng.standard_normal((ny + 2 * py, nx + 2 * px))
    field = ndimage.gaussian_filter(noise, sigma=sig, mode="constant", truncate=FILTER_TRUNCATE)[py:-py, px:-px]
    delta = np.zeros((2 * py + 1, 2 * px + 1))
    delta[py, px] = 1.0
    kernel = ndimage.gaussian_filter(delta, sigma=sig, mode="constant", truncate=FILTER_TRUNCATE)
    return field * (sigma_mgal / math.sqrt(float(np.sum(kernel**2))))


def _provenance(truth: xr.Dataset) -> dict:
    a = truth.attrs

    def first(*keys, default="unknown"):
        for k in keys:
            if k in a:
                return a[k]
        return default

    return {"provenance_area": str(first("area", "area_name", "name")),
            "provenance_field_kind": str(first("field_kind", "kind", "field")),
            "provenance_field_seed": first("field_seed", "seed", default=-1)}


def make_map(truth: xr.Dataset, *, resolution_arcmin: float, map_error_mgal: float = 0.0,
             map_error_corr_km: float = 10.0, seed: int = 0) -> xr.Dataset:
    """Map product of node spacing `resolution_arcmin` (0.1'..10') made from `truth` (var `dg` [mGal] on regular,
    ascending "lat"/"lon" degrees), with a correlated map error (sigma `map_error_mgal`, correlation length
    `map_error_corr_km`, from `default_rng(seed)`). See the module docstring for the filter and the error model.

    Returns an xr.Dataset: var `dg` [mGal] on ("lat", "lon") degrees, nodes at integer multiples of the spacing,
    covering the truth area minus the filter margin; attrs resolution_arcmin, map_error_mgal, map_error_corr_km,
    map_seed, interp_error_mgal, omission_error_mgal, provenance_* and a one-line `provenance`.
    """
    import xarray as xr
    from rapins_grav.gravity.interp import MapSampler

    where = "truth"
    if "dg" not in truth:
        raise InputError("truth dataset has no variable 'dg'", file=where)
    res = float(resolution_arcmin)
    if not (MIN_RESOLUTION_ARCMIN - 1e-12 <= res <= MAX_RESOLUTION_ARCMIN + 1e-12):
        raise InputError(f"expected a map resolution in {MIN_RESOLUTION_ARCMIN}..{MAX_RESOLUTION_ARCMIN} arcmin, "
                         f"got {res:g}", key="resolution_arcmin")
    if not (map_error_mgal >= 0.0 and math.isfinite(map_error_mgal)):
        raise InputError(f"expected a map error >= 0 mGal, got {map_error_mgal:g}", key="map_error_mgal")
    if not (map_error_corr_km > 0.0 and math.isfinite(map_error_corr_km)):
        raise InputError(f"expected a correlation length > 0 km, got {map_error_corr_km:g}",
                         key="map_error_corr_km")
    dg = truth["dg"].transpose("lat", "lon")
    tlat = np.asarray(dg["lat"].values, float)
    tlon = np.asarray(dg["lon"].values, float)
    _regular_axis(tlat, "lat", where)
    _regular_axis(tlon, "lon", where)

    smooth = lowpass(dg, res)
    lat, lon = product_axes(tlat, tlon, res)
    if lat.size < 4 or lon.size < 4:
        raise InputError(f"the truth area ({tlat[-1] - tlat[0]:.3f} x {tlon[-1] - tlon[0]:.3f} deg) is too small "
                         f"for a {res:g}' map: fewer than 4 x 4 nodes inside the filter margin",
                         key="resolution_arcmin")
    smooth_s = MapSampler.from_dataarray(smooth, name="low-passed truth")
    LAT, LON = np.meshgrid(np.radians(lat), np.radians(lon), indexing="ij")
    clean = smooth_s.sample(LAT, LON)[0]

    rng = np.random.default_rng(seed)
    err = correlated_error(lat, lon, float(map_error_mgal), float(map_error_corr_km), rng)

    # Error budget at random truth nodes strictly inside the product (off the map's nodes in general).
    i_in = np.nonzero((tlat >= lat[0]) & (tlat <= lat[-1]))[0]
    j_in = np.nonzero((tlon >= lon[0]) & (tlon <= lon[-1]))[0]
    n_chk = min(_CHECK_POINTS, i_in.size * j_in.size)
    chk = np.random.default_rng([seed, 1])
    ii = chk.choice(i_in, n_chk)
    jj = chk.choice(j_in, n_chk)
    clean_da = xr.DataArray(clean, dims=("lat", "lon"), coords={"lat": lat, "lon": lon})
    at_chk = MapSampler.from_dataarray(clean_da, name="map").sample(np.radians(tlat[ii]), np.radians(tlon[jj]))[0]
    sm = smooth.values[ii, jj]
    interp_err = float(np.sqrt(np.mean((at_chk - sm) ** 2)))
    omission = float(np.sqrt(np.mean((dg.values[ii, jj] - sm) ** 2)))

    prov = _provenance(truth)
    filt = (f"Gaussian low-pass, half-power wavelength 2 x {res:g}' (sigma {lowpass_sigma_arcmin(res):.4g}'), "
            f"truncated at {FILTER_TRUNCATE:g} sigma, then bicubic sampling at the nodes")
    attrs = {
        "title": f"gravity anomaly map product, {res:g} arcmin",
        "resolution_arcmin": res,
        "map_error_mgal": float(map_error_mgal),
        "map_error_corr_km": float(map_error_corr_km),
        "map_seed": int(seed),
        "interp_error_mgal": interp_err,
        "omission_error_mgal": omission,
        **prov,
        "provenance_filter": filt,
        "provenance": (f"area={prov['provenance_area']}; field={prov['provenance_field_kind']}; "
                       f"field_seed={prov['provenance_field_seed']}; filter={filt}; map_error={map_error_mgal:g} "
                       f"mGal, corr {map_error_corr_km:g} km, map_seed={seed}"),
    }
    return xr.Dataset(
        {"dg": (("lat", "lon"), clean + err, {"units": "mGal", "long_name": "gravity anomaly (map product)"})},
        coords={"lat": ("lat", lat, {"units": "degrees_north", "standard_name": "latitude"}),
                "lon": ("lon", lon, {"units": "degrees_east", "standard_name": "longitude"})},
        attrs=attrs)


def write_map(ds: xr.Dataset, path) -> None:
    """Write a map product (or a truth Dataset) to NetCDF atomically (a temporary file in the same folder, renamed).

    Parameters
    ----------
    ds : xarray.Dataset
        The map or truth.
    path : str or pathlib.Path
        Output file.
    """
    write_maps([(ds, path)])


def write_maps(pairs) -> None:
    """Write several Datasets like `write_map`, all or none (`atomic.atomic_write_all`).

    Parameters
    ----------
    pairs : iterable of (xarray.Dataset, path)
        Each Dataset and its output file.
    """
    from rapins_grav.atomic import atomic_write_all

    def writer(d):
        enc = {v: {"dtype": "float32", "_FillValue": np.float32(np.nan), "zlib": True, "complevel": 1}
               for v in d.data_vars}
        enc.update({c: {"_FillValue": None} for c in d.coords})
        return lambda tmp: d.to_netcdf(tmp, encoding=enc, engine="netcdf4")

    atomic_write_all([(p, writer(d)) for d, p in pairs])


def read_map(path, *, variable: str | None = None, units: str | None = None) -> xr.Dataset:
    """Read a map product, or any gravity grid `grids.read_grid` understands.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    variable : str, optional
        Variable to read (default `dg` when the file has one, else the grid reader's choice).
    units : str, optional
        Units of the values when the file does not state them (converted to mGal).

    Returns
    -------
    xarray.Dataset
        Variable `dg` (mGal) on ("lat", "lon") degrees, ascending, with the file's attributes.

    Raises
    ------
    InputError
        An unreadable file or a grid that is not a regular lat/lon grid (one sentence naming the file).
    """
    import xarray as xr
    from rapins_grav.gravity.grids import read_grid

    if variable is None:
        try:
            with xr.open_dataset(path, decode_times=False) as probe:
                if "dg" in probe.data_vars:
                    variable = "dg"
        except Exception:  # noqa: BLE001 - read_grid reports the problem in one sentence
            pass
    da = read_grid(path, variable=variable, units=units)
    attrs = dict(da.attrs)
    return xr.Dataset({"dg": da.rename("dg").assign_attrs(units="mGal")}, attrs=attrs)


# --- resolution study ----------------------------------------------------------------------------------------------

def resolution_error_curve(truth: xr.Dataset, resolutions_arcmin, lat, lon, *, map_error_mgal: float = 0.0,
                           map_error_corr_km: float = 10.0, seed: int = 0) -> np.ndarray:
    """RMS of map - truth along a track for each map resolution.

    The map is read by its bicubic interpolant, the truth by the bicubic interpolant of the truth grid.

    Parameters
    ----------
    truth : xarray.Dataset
        The truth field (`dg` in mGal on "lat", "lon" degrees).
    resolutions_arcmin : sequence of float
        Map spacings, arcmin.
    lat, lon : ndarray
        Track positions, DEGREES, inside every product's coverage.
    map_error_mgal : float, optional
        1-sigma of the map error added to each product, mGal.
    map_error_corr_km : float, optional
        Its correlation length, km.
    seed : int, optional
        Seed of the map error.

    Returns
    -------
    ndarray, shape (len(resolutions_arcmin),)
        RMS along the track, mGal.
    """
    from rapins_grav.gravity.interp import MapSampler

    lat_r = np.radians(np.asarray(lat, float))
    lon_r = np.radians(np.asarray(lon, float))
    true_v = MapSampler.from_dataarray(truth["dg"], name="truth").sample(lat_r, lon_r)[0]
    out = []
    for r in resolutions_arcmin:
        m = make_map(truth, resolution_arcmin=float(r), map_error_mgal=map_error_mgal,
                     map_error_corr_km=map_error_corr_km, seed=seed)
        v = MapSampler.from_dataarray(m["dg"], name=f"{r:g}' map").sample(lat_r, lon_r)[0]
        out.append(float(np.sqrt(np.mean((v - true_v) ** 2))))
    return np.asarray(out)
