"""The `map` command of the rapins-grav CLI: make, info, show, sample.

The main CLI calls `add_map_commands(sub)` with `sub = parser.add_subparsers(dest="command")` and dispatches with
`args.func(args)`; handlers return an exit status and raise InputError for bad input.

    rapins-grav map make SPEC.toml --resolution-arcmin R --out MAP.nc [--truth-out TRUTH.nc]
                         [--map-error-mgal S] [--map-error-corr-km L] [--seed N]
    rapins-grav map make --model egm96|egm2008 --region LAT0 LAT1 LON0 LON1 --spacing-arcmin S --out MAP.nc
                         [--quantity anomaly|disturbance] [--max-degree N] [--height-m H] [--workers W]
    rapins-grav map info MAP.nc
    rapins-grav map show MAP.nc [--track result.nc] [--clip-percentile P] --out MAP.png|.jpg|.pdf|.svg
    rapins-grav map sample MAP.nc --points PTS.csv          (CSV lat,lon in degrees -> CSV on stdout)
    rapins-grav map information MAP.nc [MAP.nc ...] --speed-m-s V [--scenario S.toml] [--window-km W]
                         --out INFO.nc [--png]              (mission.information; several maps side by side)

SPEC is an area TOML path or a preset name (maps/NAME.toml). Its optional [map] table gives defaults:
resolution_arcmin, map_error_mgal, map_error_corr_km, seed (the command-line options win).
With --model instead of SPEC the map is a global model's field on the ellipsoid (gravity.models): dg (the
quantity), xi, eta, geoid, with CF attributes naming the model, its degree and the quantity.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
import tomllib
from pathlib import Path

from rapins_grav.atomic import atomic_write
from rapins_grav.errors import InputError
from rapins_grav.files import check_output_file, check_readable, read_text
from rapins_grav.mission.config import check_seed
from rapins_grav.mission.palette import LABELS, PALETTE

_MAP_KEYS = {"resolution_arcmin", "map_error_mgal", "map_error_corr_km", "seed"}


def add_map_commands(subparsers) -> argparse.ArgumentParser:
    """Register `map` and its sub-commands on `subparsers` (from `parser.add_subparsers(dest="command")`)."""
    p = subparsers.add_parser("map", help="gravity anomaly map products: make, info, show, information, sample",
                              description="Make, inspect, plot and sample gravity anomaly map products.")
    msub = p.add_subparsers(dest="map_command", metavar="{make,info,show,information,sample}")
    p.set_defaults(func=lambda args: p.error("expected a sub-command: make, info, show, information or sample"))

    mk = msub.add_parser("make", help="make a map product from an area's truth, or a global model's grid")
    mk.add_argument("spec", metavar="SPEC", nargs="?", default=None,
                    help="area TOML file or preset name (maps/NAME.toml); or use --model")
    mk.add_argument("--model", default=None, help="global model instead of SPEC: egm96 (degree 360, gravitas) or "
                    "egm2008 (degree 120, brahe)")
    mk.add_argument("--region", nargs=4, type=float, default=None, metavar=("LAT0", "LAT1", "LON0", "LON1"),
                    help="model region, degrees")
    mk.add_argument("--spacing-arcmin", type=float, default=None, help="model grid spacing, arcmin")
    mk.add_argument("--quantity", default="anomaly", help="anomaly (free-air, default) or disturbance")
    mk.add_argument("--max-degree", type=int, default=None, help="truncation degree (default: the model's)")
    mk.add_argument("--height-m", type=float, default=0.0, help="ellipsoidal height of the grid, m (default 0)")
    mk.add_argument("--workers", type=int, default=None, help="with --model: processes (>= 1) for a first "
                    "coefficient recovery (default 2)")
    mk.add_argument("--resolution-arcmin", type=float, default=None,
                    help="node spacing of the map, arcmin (0.1..10); default: the spec's [map] table")
    mk.add_argument("--out", required=True, help="output map NetCDF")
    mk.add_argument("--truth-out", default=None, help="also write the truth field (dg, xi, eta) here")
    mk.add_argument("--map-error-mgal", type=float, default=None, help="map error sigma, mGal (default 0)")
    mk.add_argument("--map-error-corr-km", type=float, default=None, help="map error correlation length, km "
                    "(default 10)")
    mk.add_argument("--seed", type=int, default=None, help="map error seed, 0 <= seed < 2**63 (default 0)")
    mk.set_defaults(func=cmd_make)

    inf = msub.add_parser("info", help="print size, extent, spacing, statistics and attributes of a grid")
    _grid_arguments(inf)
    inf.set_defaults(func=cmd_info)

    sh = msub.add_parser("show", help="plot the anomaly (and a track) to an image (PNG, JPEG, PDF or SVG)")
    sh.add_argument("map", metavar="MAP.nc", help=_MAP_HELP)
    sh.add_argument("--track", default=None, help="result.nc with lat_true/lon_true (lat_ins/lon_ins, "
                    "lat_batch/lon_batch if present)")
    sh.add_argument("--out", required=True, help="output image; its suffix gives the format: .png, .jpg/.jpeg "
                    "(needs Pillow), .pdf or .svg")
    _grid_arguments(sh, positional=False)
    sh.add_argument("--clip-percentile", type=float, default=99.5, metavar="P",
                    help="colour limits at +-the P-th percentile of |value| (default 99.5; 100: no clipping); values "
                         "beyond are shown by the colour bar's extend arrows and the stated data range")
    sh.set_defaults(func=cmd_show)

    im = msub.add_parser("information", help="Fisher information per km of track and the classical suitability "
                         "statistics of one or more maps (several: e.g. one area at several resolutions)")
    im.add_argument("maps", metavar="MAP.nc", nargs="+", help="map NetCDF file(s), e.g. from `map make`")
    im.add_argument("--speed-m-s", type=float, required=True, help="vehicle speed, m/s (> 0)")
    im.add_argument("--scenario", default=None, help="scenario TOML for the gravimeter and the fusion settings "
                    "(default: GravimeterConfig() and FusionConfig() defaults)")
    im.add_argument("--window-km", type=float, default=20.0, help="moving window of the statistics, km")
    im.add_argument("--out", required=True, help="output NetCDF (several maps: one group per map)")
    im.add_argument("--png", action="store_true", help="also write the figure next to --out (.png)")
    im.set_defaults(func=cmd_information)

    sa = msub.add_parser("sample", help="interpolate the map (value and gradient) at points from a CSV")
    sa.add_argument("map", metavar="MAP.nc", help=_MAP_HELP)
    sa.add_argument("--points", required=True, help="CSV with columns lat, lon in degrees")
    sa.add_argument("--outside", choices=("raise", "flag"), default="raise",
                    help="points outside the map: error (default) or NaN")
    _grid_arguments(sa, positional=False)
    sa.set_defaults(func=cmd_sample)
    return p


_MAP_HELP = "map product or gravity grid (NetCDF: COARDS/CF, GMT .grd/.nc)"


def _grid_arguments(parser, positional: bool = True) -> None:
    """MAP.nc (if `positional`), --variable and --grid-units: how a grid file is read."""
    if positional:
        parser.add_argument("map", metavar="MAP.nc", help=_MAP_HELP)
    parser.add_argument("--variable", default=None, help="grid variable to read if the file holds several "
                        "(default: dg, or the only 2-D variable)")
    parser.add_argument("--grid-units", default=None, help="units to assume if the variable has no units attribute "
                        "(mGal, m/s^2, um/s^2 or gu); never overrides the file")


def _finite(value, key: str, file: str | None = None, positive: bool = False, nonneg: bool = False):
    """A finite number (> 0 if `positive`, >= 0 if `nonneg`) or InputError naming `key`."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0) or (nonneg and value < 0):
        want = "a positive" if positive else ("a non-negative" if nonneg else "a")
        raise InputError(f"expected {want} finite number, got {value!r}", file=file, key=key)
    return float(value)


