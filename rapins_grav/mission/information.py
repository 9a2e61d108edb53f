"""Information maps of a map product with a scenario's sensors: the noise budget a run would carry
(`measurement.noise_model`) turned into the Fisher information per km of track (`gravity.information`), next to the
classical suitability statistics.

Without a scenario the defaults apply: `GravimeterConfig()` (0.5 mGal processed noise, 120 s filter, 30 s output)
and `FusionConfig()` (60 s measurements, Wiener-filtered map, map error as nodes). The map's own error is read
from its attributes (`map_error_mgal`, `map_error_corr_km`, as `map make` writes them), else from the scenario's
`gravity.map_error_mgal` / `map_error_corr_km` (real grids).
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.gravity.gravimeter import GravimeterConfig
from rapins_grav.gravity.information import DEFAULT_WINDOW_KM, information_map, suitability_statistics
from rapins_grav.gravity.interp import MapSampler
from rapins_grav.mission.fusion_config import FusionConfig, fusion_config
from rapins_grav.estimation.measurement_model import NoiseModel
from rapins_grav.mission.measurement import noise_model
from rapins_grav.mission.scenario import Scenario


def check_speed(speed_m_s, key: str = "--speed-m-s") -> float:
    """A vehicle speed, m/s: finite and > 0, else InputError (one sentence)."""
    if isinstance(speed_m_s, bool) or not isinstance(speed_m_s, (int, float)) or not math.isfinite(speed_m_s) \
            or speed_m_s <= 0:
        raise InputError(f"expected a speed above 0 m/s, got {speed_m_s!r} (a vehicle at rest crosses no "
                         f"gravity features)", key=key)
    return float(speed_m_s)


def sensor_configs(scenario: Scenario | None, map_ds: xr.Dataset, map_name: str = "map"):
    """(GravityConfig, FusionConfig, navigator step s) of `scenario` (its fusion defaults without a [fusion]
    table), or the defaults (a map product named `map_name` at the resolution of `map_ds`)."""
    from rapins_grav.gravity.environment import GravityConfig

    if scenario is None:
        res = float(map_ds.attrs.get("resolution_arcmin", 1.0))
        gc = GravityConfig(None, map_name, res, 0.0, 10.0, 0.0, 3.0, True, GravimeterConfig())
        return gc, FusionConfig(), 1.0
    src = scenario.source
    if scenario.gravity is None:
        raise InputError("the scenario has no [gravity] table (the gravimeter and the map error)", file=src,
                         key="gravity")
    gc, fc, step = scenario.gravity, scenario.fusion, scenario.step_s
    if fc is None:   # the fusion's defaults, checked against this scenario's step and gravimeter
        fc = fusion_config({}, src, step_s=step, gravimeter_interval_s=gc.gravimeter.measurement_interval_s)
    return gc, fc, step


def map_noise(map_ds: xr.Dataset, *, speed_m_s: float, scenario: Scenario | None = None, lat_rad=None, lon_rad=None,
              map_name: str = "map") -> NoiseModel:
    """The NoiseModel a run at `speed_m_s` would carry on `map_ds` (a Dataset with `dg`, mGal), its Wiener filter
    over the region of the points (lat_rad, lon_rad) (default: the whole map)."""
    speed = check_speed(speed_m_s)
    gc, fc, step = sensor_configs(scenario, map_ds, map_name)
    if "map_error_mgal" in map_ds.attrs:
        own = (float(map_ds.attrs["map_error_mgal"]), float(map_ds.attrs.get("map_error_corr_km", 10.0)))
    else:
        own = (gc.map_error_mgal, gc.map_error_corr_km)
    env = SimpleNamespace(map=map_ds, map_sampler=MapSampler.from_dataarray(map_ds["dg"], name=map_name))
    if lat_rad is None:
        lat = np.radians(map_ds["lat"].values[[0, -1]])
        lon = np.radians(map_ds["lon"].values[[0, -1]])
        lat_rad, lon_rad = np.meshgrid(lat, lon)
    return noise_model(gc, fc, env, speed, np.ravel(lat_rad), np.ravel(lon_rad), step_s=step, own_error=own)


def information_dataset(map_ds: xr.Dataset, *, speed_m_s: float, scenario: Scenario | None = None,
                        window_km: float = DEFAULT_WINDOW_KM, map_name: str = "map") -> xr.Dataset:
    """Information map and suitability statistics of `map_ds` (see the module docstring): the variables of
    `gravity.information.information_map` (on the navigation map) and `suitability_statistics` (on the map as
    given), plus dg (the map) and dg_navigation (what the fusion reads); the noise budget in the attributes."""
    if not (isinstance(window_km, (int, float)) and math.isfinite(window_km) and window_km > 0):
        raise InputError(f"expected a window above 0 km, got {window_km!r}", key="--window-km")
    nm = map_noise(map_ds, speed_m_s=speed_m_s, scenario=scenario, map_name=map_name)
    nav = nm.map_sampler.to_dataarray()
    cov = nm.along_track_covariance if nm.map_error_cov is not None else None
    info = information_map(nav, white_density_mgal2_m=nm.white_density_mgal2_m, along_track_cov=cov,
                           window_km=window_km)
    dg = map_ds["dg"].transpose("lat", "lon")
    suit = suitability_statistics(dg, window_km=window_km)
    info = info.assign_coords(lat=dg["lat"].values, lon=dg["lon"].values) if info.sizes["lat"] == dg.sizes["lat"] \
        and info.sizes["lon"] == dg.sizes["lon"] else info
    out = xr.merge([info, suit.reindex_like(info, method="nearest", tolerance=1e-6)], combine_attrs="drop")
    out["dg"] = (("lat", "lon"), dg.reindex_like(info, method="nearest", tolerance=1e-6).values,
                 {"units": "mGal", "long_name": "gravity anomaly map (as given)"})
    out["dg_navigation"] = (("lat", "lon"), nav.values, {"units": "mGal", "long_name": "the map the fusion reads "
                                                         f"({nm.budget.get('map_filter', 'none')} filter)"})
    attrs = {"title": "gravity-navigation information map", "source_map": str(map_name), "speed_m_s": nm.speed_m_s,
             "window_km": float(window_km), "white_sigma_mgal": nm.white_sigma_mgal,
             "white_density_mgal2_m": nm.white_density_mgal2_m, "measurement_interval_s": nm.measurement_interval_s,
             "map_error_model": nm.map_error_model,
             "map_error_sigma_mgal": nm.map_error_cov.sigma_mgal if nm.map_error_cov is not None else 0.0,
             "map_error_e_folding_km": nm.map_error_cov.e_folding_m / 1e3 if nm.map_error_cov is not None else 0.0,
             "resolution_arcmin": float(map_ds.attrs.get("resolution_arcmin", float("nan")))}
    attrs.update({f"budget_{k}": (float(v) if isinstance(v, (int, float)) else str(v))
                  for k, v in nm.budget.items()})
    out.attrs.update(attrs)
    return out


def read_map_file(path) -> xr.Dataset:
    """A map NetCDF (any grid `gravity.maps.read_map` reads); InputError if it is missing."""
    from rapins_grav.gravity.maps import read_map

    if not Path(path).is_file():
        raise InputError("map file not found (expected a NetCDF gravity grid)", file=str(path))
    return read_map(path)
