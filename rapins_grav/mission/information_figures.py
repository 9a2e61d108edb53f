"""Figures of information maps, predictions and planned routes (PNG, atomic; the palette of `mission.figures`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rapins_grav.mission import estimators
from rapins_grav.mission.figures import plt, save_figure

ROWS = (("info_trace", "information [m$^{-2}$ km$^{-1}$]", "log"),
        ("std_mgal", "std [mGal]", "lin"),
        ("roughness_mgal", "roughness [mGal]", "lin"),
        ("mean_abs_gradient_mgal_per_km", "mean |grad| [mGal/km]", "lin"),
        ("correlation_length_km", "half-value distance [km]", "lin"))


def _extent(ds):
    lat, lon = ds["lat"].values, ds["lon"].values
    return (lon[0], lon[-1], lat[0], lat[-1]), 1.0 / math.cos(math.radians(0.5 * (lat[0] + lat[-1])))


UNDEFINED_COLOUR = "0.8"          # cells where a statistic is undefined (NaN, or <= 0 on a log scale): light grey
UNDEFINED_NOTE = {"correlation_length_km": "grey: does not fall to 1/2 within the window",
                  "info_trace": "grey: no information (off the map)"}


def _image(ax, ds, var, scale, vmin, vmax, cmap="viridis"):
    from matplotlib import colormaps
    from matplotlib.colors import LogNorm

    ext, aspect = _extent(ds)
    a = np.asarray(ds[var].values, float)
    norm = LogNorm(vmin=vmin, vmax=vmax) if scale == "log" else None
    kw = {} if scale == "log" else {"vmin": vmin, "vmax": vmax}
    cm = colormaps[cmap].with_extremes(bad=UNDEFINED_COLOUR)
    im = ax.imshow(np.where(a > 0, a, np.nan) if scale == "log" else a, origin="lower", extent=ext, cmap=cm,
                   norm=norm, interpolation="nearest", **kw)
    ax.set_aspect(aspect)
    return im


def _range(dss, var, scale):
    """One colour range for several maps: from the smallest 1st to the largest 99th percentile among them."""
    lo, hi = [], []
    for d in dss:
        vals = np.asarray(d[var].values, float).ravel()
        vals = vals[np.isfinite(vals) & ((vals > 0) if scale == "log" else True)]
        if vals.size:
            lo.append(float(np.percentile(vals, 1)))
            hi.append(float(np.percentile(vals, 99)))
    if not lo:
        return (1e-12, 1.0) if scale == "log" else (0.0, 1.0)
    return min(lo), max(max(hi), min(lo) * (1 + 1e-9) + 1e-30)


def information_figure(items, path: Path) -> Path:
    """The information trace and the classical statistics of each (label, information Dataset). One map: a 2 x 3
    grid of the five panels and a note on what grey cells mean. Several maps: one column per map, one row per
    statistic, each row on one colour scale (so maps of one area at several resolutions compare directly). Cells
    where a statistic is undefined are grey and the panel says why (UNDEFINED_NOTE)."""
    n = len(items)
    dss = [d for _, d in items]
    window = dss[0].attrs.get("window_km")
    if n == 1:
        name, ds = items[0]
        fig, axes = plt.subplots(2, 3, figsize=(15, 8.6), squeeze=False)
        cells = [axes.flat[i] for i in range(len(ROWS))]
        for ax, (var, label, scale) in zip(cells, ROWS):
            lo, hi = _range(dss, var, scale)
            im = _image(ax, ds, var, scale, lo, hi)
            fig.colorbar(im, ax=ax, shrink=0.85, label=label)
            note = UNDEFINED_NOTE.get(var) if _has_undefined(ds, var, scale) else None
            ax.set_title(label.split(" [")[0] + (f"\n({note})" if note else ""), fontsize=9)
            ax.set_xlabel("lon [deg]")
            ax.set_ylabel("lat [deg]")
            ax.tick_params(labelsize=7)
        last = axes.flat[-1]
        last.axis("off")
        res = ds.attrs.get("resolution_arcmin")
        text = [f"map: {name}" + (f" ({float(res):g}')" if res is not None and np.isfinite(float(res)) else "")]
        if window is not None:
            text.append(f"statistics in a {float(window):g} km moving window")
        if "speed_m_s" in ds.attrs:
            text.append(f"information at {float(ds.attrs['speed_m_s']):g} m/s, white noise "
                        f"{float(ds.attrs.get('white_sigma_mgal', float('nan'))):.2f} mGal per measurement")
        text.append("grey cells: the statistic is undefined there (see the panel's title)")
        last.text(0.0, 0.9, "\n".join(text), va="top", fontsize=9, transform=last.transAxes)
        fig.tight_layout()
        return save_figure(fig, Path(path))
    fig, axes = plt.subplots(len(ROWS), n, figsize=(3.6 * n + 1.2, 2.9 * len(ROWS)), squeeze=False)
    for r, (var, label, scale) in enumerate(ROWS):
        lo, hi = _range(dss, var, scale)
        for c, (name, ds) in enumerate(items):
            ax = axes[r, c]
            im = _image(ax, ds, var, scale, lo, hi)
            note = UNDEFINED_NOTE.get(var) if _has_undefined(ds, var, scale) else None
            if r == 0:
                res = ds.attrs.get("resolution_arcmin")
                ax.set_title(f"{name}" + (f"  ({float(res):g}')" if res is not None and np.isfinite(float(res))
                                          else "") + (f"\n{note}" if note else ""), fontsize=9)
            elif note:
                ax.set_title(note, fontsize=7)
            if c == 0:
                ax.set_ylabel("lat [deg]")
            if r == len(ROWS) - 1:
                ax.set_xlabel("lon [deg]")
            ax.tick_params(labelsize=7)
        fig.colorbar(im, ax=list(axes[r]), shrink=0.85, label=label)
    return save_figure(fig, Path(path))


def _has_undefined(ds, var, scale) -> bool:
    a = np.asarray(ds[var].values, float)
    return bool((~np.isfinite(a)).any() or (scale == "log" and (a <= 0).any()))


def prediction_figure(pred, path: Path) -> Path:
    """Predicted horizontal sigma against time (filtering and smoothing PCRB) beside the information map of the
    route's region with the route."""
    from rapins_grav.mission.information import information_dataset

    env = pred.internals["env"]
    lat, lon = np.degrees(pred.lat_rad), np.degrees(pred.lon_rad)
    margin = 0.3
    mp = env.map.sel(lat=slice(lat.min() - margin, lat.max() + margin), lon=slice(lon.min() - margin,
                                                                                   lon.max() + margin))
    info = information_dataset(mp, speed_m_s=float(np.mean(pred.internals["traj"].speed)), scenario=pred.scenario)
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1.3, 1]})
    t = pred.epoch_time_s / 3600.0
    for kind, sigma in (("filtering", pred.sigma_filtering_m), ("smoothing", pred.sigma_smoothing_m)):
        e = estimators.bound_owner(kind)
        a0.plot(t, sigma, color=e.color, label=f"{kind} PCRB ({e.short_label})")
    a0.set_xlabel("time [h]")
    a0.set_ylabel("predicted horizontal sigma [m]")
    a0.set_ylim(bottom=0)
    a0.grid(alpha=0.3)
    a0.legend(fontsize=8)
    a0.set_title(f"{pred.scenario.name}: predicted accuracy", fontsize=10)
    lo, hi = _range([info], "info_trace", "log")
    im = _image(a1, info, "info_trace", "log", lo, hi)
    fig.colorbar(im, ax=a1, shrink=0.85, label="information [m$^{-2}$ km$^{-1}$]")
    a1.plot(lon, lat, color="w", lw=1.4)
    a1.plot(lon[0], lat[0], "o", color="w", ms=5)
    a1.set_xlabel("lon [deg]")
    a1.set_ylabel("lat [deg]")
    a1.set_title("information map and route", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, Path(path))


