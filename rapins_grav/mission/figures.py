"""Figures of a run, in the manner of the seed paper's Figs. 2-5 (hours on the x axis)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rapins_grav.mission.outputs import atomic_path_write  # noqa: E402


def save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as PNG atomically and close it."""
    atomic_path_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path


def attitude_figure(ds, title: str, path: Path) -> Path:
    """Pitch and roll errors (arcsec) and azimuth error (arcmin) against hours (paper Figs. 2 and 4)."""
    t = ds["time"].values / 3600.0
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for a, name, lab, unit in ((ax[0], "err_pitch", "pitch error", "arcsec"), (ax[1], "err_roll", "roll error",
                                                                           "arcsec"),
                               (ax[2], "err_azimuth", "azimuth error", "arcmin")):
        a.plot(t, ds[name].values, lw=0.9)
        a.set_ylabel(f"{lab} ({unit})")
        a.grid(alpha=0.3)
    ax[2].set_xlabel("time (h)")
    ax[0].set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def position_figure(ds, title: str, path: Path) -> Path:
    """Latitude (north) and longitude (east) errors against hours (paper Figs. 3 and 5); km or m as fits."""
    t = ds["time"].values / 3600.0
    n, e = ds["err_north_ins"].values, ds["err_east_ins"].values
    big = np.nanmax(np.abs(np.concatenate([n, e]))) > 5000.0
    scale, unit = (1852.0, "nmi") if big else (1.0, "m")
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax[0].plot(t, n / scale, lw=0.9, label="INS")
    ax[1].plot(t, e / scale, lw=0.9, label="INS")
    for name, a in (("err_north_fused", ax[0]), ("err_east_fused", ax[1])):
        if name in ds:
            tf = ds["epoch_time"].values / 3600.0
            a.plot(tf, ds[name].values / scale, lw=0.9, label="fused (batch)")
            a.legend(loc="best", fontsize=8)
    ax[0].set_ylabel(f"latitude error ({unit})")
    ax[1].set_ylabel(f"longitude error ({unit})")
    ax[1].set_xlabel("time (h)")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def gravity_profile_figure(ds, title: str, path: Path) -> Path:
    """Truth, measured and map anomaly along the track, and the measurement error (mGal)."""
    tm = ds["meas_time"].values / 3600.0
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax[0].plot(ds["time"].values / 3600.0, ds["dg_true"].values, lw=0.8, label="truth at true position")
    ax[0].plot(tm, ds["dg_meas_m"].values, ".", ms=1.5, label="gravimeter (processed)")
    ax[0].plot(tm, ds["dg_map_ins_m"].values, lw=0.8, label="map at INS position")
    ax[0].set_ylabel("gravity anomaly (mGal)")
    ax[0].legend(fontsize=8, loc="best")
    ax[1].plot(tm, ds["dg_meas_m"].values - ds["dg_true_m"].values, lw=0.6, label="measured - truth")
    ax[1].plot(tm, ds["dg_map_true_m"].values - ds["dg_true_m"].values, lw=0.6, label="map - truth (true position)")
    ax[1].set_ylabel("error (mGal)")
    ax[1].set_xlabel("time (h)")
    ax[1].legend(fontsize=8, loc="best")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def run_figures(ds, summary: dict, out: Path) -> list[Path]:
    name = summary.get("scenario", "run")
    paths = [attitude_figure(ds, f"{name}: platform attitude errors", out / "attitude_errors.png"),
             position_figure(ds, f"{name}: position errors", out / "position_errors.png")]
    if "dg_meas_m" in ds:
        paths.append(gravity_profile_figure(ds, f"{name}: gravity along the track", out / "gravity_profile.png"))
    if "err_north_fused" in ds:
        from rapins_grav.mission import fusion_figures as ff
        paths += ff.fusion_figures(ds, summary, out)
    return paths
