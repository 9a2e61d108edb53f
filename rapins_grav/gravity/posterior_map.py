"""A previous run's posterior map (map_posterior.nc, `mission.map_posterior`) as the navigator's map.

`gravity.map_posterior_file` names the file (relative to the scenario), `gravity.map_posterior_solver` ("batch" or
"online") which estimator's posterior to read. The truth stays the area's synthetic truth: the file names the area
it was made on (its `provenance_area` attribute) and must be on the grid of the area's map product at the scenario's
resolution. The navigator's map becomes ``corrected_anomaly_<solver>`` (on the map's border rows, which the file
leaves empty outside the bicubic stencil, far from any track, this run's own product); the map error's prior
becomes nonstationary, sigma s(p) per grid point (its correlated part):

    s(p)^2 = sigma_<solver>(p)^2 - v_white          where the file's posterior informed the point,
    s(p)   = prior_scale(p) x sigma_file             elsewhere (the prior the file was made with),

with v_white the white map variance the nodes do not model (the file's `white_map_sigma_mgal`) and sigma_file the
correlated map error's sigma the file was made with (`map_error_sigma_mgal`). The result is carried on the map as
the ratio r(p) = s(p) / sigma_e to the scenario's own correlated sigma, stored as its deficit 1 - r^2 (exactly 0
where the file is its stock prior, so that the prior reduces to the stationary one to the bit there).
Units: mGal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rapins_grav.errors import InputError

SCALE_DEFICIT = "error_scale_deficit"      # the variable the map carries: 1 - (s(p) / sigma_e)^2
MIN_SCALE = 0.05                           # s(p) / sigma_e is kept above this (a node prior of zero is singular)
_KEY = "gravity.map_posterior_file"


def resolve_posterior_file(value, solver, source: str) -> tuple[str, str]:
    """Check the scenario's posterior-map keys; a relative path is taken from the scenario's directory.

    Parameters
    ----------
    value, solver
        `gravity.map_posterior_file` (a path) and `gravity.map_posterior_solver` (a solver's output name).
    source : str
        The scenario file.

    Returns
    -------
    path, solver : str
        The file's absolute path (it exists) and the solver.
    """
    if not isinstance(value, str) or not value:
        raise InputError(f"expected a path to a map_posterior.nc, got {value!r}", file=source, key=_KEY)
    if not (isinstance(solver, str) and solver.isidentifier()):   # a solver's output name; the file must carry it
        raise InputError(f"expected a factor-graph solver's output name (batch or online), got {solver!r}",
                         file=source, key="gravity.map_posterior_solver")
    p = Path(value).expanduser()
    if not p.is_absolute():
        p = Path(source).resolve().parent / p
    if not p.is_file():
        raise InputError(f"posterior map {p} not found (a relative path is taken from the scenario's directory)",
                         file=source, key=_KEY)
    return str(p), solver


def apply_posterior(mp, path: str, solver: str, area_name: str, sigma_e_mgal: float, source: str):
    """The map product with its dg replaced by the file's corrected anomaly and the nonstationary error scale added
    as SCALE_DEFICIT (see the module docstring).

    Parameters
    ----------
    mp : xarray.Dataset
        The area's map product, dg (mGal) on lat/lon (degrees).
    path, solver : str
        The posterior file (`resolve_posterior_file`) and the solver whose posterior is read.
    area_name : str
        The scenario's area, which must be the file's `provenance_area`.
    sigma_e_mgal : float
        The scenario's correlated map-error sigma, mGal.
    source : str
        The scenario file, for the messages.

    Returns
    -------
    xarray.Dataset
        A copy of `mp`; InputError if the file is not a posterior of that solver, area and grid.
    """
    import xarray as xr

    try:
        with xr.open_dataset(path) as f:
            ds = f.load()
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the posterior map {path}: {exc}", file=source, key=_KEY) from None
    need = [f"corrected_anomaly_{solver}", f"sigma_{solver}", f"informed_{solver}", "prior_scale"]
    missing = [v for v in need if v not in ds.data_vars]
    if missing or "provenance_area" not in ds.attrs:
        what = ", ".join(missing) if missing else "the provenance_area attribute"
        raise InputError(f"{path} is not a posterior map of the {solver} solver (no {what}; write one with "
                         "output.map_posterior = true)", file=source, key=_KEY)
    if ds.attrs["provenance_area"] != area_name:
        raise InputError(f"{path} was made on area {ds.attrs['provenance_area']!r}, the scenario's area is "
                         f"{area_name!r}: the truth would not be the one the posterior learned", file=source,
                         key="gravity.area")
    lat, lon = mp["lat"].values, mp["lon"].values
    if ds["lat"].shape != lat.shape or ds["lon"].shape != lon.shape or \
            not (np.allclose(ds["lat"].values, lat, rtol=0, atol=1e-9)
                 and np.allclose(ds["lon"].values, lon, rtol=0, atol=1e-9)):
        raise InputError(f"{path} is not on the grid of the scenario's map ({lat.size} x {lon.size} points, "
                         f"{lat[0]:.4f}..{lat[-1]:.4f} N, {lon[0]:.4f}..{lon[-1]:.4f} E): check "
                         "gravity.map_resolution_arcmin", file=source, key=_KEY)
    corrected = ds[f"corrected_anomaly_{solver}"].transpose("lat", "lon").values
    dg = mp["dg"].transpose("lat", "lon")
    if not np.any(np.isfinite(corrected)):
        raise InputError(f"{path}: corrected_anomaly_{solver} has no values", file=source, key=_KEY)
    # the file leaves the map's border (outside its bicubic stencil) empty: there this run's own product stands
    corrected = np.where(np.isfinite(corrected), corrected, dg.values)
    informed = ds[f"informed_{solver}"].transpose("lat", "lon").values == 1
    sig = ds[f"sigma_{solver}"].transpose("lat", "lon").values
    white = float(ds.attrs.get("white_map_sigma_mgal", 0.0)) ** 2
    sig_file = float(ds.attrs.get("map_error_sigma_mgal", sigma_e_mgal))
    r_prior = ds["prior_scale"].transpose("lat", "lon").values
    ratio = sig_file / sigma_e_mgal
    r2_prior = r_prior ** 2 if ratio == 1.0 else (r_prior * ratio) ** 2
    r2 = np.where(informed, (np.where(informed, sig, 0.0) ** 2 - white) / sigma_e_mgal ** 2, r2_prior)
    r2 = np.where(np.isfinite(r2), np.clip(r2, MIN_SCALE ** 2, None), 1.0)
    out = mp.copy()
    out["dg"] = dg.copy(data=corrected)
    out[SCALE_DEFICIT] = (("lat", "lon"), 1.0 - r2, {"long_name": "1 - (map error sigma / stock sigma)^2"})
    out.attrs.update(map_posterior_file=path, map_posterior_solver=solver,
                     map_posterior_informed_points=int(informed.sum()))
    return out


def node_scale(mp, lat_rad, lon_rad) -> np.ndarray | None:
    """r(p) = s(p) / sigma_e at points (lat_rad, lon_rad) (rad) from a posterior map's SCALE_DEFICIT (bilinear in
    the deficit, so r is exactly 1 where the deficit is 0 around the point); None on a stock map."""
    if SCALE_DEFICIT not in getattr(mp, "data_vars", {}):
        return None
    from scipy.interpolate import RegularGridInterpolator

    d = mp[SCALE_DEFICIT].transpose("lat", "lon")
    f = RegularGridInterpolator((np.radians(d["lat"].values), np.radians(d["lon"].values)), d.values,
                                bounds_error=False, fill_value=0.0)
    deficit = f(np.column_stack([np.ravel(lat_rad), np.ravel(lon_rad)]))
    return np.sqrt(np.clip(1.0 - deficit, MIN_SCALE ** 2, None))


def point_sigma_scale(mp) -> np.ndarray | float:
    """The error-scale ratio r(p) = s(p) / sigma_e on the map's own grid.

    Parameters
    ----------
    mp : xarray.Dataset
        The navigation map (with SCALE_DEFICIT when it is a posterior map).

    Returns
    -------
    np.ndarray (ny, nx) or float
        r, dimensionless, at least MIN_SCALE; 1.0 on a stock map.
    """
    if SCALE_DEFICIT not in getattr(mp, "data_vars", {}):
        return 1.0
    return np.sqrt(np.clip(1.0 - mp[SCALE_DEFICIT].transpose("lat", "lon").values, MIN_SCALE ** 2, None))
