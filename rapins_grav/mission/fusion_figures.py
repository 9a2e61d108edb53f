"""Figures of a fused run: the tracks over the map, and the fused position errors with their sigma and PCRB.

Reads only the run's Dataset (result.nc): `lat_true`/`lon_true`, `lat_ins`/`lon_ins` on `time`; the fusion
variables on `epoch_time` (see fusion.pipeline.run_fusion) and the stored map subset `map_dg(map_lat, map_lon)`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rapins_grav.mission.figures import save_figure as _save  # noqa: E402


def track_map_figure(ds, title: str, path: Path) -> Path:
    """Truth, INS and fused tracks (degrees) over the navigator's map anomaly (mGal)."""
    fig, ax = plt.subplots(figsize=(8, 6.5))
    if "map_dg" in ds:
        im = ax.pcolormesh(ds["map_lon"].values, ds["map_lat"].values, ds["map_dg"].values, cmap="RdBu_r",
                           shading="auto", rasterized=True)
        fig.colorbar(im, ax=ax, label="map gravity anomaly (mGal)", shrink=0.85)
    ax.plot(ds["lon_true"].values, ds["lat_true"].values, "k-", lw=1.2, label="truth")
    ax.plot(ds["lon_ins"].values, ds["lat_ins"].values, "-", color="tab:orange", lw=1.0, label="INS only")
    for name, style, lab in (("_online", dict(color="tab:green", lw=0.8, ls="--"), "fused, fixed-lag (online)"),
                             ("_fused", dict(color="m", lw=0.9), "fused, batch")):
        if "lat" + name in ds:
            ax.plot(ds["lon" + name].values, ds["lat" + name].values, label=lab, **style)
    ax.plot(ds["lon_true"].values[0], ds["lat_true"].values[0], "ko", ms=5)
    ax.set_xlabel("longitude (deg E)")
    ax.set_ylabel("latitude (deg N)")
    lat0 = float(np.nanmean(ds["lat_true"].values))
    ax.set_aspect(1.0 / np.cos(np.radians(lat0)))
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def fused_errors_figure(ds, summary: dict, title: str, path: Path) -> Path:
    """North and east position errors (m) against hours: INS only, batch with +-3 sigma and +-3 PCRB, online."""
    t = ds["epoch_time"].values / 3600.0
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for a, comp in ((ax[0], "north"), (ax[1], "east")):
        ins = ds[f"err_{comp}_ins_epoch"].values
        a.plot(t, ins, color="tab:orange", lw=0.8, label="INS only")
        if f"err_{comp}_online" in ds:
            a.plot(t, ds[f"err_{comp}_online"].values, color="tab:green", lw=0.7, label="fixed-lag (online)")
        if f"err_{comp}_fused" in ds:
            s3 = 3 * ds[f"sigma_{comp}_fused"].values
            a.fill_between(t, -s3, s3, color="m", alpha=0.15, lw=0, label="batch $\\pm 3\\sigma$")
            pc = 3 * ds[f"pcrb_{comp}_fused"].values
            a.plot(t, pc, "k--", lw=0.7, label="$\\pm 3$ PCRB (smoothing)")
            a.plot(t, -pc, "k--", lw=0.7)
            a.plot(t, ds[f"err_{comp}_fused"].values, color="m", lw=0.9, label="batch smoother")
        # keep the fused errors readable when the INS error is much larger
        fused = [ds[v].values for v in (f"err_{comp}_fused", f"err_{comp}_online", f"sigma_{comp}_fused")
                 if v in ds]
        if fused:
            lim = 4 * np.nanmax(np.abs(np.concatenate(fused)))
            if np.isfinite(lim) and lim > 0 and np.nanmax(np.abs(ins)) > lim:
                a.set_ylim(-lim, lim)
                a.text(0.01, 0.03, "INS error clipped (see bottom panel)", transform=a.transAxes, fontsize=7)
        a.set_ylabel(f"{comp} error (m)")
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper left", fontsize=7, ncol=3)
    hor = lambda n, e: np.hypot(ds[n].values, ds[e].values)
    ax[2].semilogy(t, hor("err_north_ins_epoch", "err_east_ins_epoch"), color="tab:orange", lw=0.8, label="INS only")
    for suf, col, lab in (("_online", "tab:green", "fixed-lag"), ("_fused", "m", "batch")):
        if "err_north" + suf in ds:
            ax[2].semilogy(t, hor("err_north" + suf, "err_east" + suf), color=col, lw=0.8, label=lab)
            ax[2].semilogy(t, hor("pcrb_north" + suf, "pcrb_east" + suf), color=col, lw=0.7, ls=":",
                           label=f"PCRB ({lab})")
    ax[2].set_ylabel("horizontal error (m)")
    ax[2].set_xlabel("time (h)")
    ax[2].grid(alpha=0.3, which="both")
    ax[2].legend(loc="best", fontsize=7, ncol=3)
    f = summary.get("fused") or {}
    if f:
        ax[0].set_title(f"{title}\nbatch RMS {f['position_error_m']['rms']:.0f} m, PCRB RMS {f['pcrb_m_rms']:.0f} m, "
                        f"NEES {f['nees_mean']:.2f}", fontsize=10)
    else:
        ax[0].set_title(title)
    fig.tight_layout()
    return _save(fig, path)


