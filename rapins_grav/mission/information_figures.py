"""Figures of information maps, predictions and planned routes (PNG, atomic; the palette of `mission.figures`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rapins_grav.mission.figures import PALETTE, plt, save_figure

ROWS = (("info_trace", "information [m$^{-2}$ km$^{-1}$]", "log"),
        ("std_mgal", "std [mGal]", "lin"),
        ("roughness_mgal", "roughness [mGal]", "lin"),
        ("mean_abs_gradient_mgal_per_km", "mean |grad| [mGal/km]", "lin"),
        ("correlation_length_km", "half-value distance [km]", "lin"))


def _extent(ds):
    lat, lon = ds["lat"].values, ds["lon"].values
    return (lon[0], lon[-1], lat[0], lat[-1]), 1.0 / math.cos(math.radians(0.5 * (lat[0] + lat[-1])))


def _image(ax, ds, var, scale, vmin, vmax, cmap="viridis"):
    from matplotlib.colors import LogNorm

    ext, aspect = _extent(ds)
    a = np.asarray(ds[var].values, float)
    norm = LogNorm(vmin=vmin, vmax=vmax) if scale == "log" else None
    kw = {} if scale == "log" else {"vmin": vmin, "vmax": vmax}
    im = ax.imshow(np.where(a > 0, a, np.nan) if scale == "log" else a, origin="lower", extent=ext, cmap=cmap,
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
    """One column per (label, information Dataset), rows: information trace and the classical statistics, each row
    on one colour scale (so maps of one area at several resolutions compare directly)."""
    n = len(items)
    fig, axes = plt.subplots(len(ROWS), n, figsize=(3.6 * n + 1.2, 2.9 * len(ROWS)), squeeze=False)
    dss = [d for _, d in items]
    for r, (var, label, scale) in enumerate(ROWS):
        lo, hi = _range(dss, var, scale)
        for c, (name, ds) in enumerate(items):
            ax = axes[r, c]
            im = _image(ax, ds, var, scale, lo, hi)
            if r == 0:
                res = ds.attrs.get("resolution_arcmin")
                ax.set_title(f"{name}" + (f"  ({float(res):g}')" if res is not None and np.isfinite(float(res))
                                          else ""), fontsize=9)
            if c == 0:
                ax.set_ylabel("lat [deg]")
            if r == len(ROWS) - 1:
                ax.set_xlabel("lon [deg]")
            ax.tick_params(labelsize=7)
        fig.colorbar(im, ax=list(axes[r]), shrink=0.85, label=label)
    return save_figure(fig, Path(path))


def prediction_figure(pred, path: Path) -> Path:
    """Predicted horizontal sigma against time (filtering and smoothing PCRB) beside the information map of the
    route's region with the route."""
    from rapins_grav.mission.information import information_dataset

    env = pred.internals["env"]
    lat, lon = np.degrees(pred.lat_rad), np.degrees(pred.lon_rad)
    margin = 0.3
    mp = env.map.sel(lat=slice(lat.min() - margin, lat.max() + margin), lon=slice(lon.min() - margin,
                                                                                   lon.max() + margin))
    info = information_dataset(mp, speed_m_s=float(np.mean(pred.internals["traj"].speed)), cfg=pred.cfg)
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1.3, 1]})
    t = pred.epoch_time_s / 3600.0
    a0.plot(t, pred.sigma_filtering_m, color=PALETTE["online"], label="filtering PCRB (online)")
    a0.plot(t, pred.sigma_smoothing_m, color=PALETTE["fused"], label="smoothing PCRB (batch)")
    a0.set_xlabel("time [h]")
    a0.set_ylabel("predicted horizontal sigma [m]")
    a0.set_ylim(bottom=0)
    a0.grid(alpha=0.3)
    a0.legend(fontsize=8)
    a0.set_title(f"{pred.cfg['name']}: predicted accuracy", fontsize=10)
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


def route_figure(info, routes, path: Path, title: str = "") -> Path:
    """The information map with routes: [(label, lat_deg, lon_deg, colour)]."""
    fig, ax = plt.subplots(figsize=(10, 5))
    lo, hi = _range([info], "info_trace", "log")
    im = _image(ax, info, "info_trace", "log", lo, hi)
    fig.colorbar(im, ax=ax, shrink=0.85, label="information [m$^{-2}$ km$^{-1}$]")
    for label, la, lo_, colour in routes:
        ax.plot(lo_, la, color=colour, lw=1.6, label=label)
        ax.plot(lo_[0], la[0], "o", color=colour, ms=5)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("lon [deg]")
    ax.set_ylabel("lat [deg]")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, Path(path))