# --- make ---------------------------------------------------------------------------------------------------------

def _load_spec(spec: str):
    """(AreaSpec, [map] table) from a preset name or TOML path. The [map] table is taken out before the area is
    validated, so area files may carry map defaults."""
    from rapins_grav.gravity import area as area_mod

    path = area_mod.resolve_area_path(spec)
    if not path.is_file():
        return area_mod.load_area(spec), {}   # load_area raises the InputError listing the presets
    try:
        data = tomllib.loads(read_text(path, "area TOML file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"is not valid TOML ({exc}).", file=str(path)) from None
    map_table = data.pop("map", {})
    if not isinstance(map_table, dict):
        raise InputError("expected a table.", file=str(path), key="map")
    for k, v in map_table.items():
        if k not in _MAP_KEYS:
            raise InputError(f"is not a known key (allowed: {', '.join(sorted(_MAP_KEYS))}).", file=str(path),
                             key=f"map.{k}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (k == "seed" and not isinstance(v, int)):
            raise InputError(f"expected {'an integer' if k == 'seed' else 'a number'}, got {v!r}.",
                             file=str(path), key=f"map.{k}")
        if k == "seed":
            check_seed(v, "map.seed", str(path))
        else:
            _finite(v, f"map.{k}", str(path), positive=k != "map_error_mgal", nonneg=True)
    area = area_mod.area_from_dict(data, source=str(path), default_name=path.stem)
    return area, map_table


def cmd_make_model(args) -> int:
    """`map make --model ...`: a model grid, validated before anything is computed or written."""
    import time

    from rapins_grav.gravity import models

    if args.spec is not None:
        raise InputError("give either SPEC (an area) or --model, not both", key="--model")
    for opt, v in (("--resolution-arcmin", args.resolution_arcmin), ("--truth-out", args.truth_out),
                   ("--map-error-mgal", args.map_error_mgal), ("--map-error-corr-km", args.map_error_corr_km),
                   ("--seed", args.seed)):
        if v is not None:
            raise InputError("applies to an area's map product (SPEC), not to --model", key=opt)
    for opt, v in (("--region", args.region), ("--spacing-arcmin", args.spacing_arcmin)):
        if v is None:
            raise InputError("is required with --model", key=opt)
    keys = {"model": "--model", "region_deg": "--region", "spacing_arcmin": "--spacing-arcmin",
            "quantity": "--quantity", "max_degree": "--max-degree", "height_m": "--height-m"}
    req = models.GridRequest(args.model, tuple(args.region), args.spacing_arcmin, args.quantity, args.max_degree,
                             args.height_m).resolved(keys=keys)
    models.provider_version(models.MODELS[req.model])
    check_output_file(args.out, "--out")
    out = Path(args.out)
    t0 = time.perf_counter()
    ds = models.model_grid(req, workers=args.workers, progress=True)
    models.write_model_grid(ds, out)
    v = ds["dg"].values
    print(f"wrote {out}: {ds.sizes['lat']} x {ds.sizes['lon']} nodes at {req.spacing_arcmin:g}', "
          f"{ds.attrs['model_title']} to degree {req.max_degree}, {req.quantity} on the ellipsoid"
          f"{'' if req.height_m == 0 else f' + {req.height_m:g} m'}: mean {v.mean():.2f}, std {v.std():.2f}, "
          f"min {v.min():.1f}, max {v.max():.1f} mGal; interpolation error {ds.attrs['interp_error_mgal']:.3g} "
          f"mGal; {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_make(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise InputError(f"expected a positive number of worker processes, got {args.workers}", key="--workers")
    if args.model is not None:
        return cmd_make_model(args)
    for opt, v in (("--region", args.region), ("--spacing-arcmin", args.spacing_arcmin),
                   ("--max-degree", args.max_degree), ("--workers", args.workers)):
        if v is not None:
            raise InputError("applies to --model only", key=opt)
    if args.spec is None:
        raise InputError("give SPEC (an area TOML or preset name) or --model", key="SPEC")
    _finite(args.resolution_arcmin, "--resolution-arcmin", positive=True)
    _finite(args.map_error_mgal, "--map-error-mgal", nonneg=True)
    _finite(args.map_error_corr_km, "--map-error-corr-km", positive=True)
    if args.seed is not None:
        check_seed(args.seed, "--seed")
    check_output_file(args.out, "--out")
    if args.truth_out:
        check_output_file(args.truth_out, "--truth-out")
        if Path(args.truth_out).resolve() == Path(args.out).resolve():
            raise InputError("is the same file as --out", file=args.truth_out, key="--truth-out")
    area, mt = _load_spec(args.spec)
    res = args.resolution_arcmin if args.resolution_arcmin is not None else mt.get("resolution_arcmin")
    if res is None:
        raise InputError("no map resolution: pass --resolution-arcmin or set [map] resolution_arcmin",
                         file=area.source, key="map.resolution_arcmin")
    err = args.map_error_mgal if args.map_error_mgal is not None else float(mt.get("map_error_mgal", 0.0))
    corr = args.map_error_corr_km if args.map_error_corr_km is not None else float(mt.get("map_error_corr_km", 10.0))
    seed = args.seed if args.seed is not None else int(mt.get("seed", 0))
    from rapins_grav.gravity.field import synthesize_truth
    from rapins_grav.gravity.maps import make_map, write_maps

    truth = synthesize_truth(area)
    m = make_map(truth, resolution_arcmin=float(res), map_error_mgal=float(err), map_error_corr_km=float(corr),
                 seed=int(seed))
    write_maps([(m, args.out)] + ([(truth, args.truth_out)] if args.truth_out else []))  # all or none
    print(f"wrote {args.out}: {m.sizes['lat']} x {m.sizes['lon']} nodes at {float(res):g}', "
          f"lat {float(m.lat[0]):.4f}..{float(m.lat[-1]):.4f}, lon {float(m.lon[0]):.4f}..{float(m.lon[-1]):.4f} deg, "
          f"map error {err:g} mGal / {corr:g} km, interp error {m.attrs['interp_error_mgal']:.3f} mGal")
    if args.truth_out:
        print(f"wrote {args.truth_out}: truth {truth.sizes['lat']} x {truth.sizes['lon']} nodes")
    return 0


# --- info ---------------------------------------------------------------------------------------------------------

def _read(args):
    check_readable(args.map, "gravity grid (NetCDF)")   # before importing xarray: a missing file is refused at once
    from rapins_grav.gravity.maps import read_map

    return read_map(args.map, variable=args.variable, units=args.grid_units)


def cmd_info(args) -> int:
    import numpy as np

    from rapins_grav.ins.earth import radii

    ds = _read(args)
    dg = ds["dg"]
    lat = dg["lat"].values
    lon = dg["lon"].values
    dlat = (lat[-1] - lat[0]) / (lat.size - 1)
    dlon = (lon[-1] - lon[0]) / (lon.size - 1)
    lat0 = math.radians(0.5 * (lat[0] + lat[-1]))
    r_m, r_n = radii(lat0)
    v = dg.values
    fin = np.isfinite(v)
    out = [f"file        {args.map}",
           f"variable    {ds.attrs.get('source_variable', 'dg')} (mGal)",
           f"size        {lat.size} lat x {lon.size} lon nodes ({ds.attrs.get('registration', 'gridline')} "
           f"registration)",
           f"extent      lat {lat[0]:.6f} .. {lat[-1]:.6f} deg, lon {lon[0]:.6f} .. {lon[-1]:.6f} deg",
           f"spacing     {dlat * 60:.6g}' lat x {dlon * 60:.6g}' lon = {math.radians(dlat) * r_m / 1e3:.4g} km x "
           f"{math.radians(dlon) * r_n * math.cos(lat0) / 1e3:.4g} km at {math.degrees(lat0):.3f} deg"]
    if fin.any():
        w = v[fin]
        out.append(f"statistics  min {w.min():.3f}, max {w.max():.3f}, mean {w.mean():.3f}, std {w.std():.3f} mGal; "
                   f"{int((~fin).sum())} NaN of {v.size}")
    else:
        out.append(f"statistics  all {v.size} values are NaN")
    skip = {"source_file", "source_variable", "registration", "units", "long_name", "standard_name"}
    for k, val in ds.attrs.items():
        if k not in skip:
            out.append(f"attr        {k} = {val}")
    print("\n".join(out))
    return 0


# --- show ---------------------------------------------------------------------------------------------------------

def _track_deg(ds, name: str):
    import numpy as np

    v = ds[name]
    a = np.asarray(v.values, dtype=float)
    u = str(v.attrs.get("units", "")).lower()
    if u.startswith("rad"):
        return np.degrees(a)
    if u.startswith("deg") or u == "":
        return a
    raise InputError(f"variable '{name}' has units '{v.attrs.get('units')}', expected degrees or radians")


def _nice_km(x: float) -> float:
    e = 10 ** math.floor(math.log10(x))
    for m in (5, 2, 1):
        if m * e <= x:
            return m * e
    return e


def _colour_limits(v: np.ndarray, percentile: float):
    """(symmetric limit, matplotlib `extend`, data min, data max) for the diverging colour scale: the limit is the
    `percentile`-th percentile of |v|; `extend` says on which side values lie beyond it."""
    import numpy as np

    fin = v[np.isfinite(v)]
    if fin.size == 0:
        return 1.0, "neither", math.nan, math.nan
    lim = float(np.percentile(np.abs(fin), percentile)) or 1.0
    lo, hi = float(fin.min()) < -lim, float(fin.max()) > lim
    extend = {(True, True): "both", (True, False): "min", (False, True): "max"}.get((lo, hi), "neither")
    return lim, extend, float(fin.min()), float(fin.max())


def _variable_label(ds, args) -> str:
    """The plotted variable's own name and long name (e.g. "dg: gravity anomaly (map product)")."""
    name = ds.attrs.get("source_variable") or args.variable or "dg"
    long = ds["dg"].attrs.get("long_name") or ds.attrs.get("long_name")
    return f"{name}: {long}" if long and long != name else str(name)


def _title(ds, path: str) -> str:
    """File name, then what the grid is: the model or area it was made from and its resolution, when recorded."""
    a = ds.attrs
    what = []
    for key in ("model", "provenance_area", "area"):
        if a.get(key) not in (None, "", "unknown"):
            what.append(("model " if key == "model" else "area ") + str(a[key]))
            break
    if a.get("resolution_arcmin") is not None:
        what.append(f"{float(a['resolution_arcmin']):g}' map")
    if a.get("map_error_mgal") is not None:
        what.append(f"map error {float(a['map_error_mgal']):g} mGal")
    return Path(path).name + ("\n" + ", ".join(what) if what else "")


# --out suffix -> matplotlib format; JPEG needs Pillow (matplotlib writes it through Pillow)
_SHOW_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".pdf": "pdf", ".svg": "svg"}


def _show_format(out: str) -> str:
    """The image format of `map show --out` from its suffix; InputError for any other suffix, or a JPEG without
    Pillow."""
    suffix = Path(out).suffix.lower()
    fmt = _SHOW_FORMATS.get(suffix)
    if fmt is None:
        raise InputError(f"expected a file name ending in {', '.join(_SHOW_FORMATS)} (the image format), got "
                         f"{suffix or 'no suffix'}", file=out, key="--out")
    if fmt == "jpeg":
        import importlib.util

        if importlib.util.find_spec("PIL") is None:
            raise InputError("a JPEG needs Pillow (pip install pillow), which is not installed; use a .png name",
                             file=out, key="--out")
    return fmt


def _track_warning(track: str, la, lo, lat, lon, r_attrs: dict, map_attrs: dict) -> str | None:
    """One line if the true track (la, lo, degrees, lo already in the map's longitude range) lies off the map
    (lat, lon node axes) wholly or in part, or the run was made on another area than the map's; else None."""
    import numpy as np

    fin = np.isfinite(la) & np.isfinite(lo)
    inside = fin & (la >= lat[0]) & (la <= lat[-1]) & (lo >= lon[0]) & (lo <= lon[-1])
    msgs = []
    if fin.any() and not inside.any():
        msgs.append(f"the track lies entirely off the map (track lat {np.nanmin(la):.3f}..{np.nanmax(la):.3f}, lon "
                    f"{np.nanmin(lo):.3f}..{np.nanmax(lo):.3f} deg; map lat {lat[0]:.3f}..{lat[-1]:.3f}, lon "
                    f"{lon[0]:.3f}..{lon[-1]:.3f} deg)")
    elif fin.any() and not inside[fin].all():
        msgs.append(f"{100.0 * (1.0 - inside[fin].mean()):.1f} % of the track lies outside the map (map lat "
                    f"{lat[0]:.3f}..{lat[-1]:.3f}, lon {lon[0]:.3f}..{lon[-1]:.3f} deg)")
    run_area = None
    text = r_attrs.get("configuration_toml")
    if isinstance(text, str):
        try:
            run_area = tomllib.loads(text).get("gravity", {}).get("area")
        except tomllib.TOMLDecodeError:
            run_area = None
    map_area = map_attrs.get("provenance_area") or map_attrs.get("area")
    if isinstance(run_area, str) and map_area not in (None, "", "unknown") and Path(run_area).stem != str(map_area):
        msgs.append(f"the run was made on area {Path(run_area).stem}, the map is of area {map_area}")
    if not msgs:
        return None
    return f"rapins-grav: warning: {track}: " + "; ".join(msgs) + " (plotted as it is)"


def _read_tracks(track: str, lat, lon, map_attrs) -> list:
    """The tracks of result file `track` to draw over the map (node axes lat, lon, degrees): [(lat, lon, label,
    style)], the true track first, longitudes into the map's range; warns (stderr, one line) of a track off the map
    or from another area's run."""
    import numpy as np
    import xarray as xr

    try:
        with xr.open_dataset(track, decode_times=False) as r:
            r = r.load()
    except Exception as exc:  # noqa: BLE001
        raise InputError(f"cannot be read as NetCDF ({type(exc).__name__})", file=track) from None
    if "lat_true" not in r or "lon_true" not in r:
        raise InputError("has no variables lat_true/lon_true", file=track)
    tracks = []
    for tag, label, style in (("true", LABELS["truth"], dict(color=PALETTE["truth"], lw=1.6)),
                              ("ins", LABELS["ins"], dict(color=PALETTE["ins"], lw=1.0, ls="--")),
                              ("batch", LABELS["batch"], dict(color=PALETTE["batch"], lw=1.2))):
        if f"lat_{tag}" in r and f"lon_{tag}" in r:
            try:
                la, lo = _track_deg(r, f"lat_{tag}"), _track_deg(r, f"lon_{tag}")
            except InputError as exc:
                raise InputError(str(exc), file=track) from None
            lo = lon[0] + np.mod(lo - lon[0] + 180.0, 360.0) - 180.0  # into the map's longitude range
            tracks.append((la, lo, label, style))
    warning = _track_warning(track, tracks[0][0], tracks[0][1], lat, lon, dict(r.attrs), dict(map_attrs))
    if warning:
        print(warning, file=sys.stderr)
    return tracks


def cmd_show(args) -> int:
    import numpy as np

    from rapins_grav.ins.earth import radii

    check_output_file(args.out, "--out")
    fmt = _show_format(args.out)
    check_readable(args.map, "gravity grid (NetCDF)")
    if args.track:
        check_readable(args.track, "result NetCDF (the track)")
    if not 50.0 <= args.clip_percentile <= 100.0:
        raise InputError(f"--clip-percentile {args.clip_percentile:g} is outside 50..100")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = _read(args)
    dg = ds["dg"]
    lat = dg["lat"].values
    lon = dg["lon"].values
    lat0 = 0.5 * (lat[0] + lat[-1])
    tracks = _read_tracks(args.track, lat, lon, ds.attrs) if args.track else []

    fig, ax = plt.subplots(figsize=(7.5, 6.0), dpi=120)
    v = dg.values
    lim, extend, vmin, vmax = _colour_limits(v, args.clip_percentile)
    dlat = (lat[-1] - lat[0]) / (lat.size - 1)
    dlon = (lon[-1] - lon[0]) / (lon.size - 1)
    im = ax.imshow(v, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="nearest",
                   extent=(lon[0] - dlon / 2, lon[-1] + dlon / 2, lat[0] - dlat / 2, lat[-1] + dlat / 2))
    ax.set_aspect(1.0 / math.cos(math.radians(lat0)))
    clip = (f"colours at ±{lim:.1f} (P{args.clip_percentile:g} of |value|)" if args.clip_percentile < 100
            else f"colours at ±{lim:.1f} (full range)")
    fig.colorbar(im, ax=ax, shrink=0.85, extend=extend,
                 label=f"{_variable_label(ds, args)} [mGal]\n{clip}; data {vmin:.1f} .. {vmax:.1f}")
    for la, lo, label, style in tracks:
        ax.plot(lo, la, label=label, **style)
    for la, lo, label, style in tracks[:1]:   # start and end markers of the true track
        ax.plot(lo[0], la[0], "o", color=PALETTE["truth"], ms=6, label="start")
        ax.plot(lo[-1], la[-1], "s", color=PALETTE["truth"], mfc="w", ms=6, label="end")
    if tracks:
        ax.legend(loc="upper right", fontsize=8)
    # km scale bar, bottom left, at the map's centre latitude
    r_m, r_n = radii(math.radians(lat0))
    km_per_deg_lon = math.radians(1.0) * r_n * math.cos(math.radians(lat0)) / 1e3
    width_km = (lon[-1] - lon[0]) * km_per_deg_lon
    bar_km = _nice_km(width_km / 5.0)
    x0 = lon[0] + 0.05 * (lon[-1] - lon[0])
    y0 = lat[0] + 0.06 * (lat[-1] - lat[0])
    ax.plot([x0, x0 + bar_km / km_per_deg_lon], [y0, y0], color="k", lw=3, solid_capstyle="butt")
    ax.text(x0 + 0.5 * bar_km / km_per_deg_lon, y0 + 0.015 * (lat[-1] - lat[0]), f"{bar_km:g} km",
            ha="center", va="bottom", fontsize=9,
            bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=1))
    ax.set_xlabel("longitude [deg]")
    ax.set_ylabel("latitude [deg]")
    res = ds.attrs.get("resolution_arcmin")
    if "model_title" in ds.attrs:      # a model grid (gravity.models): say which field it is
        ax.set_title(f"{Path(args.map).name}\n{ds.attrs['model_title']} to degree {ds.attrs.get('max_degree')}: "
                     f"{ds.attrs.get('quantity')} on the ellipsoid ({float(res):g}' grid)", fontsize=10)
    else:
        ax.set_title(_title(ds, args.map), fontsize=10)
    fig.tight_layout()
    out = Path(args.out)
    try:
        atomic_write(out, lambda tmp: fig.savefig(tmp, format=fmt))
    finally:
        plt.close(fig)
    print(f"wrote {out}")
    return 0


# --- information ----------------------------------------------------------------------------------------------

def cmd_information(args) -> int:
    import numpy as np

    from rapins_grav.mission.config import load_scenario

    from rapins_grav.mission.scenario import parse_scenario

    scenario = parse_scenario(load_scenario(args.scenario)) if args.scenario else None
    out = Path(args.out)
    if out.suffix.lower() == ".png":
        raise InputError("expected a NetCDF name for --out (the figure goes next to it with --png)", key="--out")
    check_output_file(out, "--out")
    for path in args.maps:
        check_readable(path, "map NetCDF")
    from rapins_grav.mission.information import check_speed, information_dataset, read_map_file   # heavy: after
    from rapins_grav.mission.information_figures import information_figure                          # the checks

    check_speed(args.speed_m_s)
    items = []
    for path in args.maps:
        ds = read_map_file(path)
        items.append((Path(path).stem, information_dataset(ds, speed_m_s=args.speed_m_s, scenario=scenario,
                                                           window_km=args.window_km, map_name=path)))
    enc = lambda d: {v: {"zlib": True, "complevel": 1, "dtype": "float32"} for v in d.data_vars}
    if len(items) == 1:
        atomic_write(out, lambda tmp: items[0][1].to_netcdf(tmp, engine="netcdf4", encoding=enc(items[0][1])))
    else:
        names = _unique([n for n, _ in items])

        def write(tmp):
            for k, (name, d) in enumerate(zip(names, (d for _, d in items))):
                d.to_netcdf(tmp, mode="w" if k == 0 else "a", group=name, engine="netcdf4", encoding=enc(d))
        atomic_write(out, write)
    print(f"wrote {out}" + (f" (groups {', '.join(_unique([n for n, _ in items]))})" if len(items) > 1 else ""))
    for name, d in items:
        tr = d["info_trace"].values
        print(f"  {name}: information per km of track median {np.nanmedian(tr):.3g} m^-2 (10-90 % "
              f"{np.nanpercentile(tr, 10):.3g}..{np.nanpercentile(tr, 90):.3g}); white noise "
              f"{d.attrs['white_sigma_mgal']:.2f} mGal per {d.attrs['measurement_interval_s']:g} s, map error "
              f"{d.attrs['map_error_sigma_mgal']:.2f} mGal ({d.attrs['map_error_model']})")
    if args.png:
        png = out.with_suffix(".png")
        information_figure(items, png)
        print(f"wrote {png}")
    return 0


def _unique(names):
    seen, out = {}, []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


# --- sample -------------------------------------------------------------------------------------------------------

def _read_points(path: str):
    import numpy as np

    text = read_text(path, "CSV with columns lat, lon (degrees)")
    lines = text.splitlines()
    rows = list(csv.reader(line for line in lines if line.strip() and not line.lstrip().startswith("#")))
    if not rows:
        raise InputError("is empty, expected a CSV header with columns lat, lon (degrees)", file=path)
    header = [h.strip().lower() for h in rows[0]]
    names = {"lat": ("lat", "lat_deg", "latitude"), "lon": ("lon", "lon_deg", "longitude", "long")}
    idx = {}
    for key, aliases in names.items():
        hit = [i for i, h in enumerate(header) if h in aliases]
        if not hit:
            raise InputError(f"has no '{key}' column in its header {rows[0]}", file=path, key=key)
        idx[key] = hit[0]
    lat, lon = [], []
    for n, row in enumerate(rows[1:], start=2):
        try:
            lat.append(float(row[idx["lat"]]))
            lon.append(float(row[idx["lon"]]))
        except (ValueError, IndexError):
            raise InputError(f"line {n} has no numeric lat, lon: {row}", file=path) from None
        if not (math.isfinite(lat[-1]) and math.isfinite(lon[-1])):
            raise InputError(f"line {n} has a non-finite lat, lon: {row}", file=path)
    return np.asarray(lat), np.asarray(lon)


def cmd_sample(args) -> int:
    import numpy as np

    check_readable(args.map, "gravity grid (NetCDF)")
    lat, lon = _read_points(args.points)     # the text checks before the grid's imports
    from rapins_grav.gravity.interp import MapSampler

    ds = _read(args)
    s = MapSampler.from_dataarray(ds["dg"], name=args.map)
    res = s.sample(np.radians(lat), np.radians(lon), outside=args.outside)
    buf = io.StringIO()
    table = np.column_stack([lat, lon, res.value, res.d_dnorth_per_km, res.d_deast_per_km])
    np.savetxt(buf, table, delimiter=",", fmt=["%.8f", "%.8f", "%.6f", "%.6f", "%.6f"],
               header="lat,lon,dg_mgal,ddg_dnorth_mgal_per_km,ddg_deast_mgal_per_km", comments="")
    sys.stdout.write(buf.getvalue())
    return 0
