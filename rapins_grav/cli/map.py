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

This module registers the sub-commands; their handlers are `cli.map_make`, `cli.map_show` and `cli.map_inspect`.
"""

from __future__ import annotations

import argparse

from rapins_grav.cli.map_inspect import cmd_info, cmd_information, cmd_sample
from rapins_grav.cli.map_make import cmd_make
from rapins_grav.cli.map_show import cmd_show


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
