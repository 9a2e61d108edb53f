"""The gravity environment of a run: the true field the vehicle moves through and the map the navigator carries.

A scenario's `[gravity]` table (keys below, units in the names) names exactly one source of the field:

    area = "philippine_sea_rough"   # preset name or path to an area TOML: synthetic truth, a map product made from it
    map_resolution_arcmin = 1.0     #   node spacing of that product
    map_file = "grid.nc"            # or a real grid (NetCDF as gravity.grids reads, or an ICGEM .gdf); a relative path
                                    #   is taken from the working directory
    model = "egm96"                 # or a global model region (gravity.models), made once and cached:
    model_region_deg = [20.0, 30.0, 128.0, 136.0]   # lat0, lat1, lon0, lon1
    model_spacing_arcmin = 2.0
    model_max_degree = 360          #   default: the model's maximum
    model_quantity = "anomaly"      #   or "disturbance"
    map_error_mgal = 2.0            # correlated map error, 1 sigma (altimetry maps: 2-3 mGal), added to the map
    map_error_corr_km = 10.0        #   its 1/e length
    residual_model = "tscherning_rapp"  # real grids: what the truth adds to the grid (gravity.residual): "none",
                                    #   "markov2" (residual_sigma_mgal, residual_corr_km = half-value distance) or
                                    #   "tscherning_rapp" (the degree variances beyond the grid's max_degree; default
                                    #   for `model`; residual_sigma_mgal > 0 rescales them)
    residual_sigma_mgal = 0.0
    residual_corr_km = 3.0
    map_lowpass_arcmin = 0.0        # real grids: Gaussian low-pass of the map (half-power wavelength 2 x this)
    map_product = "grid"            # real grids: the navigator's map is the grid itself ("grid", the default), or
                                    #   "from_truth": a product made from the truth (grid + residual) as a
                                    #   synthetic area's is, at map_resolution_arcmin with map_error_mgal
    deflections = true              # force the INS with the deflections of the vertical of the same field
    map_posterior_file = "m1/map_posterior.nc"   # areas: a previous run's posterior map as the navigator's map (the
                                    #   truth stays the area's; relative to the scenario; gravity.posterior_map)
    map_posterior_solver = "batch"  #   or "online": whose posterior to read
    [gravity.gravimeter]            # see gravity.gravimeter.GravimeterConfig

Synthetic area: the truth is deterministic from the area (its own seed); the map is the truth low-passed to the
map's resolution plus the map error (gravity.maps). Real grid or model: the truth is the grid plus the residual,
synthesized over the track's corridor only from the run's "residual" stream; the map is the grid (low-passed if
asked) plus the same kind of correlated map error as a synthetic map's, drawn from the run's "map" stream: on a real
map `map_error_mgal` perturbs the map (and the fusion's noise budget knows it), exactly as on a synthetic one.
Deflections: a model grid's own (synthesized from the model), else the grid's FFT deflections
(`deflections_of_grid`); the residual's come from its own FFT.

Map products of a real field (`map_product = "from_truth"`): the truth (grid + residual) is sampled on a regular
lat/lon grid over the residual's corridor and handed to `gravity.maps.make_map`, the synthetic areas' product model
(low-pass to `map_resolution_arcmin`, nodes at multiples of it, the correlated map error from the run's "map"
stream, the interpolation and omission error budget). The residual is then part of the map (less what the product
omits), so the fusion is not told about it as an independent error; its statistics go to the summary's source block.
The corridor is widened by `product_margin_km` so that the product, which keeps the filter's margin from the
truth's border, still covers the track plus the navigator's drift (PRODUCT_DRIFT_KM).

This module holds the configuration and the synthetic areas' environment; the real grid's and model's environment
is `gravity.real_environment`, what both share (GravityEnvironment, the product corridor) `gravity.environment_base`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.fields import NONNEG, POS, Field, check_value
from rapins_grav.gravity.area import MAPS_DIR, load_area, resolve_area_path
from rapins_grav.gravity.environment_base import GravityEnvironment, product_box_deg, product_margin_km
from rapins_grav.gravity.gravimeter import GravimeterConfig, gravimeter_config_from_dict
from rapins_grav.gravity.maps import MAX_RESOLUTION_ARCMIN, MIN_RESOLUTION_ARCMIN
from rapins_grav.units import EARTH_KM, MGAL_LIMIT

MODEL_KEYS = ("model", "model_region_deg", "model_spacing_arcmin", "model_max_degree", "model_quantity")
SOURCE_KEYS = {"area": ("area", "map_resolution_arcmin"), "map_file": ("map_file",), "model": MODEL_KEYS}
REAL_KEYS = ("residual_model", "map_lowpass_arcmin", "map_product")
MAP_PRODUCTS = ("grid", "from_truth")
RESIDUAL_MODELS = ("none", "markov2", "tscherning_rapp")
ARCMIN_LIMIT = 60.0 * 180.0       # half the Earth's circumference, arcmin

# Each [gravity] key's type, bounds and choices (rapins_grav.fields), checked once by check_value, and the default
# gravity_config fills in (None for map_product and residual_model: chosen by the kind of field). Sizes far beyond
# any case are an input error, not an overflow. The keys' joint conditions (exactly one source, keys that apply to
# one kind of field only) are gravity_config's; the model's name and its region's keys (MODEL_KEYS[1:]) are checked
# by gravity.models.GridRequest.resolved, the [gravity.gravimeter] table by gravity.gravimeter.GRAVIMETER_SCHEMA.
GRAVITY_SCHEMA = {
    "area": Field(str, None), "map_file": Field(str, None), "model": Field(str, None),
    "map_resolution_arcmin": Field(float, 1.0, minimum=MIN_RESOLUTION_ARCMIN, maximum=MAX_RESOLUTION_ARCMIN,
                                   range_text=f"a map resolution in {MIN_RESOLUTION_ARCMIN:g}.."
                                              f"{MAX_RESOLUTION_ARCMIN:g} arcmin"),
    "map_error_mgal": Field(float, 0.0, **NONNEG, maximum=MGAL_LIMIT),
    "map_error_corr_km": Field(float, 10.0, **POS, maximum=EARTH_KM),
    "residual_sigma_mgal": Field(float, 0.0, **NONNEG, maximum=MGAL_LIMIT),
    "residual_corr_km": Field(float, 3.0, **POS, maximum=EARTH_KM),
    "deflections": Field(bool, True),
    "residual_model": Field(str, None, choices=RESIDUAL_MODELS),
    "map_lowpass_arcmin": Field(float, 0.0, **NONNEG, maximum=ARCMIN_LIMIT),
    "map_product": Field(str, None, choices=MAP_PRODUCTS),
    "map_posterior_file": Field(str, None), "map_posterior_solver": Field(str, "batch"),
}
KEYS = {*GRAVITY_SCHEMA, *MODEL_KEYS[1:], "gravimeter"}


def exclusive_sources(gravity: dict, set_keys) -> dict:
    """The [gravity] table without the keys of the other field sources when an override set one source's key (e.g.
    --set gravity.map_file=... on a scenario that names an area: the file replaces the area). Keys of two sources
    set together are left for gravity_config to refuse.

    Parameters
    ----------
    gravity, set_keys : dict, collection of str
        The [gravity] table and the gravity keys the override set (`gravity` is returned itself, unchanged, when
        not exactly one source was set).
    """
    chosen = [src for src, keys in SOURCE_KEYS.items() if keys[0] in set_keys]
    if len(chosen) != 1:
        return gravity
    drop = {k for src, keys in SOURCE_KEYS.items() if src != chosen[0] for k in keys}
    if chosen[0] == "area":      # and what only a real grid takes
        drop |= {*REAL_KEYS, "residual_sigma_mgal", "residual_corr_km"}
    return {k: v for k, v in gravity.items() if k not in drop or k in set_keys}


@dataclass(frozen=True)
class GravityConfig:
    """The checked [gravity] table (the module docstring lists its keys).

    Attributes
    ----------
    area, map_file : str or None
        The field's source: an area preset (its name or path) or a real grid's absolute path; `model` is the
        third, a global model's region (`gravity.models.GridRequest`). Exactly one is set.
    map_resolution_arcmin : float
        Node spacing of the map product, arcmin.
    map_error_mgal, map_error_corr_km : float
        The correlated map error: 1 sigma, mGal, and its 1/e length, km.
    residual_sigma_mgal, residual_corr_km : float
        Real grids: the residual's sigma, mGal, and half-value distance, km (`residual_model`).
    deflections : bool
        Force the INS with the deflections of the vertical.
    gravimeter : GravimeterConfig
    residual_model : str
        Real grids: "none", "markov2" or "tscherning_rapp".
    map_lowpass_arcmin, map_product : float, str
        Real grids: Gaussian low-pass of the map, arcmin (0: none); "grid" (the grid is the map) or "from_truth".
    """

    area: str | None
    map_file: str | None
    map_resolution_arcmin: float
    map_error_mgal: float
    map_error_corr_km: float
    residual_sigma_mgal: float
    residual_corr_km: float
    deflections: bool
    gravimeter: GravimeterConfig
    model: object = None                 # gravity.models.GridRequest (validated) or None
    residual_model: str = "none"
    map_lowpass_arcmin: float = 0.0
    map_product: str = "grid"            # real grids: "grid" (the grid is the map) or "from_truth"; areas ignore it
    map_posterior_file: str | None = None   # areas: a previous run's map_posterior.nc as the map (gravity.posterior_map)
    map_posterior_solver: str = "batch"

    @property
    def real(self) -> bool:
        """Whether the field is a real grid or a global model (no synthetic area)."""
        return self.area is None


def gravity_config(table: dict, source: str) -> GravityConfig:
    """Validate the scenario's [gravity] table: each key by GRAVITY_SCHEMA, then the keys against each other (the
    first error found is raised).

    Parameters
    ----------
    table : dict
        The [gravity] table as written.
    source : str
        The scenario file, for the messages and for area paths relative to it.

    Returns
    -------
    GravityConfig
        The checked table with its defaults; paths made absolute.
    """
    for key in table:
        if key not in KEYS:
            raise InputError(f"unknown key (known here: {', '.join(sorted(KEYS))})", file=source, key=f"gravity.{key}")
    v = {key: check_value(table[key], spec, f"gravity.{key}", source) if key in table else spec.default
         for key, spec in GRAVITY_SCHEMA.items()}
    product = _field_sources(table, v, source)
    map_file = None if v["map_file"] is None else _map_file_path(v["map_file"], source)
    req = None if v["model"] is None else _model_request(v["model"], table, source)
    area = None if v["area"] is None else _area_path(v["area"], source)
    return GravityConfig(area, map_file, v["map_resolution_arcmin"], v["map_error_mgal"], v["map_error_corr_km"],
                         v["residual_sigma_mgal"], v["residual_corr_km"], v["deflections"],
                         gravimeter_config_from_dict(table.get("gravimeter", {}), source), req,
                         _residual_model(v, source), v["map_lowpass_arcmin"], product,
                         *_posterior_keys(table, v, source))


def _posterior_keys(table: dict, v: dict, source: str) -> tuple:
    """(map_posterior_file absolute path or None, solver) of the [gravity] table (synthetic areas only); `v` as in
    `_field_sources`."""
    if v["map_posterior_file"] is None:
        if "map_posterior_solver" in table:
            raise InputError("applies with gravity.map_posterior_file only", file=source,
                             key="gravity.map_posterior_solver")
        return None, "batch"
    if v["area"] is None:
        raise InputError("a posterior map keeps a synthetic area's truth: set gravity.area (not a real grid)",
                         file=source, key="gravity.map_posterior_file")
    if not v["map_error_mgal"] > 0:
        raise InputError("a posterior map needs the stock map error it refines: gravity.map_error_mgal > 0",
                         file=source, key="gravity.map_error_mgal")
    from rapins_grav.gravity.posterior_map import resolve_posterior_file

    return resolve_posterior_file(v["map_posterior_file"], v["map_posterior_solver"], source)


def _field_sources(table: dict, v: dict, source: str) -> str:
    """The truth's source (exactly one of `area`, `map_file`, `model`) and the map product, checked against each
    other and against the keys that apply to one kind of field only; `v` holds the table's values checked by
    GRAVITY_SCHEMA, its defaults filled in. Returns the map product (its default by the kind of field)."""
    area = v["area"]
    given = [k for k in ("area", "map_file", "model") if v[k] is not None]
    if len(given) != 1:
        raise InputError("give exactly one of 'area' (synthetic truth), 'map_file' (a real grid) or 'model' (a "
                         f"global model region){'; got ' + ', '.join(given) if given else ''}", file=source,
                         key="gravity.area" if not given else f"gravity.{given[-1]}")
    if v["model"] is None:
        for k in MODEL_KEYS[1:]:
            if k in table:
                raise InputError("applies to a model region only: set gravity.model too", file=source,
                                 key=f"gravity.{k}")
    product = v["map_product"]
    if product is None:
        product = "from_truth" if area is not None else "grid"
    if area is not None and product != "from_truth":
        raise InputError("a synthetic area's map is always a product made from its truth: \"grid\" applies to real "
                         "grids (map_file, model) only", file=source, key="gravity.map_product")
    if area is None and product == "grid" and "map_resolution_arcmin" in table:
        raise InputError("applies to synthetic areas only, or to a real field's map product (gravity.map_product = "
                         "\"from_truth\"): a real grid as the map keeps its own spacing (smooth it with "
                         "gravity.map_lowpass_arcmin)", file=source, key="gravity.map_resolution_arcmin")
    if product == "from_truth" and area is None and v["map_lowpass_arcmin"] != 0:
        raise InputError("applies to gravity.map_product = \"grid\" only: a product made from the truth is "
                         "low-passed to gravity.map_resolution_arcmin", file=source, key="gravity.map_lowpass_arcmin")
    residual_set = v["residual_model"] not in (None, "none")
    if area is not None and (residual_set or v["map_lowpass_arcmin"] > 0):
        # at their neutral values (0, "none") these keys are allowed on an area: they do nothing
        raise InputError("applies to real grids (map_file, model) only, not to a synthetic area", file=source,
                         key="gravity.residual_model" if residual_set else "gravity.map_lowpass_arcmin")
    return product


def _map_file_path(map_file: str, source: str) -> str:
    """The absolute path of `gravity.map_file` (relative to the working directory); the file must exist."""
    p = Path(map_file).expanduser()
    if not p.is_absolute():
        p = Path.cwd() / p      # relative to the working directory, like any command-line path
    if not p.is_file():
        where = "" if Path(map_file).is_absolute() else f" (relative paths are taken from the working " \
                                                         f"directory {Path.cwd()})"
        raise InputError(f"map file {map_file} not found{where}; expected a NetCDF or ICGEM .gdf gravity grid",
                         file=source, key="gravity.map_file")
    return str(p)


def _model_request(model: str, table: dict, source: str):
    """The global model's grid request (gravity.models.GridRequest) of `gravity.model` and its `model_*` keys."""
    from rapins_grav.gravity.models import GridRequest

    if "model_region_deg" not in table:
        raise InputError("a model region needs gravity.model_region_deg = [lat0, lat1, lon0, lon1]",
                         file=source, key="gravity.model_region_deg")
    return GridRequest(model, table["model_region_deg"], table.get("model_spacing_arcmin", 2.0),
                       table.get("model_quantity", "anomaly"), table.get("model_max_degree")).resolved(
        file=source, keys={"model": "gravity.model", "region_deg": "gravity.model_region_deg",
                           "spacing_arcmin": "gravity.model_spacing_arcmin",
                           "quantity": "gravity.model_quantity", "max_degree": "gravity.model_max_degree"})


