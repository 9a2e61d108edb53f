"""`rapins-grav map show`: a figure of a map with its scale bar, colour limits and, optionally, the tracks of
result.nc files; see `cli.map`."""

from __future__ import annotations

import math
import sys
import tomllib
from pathlib import Path

from rapins_grav.atomic import atomic_write
from rapins_grav.errors import InputError
from rapins_grav.files import check_output_file, check_readable
from rapins_grav.mission.palette import LABELS, PALETTE
from rapins_grav.cli.map_inspect import _read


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