# (dataset suffix, summary block, label, colour) of every estimator a run can hold
ESTIMATOR_STYLES = (("_fused", "fused", "batch (factor graph)", "m"), ("_online", "online", "fixed-lag (factor graph)",
                    "tab:green"), ("_tercom", "tercom", "TERCOM", "tab:blue"), ("_iccp", "iccp", "ICCP", "tab:cyan"),
                    ("_pmf", "pmf", "PMF", "tab:red"), ("_ekf", "ekf", "EKF (SITAN)", "tab:brown"))


def estimators_figure(ds, summary: dict, title: str, path: Path) -> Path:
    """Horizontal position error (m, log scale) against hours: INS only and one line per estimator in the run, the
    legend with each estimator's RMS."""
    t = ds["epoch_time"].values / 3600.0
    fig, ax = plt.subplots(figsize=(9, 5))
    ins = np.hypot(ds["err_north_ins_epoch"].values, ds["err_east_ins_epoch"].values)
    ax.semilogy(t, np.maximum(ins, 1e-1), color="tab:orange", lw=1.0, label="INS only")
    for suf, block, lab, col in ESTIMATOR_STYLES:
        if "err_north" + suf not in ds:
            continue
        hor = np.hypot(ds["err_north" + suf].values, ds["err_east" + suf].values)
        b = summary.get(block) or {}
        rms = (b.get("position_error_m") or {}).get("rms")
        ax.semilogy(t, np.maximum(hor, 1e-1), color=col, lw=0.8,
                    label=f"{lab}" + (f" (RMS {rms:.0f} m)" if rms is not None and np.isfinite(rms) else ""))
    ax.set_xlabel("time (h)")
    ax.set_ylabel("horizontal position error (m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8, ncol=2)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def fusion_figures(ds, summary: dict, out_dir) -> list[Path]:
    """track_map.png and fused_errors.png in out_dir, and estimators.png when the run holds a baseline."""
    out = Path(out_dir)
    name = summary.get("scenario", "run")
    figs = [track_map_figure(ds, f"{name}: tracks over the map", out / "track_map.png"),
            fused_errors_figure(ds, summary, f"{name}: gravity-aided position errors", out / "fused_errors.png")]
    if any("err_north" + suf in ds for suf, *_ in ESTIMATOR_STYLES[2:]):
        figs.append(estimators_figure(ds, summary, f"{name}: horizontal error of every estimator",
                                      out / "estimators.png"))
    return figs