def _area_path(area: str, source: str) -> str:
    """The area TOML of `gravity.area`: a preset name or a path relative to the scenario file; it must exist."""
    path = resolve_area_path(area)
    if path != MAPS_DIR / f"{area}.toml" and not path.is_absolute():
        path = Path(source).parent / path  # an area TOML path is relative to the scenario file
    if not path.is_file():
        presets = sorted(q.stem for q in MAPS_DIR.glob("*.toml")) if MAPS_DIR.is_dir() else []
        raise InputError(f"no area preset or file {path} (presets: {', '.join(presets) or 'none'})",
                         file=source, key="gravity.area")
    return str(path)


def _residual_model(v: dict, source: str) -> str:
    """`gravity.residual_model` (default by the kind of field and `residual_sigma_mgal`), checked against them; `v`
    as in `_field_sources`."""
    res_sigma = v["residual_sigma_mgal"]
    res_model = v["residual_model"]
    if res_model is None:
        res_model = "none" if v["area"] is not None else "tscherning_rapp" if v["model"] is not None else \
            "markov2" if res_sigma > 0 else "none"
    if res_model == "markov2" and res_sigma <= 0:
        raise InputError("a markov2 residual needs gravity.residual_sigma_mgal > 0", file=source,
                         key="gravity.residual_sigma_mgal")
    if v["area"] is not None and res_sigma > 0:
        raise InputError("applies to real grids (map_file, model) only, not to a synthetic area", file=source,
                         key="gravity.residual_sigma_mgal")
    return res_model


