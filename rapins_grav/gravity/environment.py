"""The gravity environment of a run: the true field the vehicle moves through and the map the navigator carries.

A scenario's `[gravity]` table (keys below, units in the names) selects an area preset (maps/*.toml) or a real grid:

    area = "philippine_sea_rough"   # preset name or path to an area TOML (synthetic truth)
    map_resolution_arcmin = 1.0     # node spacing of the navigator's map
    map_error_mgal = 2.0            # correlated map error, 1 sigma (altimetry maps: 2-3 mGal)
    map_error_corr_km = 10.0        # its correlation length (1/e)
    map_file = "grid.nc"            # instead of `area`: a real grid is the navigator's map; the truth is that grid
                                    #   (its deflections by planar FFT, see deflections_of_grid)
    residual_sigma_mgal = 0.0       #   plus a synthetic residual below its resolution (sigma, half-value distance)
    residual_corr_km = 3.0
    deflections = true              # force the INS with the deflections of the vertical of the same field
    [gravity.gravimeter]            # see gravity.gravimeter.GravimeterConfig

The truth is deterministic from the area (its own seed); the map error is drawn from the run's "map" stream.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.gravity.area import MAPS_DIR, area_from_dict, load_area, resolve_area_path
from rapins_grav.gravity.field import synthesize_truth
from rapins_grav.gravity.gravimeter import GravimeterConfig, gravimeter_config_from_dict
from rapins_grav.gravity.interp import MapSampler
from rapins_grav.gravity.maps import make_map, read_map
from rapins_grav.units import EARTH_KM, MGAL_LIMIT

KEYS = {"area", "map_resolution_arcmin", "map_error_mgal", "map_error_corr_km", "map_file", "residual_sigma_mgal",
        "residual_corr_km", "deflections", "gravimeter"}


@dataclass(frozen=True)
class GravityConfig:
    area: str | None
    map_file: str | None
    map_resolution_arcmin: float
    map_error_mgal: float
    map_error_corr_km: float
    residual_sigma_mgal: float
    residual_corr_km: float
    deflections: bool
    gravimeter: GravimeterConfig


def gravity_config(table: dict, source: str) -> GravityConfig:
    """Validate the scenario's [gravity] table."""
    for key in table:
        if key not in KEYS:
            raise InputError(f"unknown key (known here: {', '.join(sorted(KEYS))})", file=source, key=f"gravity.{key}")

    def num(key, default, positive=False):
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"expected a number, got {v!r}", file=source, key=f"gravity.{key}")
        if v < 0 or (positive and v == 0):
            raise InputError(f"expected a {'positive' if positive else 'non-negative'} number, got {v!r}",
                             file=source, key=f"gravity.{key}")
        limit = MGAL_LIMIT if key.endswith("_mgal") else EARTH_KM if key.endswith("_km") else math.inf
        if v > limit:
            raise InputError(f"expected at most {limit:g}, got {v!r}", file=source, key=f"gravity.{key}")
        return float(v)

    area = table.get("area")
    map_file = table.get("map_file")
    if (area is None) == (map_file is None):
        raise InputError("give exactly one of 'area' (synthetic truth) or 'map_file' (a real grid)", file=source,
                         key="gravity.area")
    for key, v in (("area", area), ("map_file", map_file)):
        if v is not None and not isinstance(v, str):
            raise InputError(f"expected a string, got {v!r}", file=source, key=f"gravity.{key}")
    if map_file is not None:
        if not Path(map_file).is_absolute():
            map_file = str((Path(source).parent / map_file))  # relative to the scenario file
        if not Path(map_file).is_file():
            raise InputError(f"map file {map_file} not found (expected a NetCDF gravity grid)", file=source,
                             key="gravity.map_file")
    if area is not None:
        path = resolve_area_path(area)
        if path != MAPS_DIR / f"{area}.toml" and not path.is_absolute():
            path = Path(source).parent / path  # an area TOML path is relative to the scenario file, like map_file
        if not path.is_file():
            presets = sorted(q.stem for q in MAPS_DIR.glob("*.toml")) if MAPS_DIR.is_dir() else []
            raise InputError(f"no area preset or file {path} (presets: {', '.join(presets) or 'none'})",
                             file=source, key="gravity.area")
        area = str(path)
    defl = table.get("deflections", True)
    if not isinstance(defl, bool):
        raise InputError(f"expected true or false, got {defl!r}", file=source, key="gravity.deflections")
    gm = table.get("gravimeter", {})
    if not isinstance(gm, dict):
        raise InputError("expected a table", file=source, key="gravity.gravimeter")
    return GravityConfig(area, map_file, num("map_resolution_arcmin", 1.0, True), num("map_error_mgal", 0.0),
                         num("map_error_corr_km", 10.0, True), num("residual_sigma_mgal", 0.0),
                         num("residual_corr_km", 3.0, True), defl, gravimeter_config_from_dict(gm, source))


