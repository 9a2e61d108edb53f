"""Grids of a global model's fields (`model_grid`) and their cache (`model_grid_path`), see `gravity.models`.

A CF-1.8 Dataset on a regular lat/lon grid with `dg` (the requested quantity), `xi`, `eta`, `geoid`, and attributes
naming the model, its degree, the quantity, the height, the tide system and the normal field; `model_grid_path`
keeps generated grids in the cache under a hash of their parameters.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.gravity.model_synthesis import synthesize
from rapins_grav.gravity.models import MODELS, GridRequest, cache_dir, coefficients, grid_axes, provider_version
from rapins_grav.gravity.progress import EtaProgress

if TYPE_CHECKING:
    import xarray as xr


GRID_FORMAT = 1                     # bump when the grid contents change: old cached grids are then not reused
SYNTHESIS_QUIET_WORK = 1e8          # degree x nodes below which a grid synthesis shows no progress: a 301 x 301
                                    # grid to degree 360 (3.3e7) took ~1 s on the loaded 2-core machine, so ~3 s
def model_grid(req: GridRequest, *, workers: int | None = None, progress: bool = False) -> xr.Dataset:
    """The grid of a model request.

    Parameters
    ----------
    req : gravity.models.GridRequest
        The request (validated here).
    workers : int or None
        Processes for a coefficient recovery (None: `gravity.model_recovery.default_workers()`).
    progress : bool
        The recovery's and a long synthesis' progress on stderr.

    Returns
    -------
    xarray.Dataset
        dg (the requested quantity, mGal), xi, eta (arcsec), geoid (m) on ("lat", "lon") degrees ascending, CF
        attributes, and `interp_error_mgal`: the RMS of (bicubic interpolant - model) at up to 3600
        half-cell-shifted points.
    """
    import xarray as xr

    req = req.resolved()
    info = MODELS[req.model]
    t0 = time.perf_counter()
    coef = coefficients(info.name, req.max_degree, workers=workers, progress=progress)
    t_coef = time.perf_counter() - t0
    lat, lon = grid_axes(req.region_deg, req.spacing_arcmin)
    t1 = time.perf_counter()
    bar = None
    if progress and req.max_degree * lat.size * lon.size > SYNTHESIS_QUIET_WORK:
        bar = EtaProgress(info.name, f"synthesis of the {lat.size} x {lon.size} grid to degree {req.max_degree}", 1.0)
    f = synthesize(coef, lat, lon, req.height_m, progress=None if bar is None else bar.update)
    t_syn = time.perf_counter() - t1
    bad = [k for k in ("anomaly", "disturbance", "xi", "eta", "geoid") if not np.all(np.isfinite(f[k]))]
    if bad:
        raise InputError(f"the synthesis gave non-finite {', '.join(bad)} (too close to a pole?)", key="region")
    # interpolation error of the grid: the model at up to 60 x 60 cell centres vs the bicubic reading of the grid
    from rapins_grav.gravity.interp import MapSampler

    step = req.spacing_arcmin / 60.0
    sel_i = np.unique(np.linspace(1, lat.size - 3, min(60, lat.size - 3)).astype(int))
    sel_j = np.unique(np.linspace(1, lon.size - 3, min(60, lon.size - 3)).astype(int))
    clat, clon = lat[sel_i] + 0.5 * step, lon[sel_j] + 0.5 * step
    ref = synthesize(coef, clat, clon, req.height_m)[req.quantity]
    da = xr.DataArray(f[req.quantity], dims=("lat", "lon"), coords={"lat": lat, "lon": lon})
    LA, LO = np.meshgrid(np.radians(clat), np.radians(clon), indexing="ij")
    interp = MapSampler.from_dataarray(da, name="model grid").sample(LA, LO)[0]
    interp_err = float(np.sqrt(np.mean((interp - ref) ** 2)))
    return _grid_dataset(req, info, coef, lat, lon, f, interp_err, t_coef, t_syn)


def _grid_dataset(req, info, coef, lat, lon, f, interp_err, t_coef, t_syn) -> xr.Dataset:
    import xarray as xr
    from rapins_grav.version import __version__

    qname = {"anomaly": "free-air gravity anomaly", "disturbance": "gravity disturbance"}[req.quantity]
    where = "on the WGS84 ellipsoid" if req.height_m == 0 else f"at {req.height_m:g} m above the WGS84 ellipsoid"
    title = f"{info.title} to degree {req.max_degree}: {qname} {where}"
    lat0, lat1, lon0, lon1 = req.region_deg
    attrs = {
        "Conventions": "CF-1.8",
        "title": title,
        "institution": "rapins-grav",
        "source": f"spherical-harmonic synthesis of {info.title} (rapins-grav {__version__}, "
                  f"{info.provider} {coef.provider_version}; {coef.method})",
        "references": info.reference,
        "history": f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())} rapins-grav map make --model {info.name} "
                   f"--region {lat0:g} {lat1:g} {lon0:g} {lon1:g} --spacing-arcmin {req.spacing_arcmin:g} "
                   f"--quantity {req.quantity} --max-degree {req.max_degree}",
        "model": info.name,
        "model_title": info.title,
        "model_max_degree": int(info.max_degree),
        "max_degree": int(req.max_degree),
        "quantity": req.quantity,
        "height_m": float(req.height_m),
        "surface": "ellipsoid" if req.height_m == 0 else "constant ellipsoidal height",
        "tide_system": info.tide_system,
        "reference_ellipsoid": "WGS84 (a 6378137 m, 1/f 298.257223563, GM 3.986004418e14 m3 s-2, "
                               "omega 7.292115e-5 rad/s)",
        "normal_field": "WGS84 normal gravitational potential (even zonals J2..J10) subtracted; degrees 0 and 1 "
                        "of T left out",
        "zero_degree_geoid_m": float(info.zero_degree_geoid_m),
        "model_gm_m3_s2": float(coef.gm_m3_s2),
        "model_radius_m": float(coef.radius_m),
        "region_deg": np.array(req.region_deg, dtype=float),
        "spacing_arcmin": float(req.spacing_arcmin),
        "resolution_arcmin": float(req.spacing_arcmin),
        "interp_error_mgal": float(interp_err),
        "map_kind": "model",
        "grid_format": GRID_FORMAT,
        "timing_coefficients_s": round(t_coef, 3),
        "timing_synthesis_s": round(t_syn, 3),
    }
    coords = {"lat": ("lat", lat, {"units": "degrees_north", "standard_name": "latitude", "long_name": "latitude"}),
              "lon": ("lon", lon, {"units": "degrees_east", "standard_name": "longitude", "long_name": "longitude"})}
    dims = ("lat", "lon")
    data = {
        "dg": (dims, f[req.quantity], {"units": "mGal", "long_name": f"{qname} ({info.title} to degree "
                                       f"{req.max_degree})", "quantity": req.quantity}),
        "xi": (dims, f["xi"], {"units": "arcsec", "long_name": "north-south deflection of the vertical (geodetic "
                               "sign: -(1/gamma) dT/dnorth)"}),
        "eta": (dims, f["eta"], {"units": "arcsec", "long_name": "east-west deflection of the vertical (geodetic "
                                 "sign: -(1/gamma) dT/deast)"}),
        "geoid": (dims, f["geoid"], {"units": "m", "standard_name": "geoid_height_above_reference_ellipsoid",
                                     "long_name": f"geoid height T/gamma + ({info.zero_degree_geoid_m:g} m)"}),
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _request_key(req: GridRequest, version: str) -> str:
    d = {"model": req.model, "provider_version": version, "region_deg": [round(v, 9) for v in req.region_deg],
         "spacing_arcmin": round(req.spacing_arcmin, 9), "quantity": req.quantity, "max_degree": req.max_degree,
         "height_m": round(req.height_m, 6), "format": GRID_FORMAT}
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def write_model_grid(ds: xr.Dataset, path) -> None:
    """Write a model grid to NetCDF atomically (float64 coordinates, float32 fields, compressed).

    Parameters
    ----------
    ds : xarray.Dataset
        The grid (`model_grid`).
    path : str or path-like
        The file.
    """
    from rapins_grav.gravity.grids import atomic_write_netcdf

    enc = {v: {"dtype": "float32", "_FillValue": np.float32(np.nan), "zlib": True, "complevel": 1}
           for v in ds.data_vars}
    enc.update({c: {"_FillValue": None} for c in ds.coords})
    atomic_write_netcdf(ds, path, encoding=enc)


def model_grid_path(req: GridRequest, *, workers: int | None = None, progress: bool = False) -> Path:
    """The cached grid of a model request, made and cached first if it is not there.

    Parameters
    ----------
    req : gravity.models.GridRequest
        The request (validated by the caller).
    workers : int or None
        Processes for a coefficient recovery.
    progress : bool
        The recovery's and the synthesis' progress on stderr.

    Returns
    -------
    pathlib.Path
        The grid's NetCDF file in `gravity.models.cache_dir()`/grids.
    """
    import xarray as xr

    info = MODELS[req.model]
    version = provider_version(info)
    folder = cache_dir() / "grids"
    path = folder / f"{req.model}-n{req.max_degree}-{req.quantity}-{_request_key(req, version)}.nc"
    if path.is_file():
        try:
            with xr.open_dataset(path) as probe:
                if int(probe.attrs.get("grid_format", -1)) == GRID_FORMAT and "dg" in probe:
                    return path
        except Exception:  # noqa: BLE001 - a broken cache file is remade
            pass
    ds = model_grid(req, workers=workers, progress=progress)
    write_model_grid(ds, path)
    return path