def map_axes(gc: GravityConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """The node axes of the map an area's run makes, from the area's box and spacing (no truth synthesized).

    Parameters
    ----------
    gc : GravityConfig
        The run's gravity configuration.

    Returns
    -------
    (lat_deg, lon_deg) : tuple of numpy.ndarray, or None
        The map's node latitudes and longitudes, degrees; None for a map file or a model.
    """
    if gc.area is None:
        return None
    from rapins_grav.gravity.area import truth_axes
    from rapins_grav.gravity.maps import product_axes

    tlat, tlon = truth_axes(load_area(gc.area))
    return product_axes(tlat, tlon, gc.map_resolution_arcmin)


@functools.lru_cache(maxsize=2)
def _file_sampler(path: str, mtime_ns: int) -> MapSampler:
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.gravity.maps import read_map

    return MapSampler.from_dataarray(read_map(path)["dg"], name=path)


def check_track_on_map(gc: GravityConfig, lat_rad, lon_rad, times_s, source: str) -> None:
    """Check, before the simulation, that a planned track stays on the navigator's map.

    The map is never extrapolated; a model region is checked from its node axes, without making the grid.

    Parameters
    ----------
    gc : GravityConfig
        The run's gravity configuration.
    lat_rad, lon_rad : array_like
        The track, rad.
    times_s : array_like
        Its times, s (named in the error).
    source : str
        The scenario file an error names.

    Raises
    ------
    InputError
        Naming gravity.area, gravity.map_file or gravity.model_region_deg when the track leaves the map or, for a map
        file, reaches a cell without data.
    """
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
    elif gc.model is not None:
        from rapins_grav.gravity.models import MODELS, grid_axes

        req = gc.model
        lat, lon = grid_axes(req.region_deg, req.spacing_arcmin, key="gravity.model_spacing_arcmin", file=source)
        key = "gravity.model_region_deg"
        what = f"the {MODELS[req.model].title} region ({req.spacing_arcmin:g}' nodes)"
        box = (lat[0], lat[-1], lon[0], lon[-1])
        tol = 1e-9 * req.spacing_arcmin / 60.0
        lon_m = np.mod(lon_d - lon[0] + tol, 360.0) - tol + lon[0]
        ok = (lat_d >= lat[0] - tol) & (lat_d <= lat[-1] + tol) & (lon_m <= lon[-1] + tol)
        why = "leaves"
    else:
        try:
            sampler = _file_sampler(gc.map_file, Path(gc.map_file).stat().st_mtime_ns)
        except InputError as exc:      # the reader names the grid; name the scenario's key too
            raise InputError(str(exc), file=source, key="gravity.map_file") from None
        key, what = "gravity.map_file", f"the map {gc.map_file}"
        box = (sampler.lat0_deg, sampler.lat_max_deg, sampler.lon0_deg, sampler.lon_max_deg)
        ok = sampler.covers(lat_rad, lon_rad)
        why = None
    if ok.all():
        if gc.area is None and gc.map_product == "from_truth":
            _check_product_box(gc, lat_d, lon_d, box, key, what, source)
        return
    k = int(np.argmin(ok))
    if why is None:
        inside = box[0] <= lat_d[k] <= box[1] and box[2] <= np.mod(lon_d[k] - box[2], 360.0) + box[2] <= box[3]
        why = "reaches a cell without data of" if inside else "leaves"
    raise InputError(f"the route {why} {what} at t = {float(times_s[k]):.0f} s (lat {lat_d[k]:.5f}, lon "
                     f"{lon_d[k]:.5f} deg; the map covers lat {box[0]:.4f}..{box[1]:.4f}, lon {box[2]:.4f}.."
                     f"{box[3]:.4f} deg and is never extrapolated): move the route or use a larger map",
                     file=source, key=key)


def _check_product_box(gc: GravityConfig, lat_d, lon_d, box, key: str, what: str, source: str) -> None:
    b = product_box_deg(lat_d, lon_d, gc.map_resolution_arcmin)
    lon0 = box[2] + np.mod(b[2] - box[2] + 180.0, 360.0) - 180.0
    if b[0] >= box[0] and b[1] <= box[1] and lon0 >= box[2] and lon0 + (b[3] - b[2]) <= box[3]:
        return
    raise InputError(f"a {gc.map_resolution_arcmin:g}' map product made from the truth needs {what} to reach "
                     f"{product_margin_km(gc.map_resolution_arcmin):.0f} km beyond the route on every side (lat "
                     f"{b[0]:.3f}..{b[1]:.3f}, lon {b[2]:.3f}..{b[3]:.3f} deg; it covers lat {box[0]:.4f}.."
                     f"{box[1]:.4f}, lon {box[2]:.4f}..{box[3]:.4f} deg): move the route or use a larger map",
                     file=source, key=key)


@functools.lru_cache(maxsize=4)
def _truth(area_path: str, deflections: bool = True, single: bool = False) -> xr.Dataset:
    """Synthesized truth of an area (cached: sweeps reuse it across runs in one process); without `deflections`, dg
    alone (the same array); `single`: its FFTs in single precision (`field.synthesize_truth`)."""
    from rapins_grav.gravity.field import synthesize_truth

    return synthesize_truth(load_area(area_path), deflections=deflections, single=single)


@functools.lru_cache(maxsize=8)
def _map_noiseless(area_path: str, resolution_arcmin: float) -> xr.Dataset:
    from rapins_grav.gravity.maps import make_map

    return make_map(_truth(area_path), resolution_arcmin=resolution_arcmin, map_error_mgal=0.0, seed=0)


def _area_environment(gc: GravityConfig, map_seed: int, source: str = "", map_only: bool = False
                      ) -> GravityEnvironment:
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.gravity.maps import make_map

    truth = _truth(gc.area, deflections=not map_only, single=map_only)
    mp = make_map(truth, resolution_arcmin=gc.map_resolution_arcmin, map_error_mgal=gc.map_error_mgal,
                  map_error_corr_km=gc.map_error_corr_km, seed=map_seed)
    name = Path(gc.area).stem
    desc = f"area {name}, map {gc.map_resolution_arcmin:g}' with {gc.map_error_mgal:g} mGal error"
    if gc.map_posterior_file is not None:   # the navigator's map is a previous run's posterior; the truth stays
        from rapins_grav.gravity.posterior_map import apply_posterior

        mp = apply_posterior(mp, gc.map_posterior_file, gc.map_posterior_solver, name, gc.map_error_mgal,
                             source or gc.area)
        desc += f", corrected by the {gc.map_posterior_solver} posterior {Path(gc.map_posterior_file).name}"
    # sampler names are the `file` of out-of-area errors: name the area file
    tdg = MapSampler.from_dataarray(truth["dg"], name=f"{gc.area} (truth field)")
    txi = teta = None
    if gc.deflections and not map_only:
        txi = MapSampler.from_dataarray(truth["xi"], name=f"{gc.area} (truth deflections)")
        teta = MapSampler.from_dataarray(truth["eta"], name=f"{gc.area} (truth deflections)")
    ms = MapSampler.from_dataarray(mp["dg"], name=f"{gc.area} ({gc.map_resolution_arcmin:g}' map)")
    sig = math.sqrt(gc.map_error_mgal ** 2 + float(mp.attrs.get("interp_error_mgal", 0.0)) ** 2
                    + float(mp.attrs.get("omission_error_mgal", 0.0)) ** 2)
    return GravityEnvironment(tdg, txi, teta, mp, ms, sig, desc, None, {"kind": "area", "area": name})


def build_environment(gc: GravityConfig, map_seed: int, source: str, *, track=None, residual_seed=None,
                      map_only: bool = False) -> GravityEnvironment:
    """The truth and the map of a run.

    Parameters
    ----------
    gc : GravityConfig
        The run's gravity configuration.
    map_seed : int
        The seed of the map error's realization.
    source : str
        The scenario file an error names.
    track : tuple of 3 arrays, optional
        (lat rad, lon rad, time s) of the true route: a real grid's residual is made over its corridor, and a real grid
        must cover it.
    residual_seed : int, optional
        The seed of a real grid's residual.
    map_only : bool, optional
        What a bound reads (`mission.predict`): the same map and truth anomaly, no deflections (an area's truth is
        then synthesized without them, its FFTs in single precision: the same realization to single-precision
        rounding, `field.synthesize_truth`). No effect on a real grid or model.

    Returns
    -------
    GravityEnvironment
        The run's truth samplers and map (`gravity.real_environment` makes a real grid's or model's).

    Raises
    ------
    InputError
        Naming gravity.map_file or gravity.model_region_deg when a real grid does not cover the route.
    """
    if gc.area is not None:
        return _area_environment(gc, map_seed, source, map_only)
    from rapins_grav.gravity.real_environment import real_environment

    return real_environment(gc, map_seed, source, track, residual_seed)