@dataclass(frozen=True)
class GravityEnvironment:
    """Truth samplers (dg mGal, xi/eta arcsec) and the navigator's map (Dataset and sampler)."""

    truth_dg: MapSampler
    truth_xi: MapSampler | None
    truth_eta: MapSampler | None
    map: xr.Dataset
    map_sampler: MapSampler
    map_sigma_mgal: float       # total 1-sigma of map - truth at a point: map error, interpolation, omission
    description: str


def map_axes(gc: GravityConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """The (lat, lon) node axes in degrees of the map an area's run makes (from the area's box and spacing, without
    synthesizing the truth); None for a map file."""
    if gc.area is None:
        return None
    from rapins_grav.gravity.field import truth_axes
    from rapins_grav.gravity.maps import product_axes

    tlat, tlon = truth_axes(load_area(gc.area))
    return product_axes(tlat, tlon, gc.map_resolution_arcmin)


@functools.lru_cache(maxsize=2)
def _file_sampler(path: str, mtime_ns: int) -> MapSampler:
    return MapSampler.from_dataarray(read_map(path)["dg"], name=path)


def check_track_on_map(gc: GravityConfig, lat_rad, lon_rad, times_s, source: str) -> None:
    """InputError naming `gravity.area` or `gravity.map_file` when the track (lat, lon in radians at `times_s`)
    leaves the navigator's map or, for a map file, reaches a cell without data. The map is never extrapolated;
    checked from the planned route before the simulation."""
    lat_d = np.degrees(np.asarray(lat_rad, float))
    lon_d = np.degrees(np.asarray(lon_rad, float))
    if gc.area is not None:
        lat, lon = map_axes(gc)
        key, what = "gravity.area", f"the {gc.map_resolution_arcmin:g}' map of area {Path(gc.area).stem}"
        if lat.size < 4 or lon.size < 4:
            raise InputError(f"{what} would have fewer than 4 x 4 nodes inside the area's filter margin", file=source,
                             key="gravity.map_resolution_arcmin")
        box = (lat[0], lat[-1], lon[0], lon[-1])
        tol = 1e-9 * gc.map_resolution_arcmin / 60.0
        lon_m = np.mod(lon_d - lon[0] + tol, 360.0) - tol + lon[0]
        ok = (lat_d >= lat[0] - tol) & (lat_d <= lat[-1] + tol) & (lon_m <= lon[-1] + tol)
        why = "leaves"
    else:
        sampler = _file_sampler(gc.map_file, Path(gc.map_file).stat().st_mtime_ns)
        key, what = "gravity.map_file", f"the map {gc.map_file}"
        box = (sampler.lat0_deg, sampler.lat_max_deg, sampler.lon0_deg, sampler.lon_max_deg)
        ok = sampler.covers(lat_rad, lon_rad)
        why = None
    if ok.all():
        return
    k = int(np.argmin(ok))
    if why is None:
        inside = box[0] <= lat_d[k] <= box[1] and box[2] <= np.mod(lon_d[k] - box[2], 360.0) + box[2] <= box[3]
        why = "reaches a cell without data of" if inside else "leaves"
    raise InputError(f"the route {why} {what} at t = {float(times_s[k]):.0f} s (lat {lat_d[k]:.5f}, lon "
                     f"{lon_d[k]:.5f} deg; the map covers lat {box[0]:.4f}..{box[1]:.4f}, lon {box[2]:.4f}.."
                     f"{box[3]:.4f} deg and is never extrapolated): move the route or use a larger map",
                     file=source, key=key)


MAX_DEFLECTION_NODES = 25_000_000   # larger grids (e.g. global 1') get no deflections: the padded FFT would need GBs


def deflections_of_grid(dg: xr.DataArray) -> tuple[xr.DataArray, xr.DataArray] | None:
    """Deflections xi, eta (arcsec) of a lat/lon anomaly grid (mGal) by the same planar FFT as the synthetic fields.

    The grid is resampled (cubic, along longitude) to equal spacing in metres at its central latitude, NaN holes are
    filled with the mean (zero after de-meaning), and `field.deflections_from_anomaly` is applied. Returns None for
    grids above MAX_DEFLECTION_NODES (a warning says so).
    """
    import sys

    from rapins_grav.ins.earth import radii
    from rapins_grav.gravity.field import deflections_from_anomaly

    lat = dg["lat"].values
    lon = dg["lon"].values
    lat0 = math.radians(0.5 * (lat[0] + lat[-1]))
    r_m, r_n = radii(lat0)
    dy = r_m * math.radians(lat[1] - lat[0])
    dlon = math.degrees(dy / (r_n * math.cos(lat0)))
    nlon = int(math.floor((lon[-1] - lon[0]) / dlon)) + 1
    if nlon * lat.size > MAX_DEFLECTION_NODES:
        print(f"warning: the grid is too large ({nlon * lat.size:.3g} nodes) for FFT deflections; the INS is not "
              "forced by deflections of the vertical", file=sys.stderr)
        return None
    iso = dg.interp(lon=lon[0] + dlon * np.arange(nlon), method="cubic")
    vals = iso.values
    vals = np.where(np.isfinite(vals), vals, np.nanmean(vals))
    xi, eta = deflections_from_anomaly(vals, dy, lat)
    coords = {"lat": iso["lat"], "lon": iso["lon"]}
    mk = lambda v, name: xr.DataArray(v, coords=coords, dims=("lat", "lon"), name=name, attrs={"units": "arcsec"})
    return mk(xi, "xi"), mk(eta, "eta")


@functools.lru_cache(maxsize=4)
def _truth(area_path: str) -> xr.Dataset:
    """Synthesized truth of an area (cached: sweeps reuse it across runs in one process)."""
    return synthesize_truth(load_area(area_path))


@functools.lru_cache(maxsize=8)
def _map_noiseless(area_path: str, resolution_arcmin: float) -> xr.Dataset:
    return make_map(_truth(area_path), resolution_arcmin=resolution_arcmin, map_error_mgal=0.0, seed=0)


def build_environment(gc: GravityConfig, map_seed: int, source: str) -> GravityEnvironment:
    """Truth and map of a run. The map error realization comes from `map_seed`."""
    if gc.area is not None:
        truth = _truth(gc.area)
        mp = make_map(truth, resolution_arcmin=gc.map_resolution_arcmin, map_error_mgal=gc.map_error_mgal,
                      map_error_corr_km=gc.map_error_corr_km, seed=map_seed)
        name = Path(gc.area).stem
        desc = f"area {name}, map {gc.map_resolution_arcmin:g}' with {gc.map_error_mgal:g} mGal error"
        # sampler names are the `file` of out-of-area errors: name the area file
        tdg = MapSampler.from_dataarray(truth["dg"], name=f"{gc.area} (truth field)")
        txi = MapSampler.from_dataarray(truth["xi"], name=f"{gc.area} (truth deflections)")
        teta = MapSampler.from_dataarray(truth["eta"], name=f"{gc.area} (truth deflections)")
        map_name = f"{gc.area} ({gc.map_resolution_arcmin:g}' map)"
    else:
        mp = read_map(gc.map_file)
        desc = f"real grid {gc.map_file}"
        truth_dg = mp["dg"]
        if gc.residual_sigma_mgal > 0.0:
            lat, lon = mp["lat"].values, mp["lon"].values
            spec = area_from_dict({
                "name": "residual", "lat_min_deg": float(lat.min()), "lat_max_deg": float(lat.max()),
                "lon_min_deg": float(lon.min()), "lon_max_deg": float(lon.max()),
                "truth_spacing_m": 250.0, "seed": int(map_seed),
                "field": {"kind": "spectral", "model": "markov2", "sigma_mgal": gc.residual_sigma_mgal,
                          "correlation_length_km": gc.residual_corr_km}}, source=source)
            res = synthesize_truth(spec)
            truth_dg = res["dg"] + mp["dg"].interp(lat=res["lat"], lon=res["lon"], method="cubic")
            truth_dg = truth_dg.dropna("lat", how="all").dropna("lon", how="all")
        tdg = MapSampler.from_dataarray(truth_dg, name=f"{gc.map_file} (truth: grid + residual)")
        txi = teta = None
        if gc.deflections:
            defl = deflections_of_grid(truth_dg)
            if defl is not None:
                txi = MapSampler.from_dataarray(defl[0], name=f"{gc.map_file} (truth deflections)")
                teta = MapSampler.from_dataarray(defl[1], name=f"{gc.map_file} (truth deflections)")
        map_name = f"{gc.map_file} (map)"
    ms = MapSampler.from_dataarray(mp["dg"], name=map_name)
    sig = math.sqrt(gc.map_error_mgal ** 2 + float(mp.attrs.get("interp_error_mgal", 0.0)) ** 2
                    + float(mp.attrs.get("omission_error_mgal", 0.0)) ** 2 + gc.residual_sigma_mgal ** 2)
    return GravityEnvironment(tdg, txi if gc.deflections else None, teta if gc.deflections else None, mp, ms,
                              sig, desc)