def route_window(routes, info, margin_deg: float = 0.25):
    """(lon_min, lon_max, lat_min, lat_max) of route.png: the routes' extent plus `margin_deg`, within the map."""
    lats = np.concatenate([np.asarray(r[1], float) for r in routes])
    lons = np.concatenate([np.asarray(r[2], float) for r in routes])
    lat, lon = info["lat"].values, info["lon"].values
    m_lon = margin_deg / math.cos(math.radians(float(np.mean(lats))))
    return (max(float(lons.min()) - m_lon, float(lon[0])), min(float(lons.max()) + m_lon, float(lon[-1])),
            max(float(lats.min()) - margin_deg, float(lat[0])), min(float(lats.max()) + margin_deg, float(lat[-1])))


def route_figure(info, routes, path: Path, title: str = "") -> Path:
    """The information map around the routes [(label, lat_deg, lon_deg, colour)] (the routes' extent plus a margin,
    the figure shaped to it), start (o) and goal (*) marked."""
    x0, x1, y0, y1 = route_window(routes, info)
    aspect = 1.0 / math.cos(math.radians(0.5 * (y0 + y1)))
    h_in = 6.0
    w_in = min(max(h_in * (x1 - x0) / max((y1 - y0) * aspect, 1e-9) + 2.2, 5.5), 14.0)
    fig, ax = plt.subplots(figsize=(w_in, h_in))
    sub = info.sel(lat=slice(y0, y1), lon=slice(x0, x1))
    lo, hi = _range([sub], "info_trace", "log")
    im = _image(ax, sub, "info_trace", "log", lo, hi)
    fig.colorbar(im, ax=ax, shrink=0.85, label="information [m$^{-2}$ km$^{-1}$]")
    for label, la, lo_, colour in routes:
        ax.plot(lo_, la, color=colour, lw=1.6, label=label)
    first = routes[0]
    ax.plot(first[2][0], first[1][0], "o", color="w", mec="k", ms=8, label="start", zorder=6)
    ax.plot(first[2][-1], first[1][-1], "*", color="gold", mec="k", ms=14, label="goal", zorder=6)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.legend(fontsize=8, loc="best")
    ax.set_xlabel("lon [deg]")
    ax.set_ylabel("lat [deg]")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, Path(path))
