"""Figures of a run, from its Dataset (result.nc) alone: attitude and position errors in the manner of the seed
paper's Figs. 2-5 (hours on the x axis), the gravity profile, the tracks over the map, the fused errors with sigma
and bounds, and every estimator's error. One palette (`mission.palette`) gives each estimator the same colour in
every figure of the package."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rapins_grav.atomic import atomic_write  # noqa: E402

from rapins_grav.mission import estimators as registry  # noqa: E402
from rapins_grav.mission.palette import color, label  # noqa: E402  (one palette for every figure)


def present(ds, graph_only: bool = False) -> list:
    """The registry's entries (mission.estimators) whose errors `ds` holds, in registry order; `graph_only`: the
    factor graph's solvers only."""
    return [e for e in registry.registered() if "err_north" + e.suffix in ds and (e.graph or not graph_only)]


def _primary(ds):
    """The estimator the fusion figures centre on: the first factor-graph solver with a smoothing bound in `ds`
    (the batch smoother), else the first factor-graph solver there, else None."""
    graph = present(ds, graph_only=True)
    return next((e for e in graph if e.bound == "smoothing"), graph[0] if graph else None)


def save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as PNG atomically and close it."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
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
    ax[0].plot(t, n / scale, lw=0.9, color=color("ins"), label=label("ins"))
    ax[1].plot(t, e / scale, lw=0.9, color=color("ins"), label=label("ins"))
    main = _primary(ds)
    if main is not None:
        tf = ds["epoch_time"].values / 3600.0
        for comp, a in (("north", ax[0]), ("east", ax[1])):
            a.plot(tf, ds[f"err_{comp}{main.suffix}"].values / scale, lw=0.9, color=main.color, label=main.label)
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


def run_figures(ds, summary: dict, out: Path, *, parallel: bool = False) -> list[Path]:
    """Every figure of a run into folder `out` (`figure_jobs`); `parallel`: in two processes on two cores (a
    forked child draws part of them, `mission.forked`; the same files). Returns their paths in the jobs' order."""
    return start_figures(ds, summary, out, parallel=parallel).finish()


class FigureDrawing:
    """The figures of a run being drawn: a forked child drawing its share from construction on (``forked``), the
    rest drawn here by `finish`, which returns every path in the jobs' order (a share the child did not deliver
    drawn here again). `cancel` ends the child when the caller fails before `finish`.

    Parameters
    ----------
    jobs : list
        `figure_jobs`' (path, draw, relative cost).
    parallel : bool
        Draw a share in a forked child when two cores are free (`mission.forked.two_cores`).
    head_start : float
        Work (in the jobs' relative cost) this process does before `finish`, e.g. writing result.nc: the child's
        share grows by it.
    """

    def __init__(self, jobs: list, *, parallel: bool = False, head_start: float = 0.0):
        self.jobs, self._child, self._theirs, self._mine = jobs, None, [], jobs
        if parallel and len(jobs) > 1:
            from rapins_grav.mission.forked import Forked, two_cores

            if two_cores():
                self._mine, self._theirs = _halves(jobs, head_start)
                theirs = self._theirs
                self._child = Forked(lambda: [str(draw()) for _, draw, _ in theirs])

    @property
    def forked(self) -> bool:
        """Whether a child draws a share beside this process."""
        return self._child is not None

    def finish(self) -> list[Path]:
        """Draw this process's share, collect the child's; the paths of every figure in the jobs' order."""
        ok, got = False, None
        try:
            drawn = {p: draw() for p, draw, _ in self._mine}
            if self._child is not None:
                ok, got = self._child.result()
        finally:
            self.cancel()
        for p, draw, _ in self._theirs:                # the child's, again here if it did not deliver
            drawn[p] = p if ok and str(p) in got else draw()
        return [drawn[p] for p, _, _ in self.jobs]

    def cancel(self) -> None:
        """End the child if it has not been collected."""
        if self._child is not None:
            self._child.cancel()


def start_figures(ds, summary: dict, out: Path, *, parallel: bool = False, head_start: float = 0.0
                  ) -> FigureDrawing:
    """Every figure of a run into folder `out` (`figure_jobs`), started: with `parallel` a forked child begins
    drawing its share at once, while this process goes on (e.g. writes result.nc, `head_start` of the jobs' cost)
    until `FigureDrawing.finish` draws the rest.

    Parameters
    ----------
    ds : xarray.Dataset
        The run's result dataset.
    summary : dict
        The run's summary (as the figures read it now: the child has the state of the fork).
    out : Path
        The output folder.
    parallel : bool
        A share in a forked child on a second core, when one is free.
    head_start : float
        This process's work before `finish`, in the jobs' relative cost (`FIGURE_COST` units).

    Returns
    -------
    FigureDrawing
    """
    return FigureDrawing(figure_jobs(ds, summary, Path(out)), parallel=parallel, head_start=head_start)


def _halves(jobs: list, head_start: float = 0.0) -> tuple[list, list]:
    """The jobs in two groups of about equal cost (greedy, costliest first), the first group's process having
    `head_start` of other work to do first."""
    a, b, ca, cb = [], [], float(head_start), 0.0
    for job in sorted(jobs, key=lambda j: -j[2]):
        if ca <= cb:
            a.append(job)
            ca += job[2]
        else:
            b.append(job)
            cb += job[2]
    return a, b


# Relative cost of drawing each figure (the survey demo's, measured with cProfile): the split's weights only.
FIGURE_COST = {"fused_errors.png": 3.0, "track_map.png": 2.0}
RESULT_NC_COST = 1.0   # writing the demo's result.nc in the same units (0.43 s against 0.3-0.4 s per unit figure)


def figure_jobs(ds, summary: dict, out: Path) -> list:
    """The run's figures as (path, draw, relative cost), draw() writing the file and returning its path: the
    attitude and position errors, the gravity profile (with gravity) and the fusion's figures (`fusion_jobs`)."""
    name = summary.get("scenario", "run")
    jobs = [(out / "attitude_errors.png", lambda p: attitude_figure(ds, f"{name}: platform attitude errors", p)),
            (out / "position_errors.png", lambda p: position_figure(ds, f"{name}: position errors", p))]
    if "dg_meas_m" in ds:
        jobs.append((out / "gravity_profile.png",
                     lambda p: gravity_profile_figure(ds, f"{name}: gravity along the track", p)))
    if present(ds):
        jobs += fusion_jobs(ds, summary, out)
    return [(p, (lambda p=p, f=f: f(p)), FIGURE_COST.get(p.name, 1.0)) for p, f in jobs]


def _map_background(fig, ax, ds, label: str) -> None:
    """The stored map subset, diverging colours centred on zero over the full range (no clipping)."""
    v = ds["map_dg"].values
    lim = float(np.nanmax(np.abs(v))) if np.isfinite(v).any() else 1.0
    im = ax.pcolormesh(ds["map_lon"].values, ds["map_lat"].values, v, cmap="RdBu_r", vmin=-lim, vmax=lim,
                       shading="auto", rasterized=True)
    fig.colorbar(im, ax=ax, label=f"{label}\ncolours at ±{lim:.1f} (full range)", shrink=0.85)


def track_map_figure(ds, title: str, path: Path) -> Path:
    """Truth, INS and fused tracks (degrees) over the navigator's map anomaly (mGal)."""
    fig, ax = plt.subplots(figsize=(8, 6.5))
    if "map_dg" in ds:
        _map_background(fig, ax, ds, "map_dg: navigator's gravity anomaly map [mGal]")
    ax.plot(ds["lon_true"].values, ds["lat_true"].values, "-", color=color("truth"), lw=1.2, label=label("truth"))
    ax.plot(ds["lon_ins"].values, ds["lat_ins"].values, "-", color=color("ins"), lw=1.0, label=label("ins"))
    for e in reversed(present(ds, graph_only=True)):     # the batch smoother's track on top
        ax.plot(ds["lon" + e.suffix].values, ds["lat" + e.suffix].values, color=e.color, ls=e.linestyle, lw=0.9,
                label=e.label)
    ax.plot(ds["lon_true"].values[0], ds["lat_true"].values[0], "o", color="k", ms=6, label="start")
    ax.plot(ds["lon_true"].values[-1], ds["lat_true"].values[-1], "s", color="k", mfc="w", ms=6, label="end (truth)")
    ax.plot(ds["lon_ins"].values[-1], ds["lat_ins"].values[-1], "s", color=color("ins"), mfc="w", ms=5,
            label=f"end ({label('ins')})")
    ax.set_xlabel("longitude (deg E)")
    ax.set_ylabel("latitude (deg N)")
    lat0 = float(np.nanmean(ds["lat_true"].values))
    ax.set_aspect(1.0 / np.cos(np.radians(lat0)))
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def fused_errors_figure(ds, summary: dict, title: str, path: Path) -> Path:
    """North and east position errors (m) against hours: INS alone, the batch smoother with its +-3 sigma band
    (filled, edges solid) and the +-3 PCRB (dashed black on top: where the two coincide both stay visible), the
    other factor-graph solvers (online); the horizontal error against the PCRB and the protection level (HPL) of
    each solver."""
    t = ds["epoch_time"].values / 3600.0
    main = _primary(ds)
    others = [e for e in present(ds, graph_only=True) if e is not main]
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for a, comp in ((ax[0], "north"), (ax[1], "east")):
        ins = ds[f"err_{comp}_ins_epoch"].values
        a.plot(t, ins, color=color("ins"), lw=0.8, label=label("ins"))
        for e in others:
            a.plot(t, ds[f"err_{comp}{e.suffix}"].values, color=e.color, lw=0.7, label=e.label)
        if main is not None:
            _band_and_bound(a, t, ds, comp, main)
        # keep the solvers' errors readable when the INS error is much larger
        shown = [ds[f"err_{comp}{e.suffix}"].values for e in [main, *others] if e is not None]
        if main is not None:
            shown.append(ds[f"sigma_{comp}{main.suffix}"].values)
        if shown:
            lim = 4 * np.nanmax(np.abs(np.concatenate(shown)))
            if np.isfinite(lim) and lim > 0 and np.nanmax(np.abs(ins)) > lim:
                a.set_ylim(-lim, lim)
                a.text(0.01, 0.03, "INS error clipped (see bottom panel)", transform=a.transAxes, fontsize=7)
        a.set_ylabel(f"{comp} error (m)")
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper left", fontsize=7, ncol=3)
    hor = lambda n, e: np.hypot(ds[n].values, ds[e].values)
    ax[2].semilogy(t, hor("err_north_ins_epoch", "err_east_ins_epoch"), color=color("ins"), lw=0.8,
                   label=label("ins"))
    for e in others + ([main] if main is not None else []):
        suf, col, lab = e.suffix, e.color, e.label
        ax[2].semilogy(t, hor("err_north" + suf, "err_east" + suf), color=col, lw=0.8, label=lab)
        ax[2].semilogy(t, hor("pcrb_north" + suf, "pcrb_east" + suf), color=col, lw=0.7, ls=":",
                       label=f"PCRB ({lab})")
        if "hpl" + suf in ds:
            ax[2].semilogy(t, ds["hpl" + suf].values, color=col, lw=0.7, ls="--", label=f"HPL ({lab})")
    ax[2].set_ylabel("horizontal error (m)")
    ax[2].set_xlabel("time (h)")
    ax[2].grid(alpha=0.3, which="both")
    ax[2].legend(loc="best", fontsize=7, ncol=3)
    f = (summary.get(main.output) or {}) if main is not None else {}
    if f:
        cov = f.get("coverage_95")
        ax[0].set_title(f"{title}\n{main.label} RMS {f['position_error_m']['rms']:.0f} m, "
                        f"PCRB RMS {f['pcrb_m_rms']:.0f} m, "
                        f"NEES {f['nees_mean']:.2f}" + (f", 95 % coverage {cov:.2f}" if cov is not None else ""),
                        fontsize=10)
    else:
        ax[0].set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def _band_and_bound(a, t, ds, comp: str, e) -> None:
    """Estimator `e`'s error on axis `a` with its +-3 sigma band and its +-3 PCRB (component `comp`), m."""
    s3 = 3 * ds[f"sigma_{comp}{e.suffix}"].values
    a.fill_between(t, -s3, s3, color=e.color, alpha=0.18, lw=0, label=f"{e.label} $\\pm 3\\sigma$ (its covariance)")
    a.plot(t, s3, color=e.color, lw=1.0, alpha=0.8)
    a.plot(t, -s3, color=e.color, lw=1.0, alpha=0.8)
    pc = 3 * ds[f"pcrb_{comp}{e.suffix}"].values
    a.plot(t, pc, color=color("bound"), ls=(0, (4, 3)), lw=1.1, zorder=5, label=f"$\\pm 3$ PCRB ({e.bound} bound)")
    a.plot(t, -pc, color=color("bound"), ls=(0, (4, 3)), lw=1.1, zorder=5)
    a.plot(t, ds[f"err_{comp}{e.suffix}"].values, color=e.color, lw=0.9, label=e.label)


def estimators_figure(ds, summary: dict, title: str, path: Path) -> Path:
    """Horizontal position error (m, log scale) against hours: INS alone and one line per estimator in the run
    (every registry entry, mission.estimators), the legend with each estimator's RMS."""
    t = ds["epoch_time"].values / 3600.0
    fig, ax = plt.subplots(figsize=(9, 5))
    ins = np.hypot(ds["err_north_ins_epoch"].values, ds["err_east_ins_epoch"].values)
    ax.semilogy(t, np.maximum(ins, 1e-1), color=color("ins"), lw=1.0, label=label("ins"))
    for e in present(ds):
        hor = np.hypot(ds["err_north" + e.suffix].values, ds["err_east" + e.suffix].values)
        b = summary.get(e.output) or {}
        rms = (b.get("position_error_m") or {}).get("rms")
        ax.semilogy(t, np.maximum(hor, 1e-1), color=e.color, ls=e.linestyle, lw=0.8,
                    label=f"{e.label}" + (f" (RMS {rms:.0f} m)" if rms is not None and np.isfinite(rms) else ""))
    ax.set_xlabel("time (h)")
    ax.set_ylabel("horizontal position error (m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8, ncol=2)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def screening_window(ds, margin_frac: float = 0.04):
    """(lon_min, lon_max, lat_min, lat_max) degrees of map_screening.png: the stored map subset widened to hold the
    true track, every flagged node and every injected blunder (they can lie outside the subset: the screen covers
    the track's region, the subset only the track), plus `margin_frac` of the span on each side."""
    lons, lats = [ds["lon_true"].values], [ds["lat_true"].values]
    for la, lo in (("map_lat", "map_lon"), ("screen_lat", "screen_lon"), ("blunder_lat", "blunder_lon")):
        if la in ds and lo in ds:
            lats.append(np.asarray(ds[la].values, float).ravel())
            lons.append(np.asarray(ds[lo].values, float).ravel())
    lon, lat = np.concatenate(lons), np.concatenate(lats)
    lon, lat = lon[np.isfinite(lon)], lat[np.isfinite(lat)]
    dlon, dlat = max(lon.max() - lon.min(), 1e-3), max(lat.max() - lat.min(), 1e-3)
    return (float(lon.min() - margin_frac * dlon), float(lon.max() + margin_frac * dlon),
            float(lat.min() - margin_frac * dlat), float(lat.max() + margin_frac * dlat))


def map_screening_figure(ds, summary: dict, title: str, path: Path) -> Path:
    """The map (mGal) around the track with the nodes the blunder screen replaced (x) and, under fault injection,
    the injected blunders (o); the window holds every marker (`screening_window`), the title counts them."""
    fig, ax = plt.subplots(figsize=(8, 6.5))
    if "map_dg" in ds:
        _map_background(fig, ax, ds, "map_dg: navigator's map, gravity anomaly [mGal]")
    ax.plot(ds["lon_true"].values, ds["lat_true"].values, "k-", lw=1.0, label=label("truth"))
    n_shown = 0
    if "blunder_lat" in ds:
        ax.plot(ds["blunder_lon"].values, ds["blunder_lat"].values, "o", mfc="none", mec="k", ms=5, mew=0.8,
                label="injected blunder")
    if "screen_lat" in ds:
        n_shown = int(np.isfinite(ds["screen_lat"].values).sum())
        ax.plot(ds["screen_lon"].values, ds["screen_lat"].values, "x", color=color("flagged"), ms=7, mew=1.6,
                label="flagged and replaced", zorder=6)
    b = summary.get("map_screening") or {}
    x0, x1, y0, y1 = screening_window(ds)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("longitude (deg E)")
    ax.set_ylabel("latitude (deg N)")
    ax.set_aspect(1.0 / np.cos(np.radians(float(np.nanmean(ds["lat_true"].values)))))
    ax.set_facecolor("0.9")                    # beyond the stored map subset (grey): markers only
    ax.legend(loc="upper right", fontsize=8)
    flagged = int(b.get("nodes_flagged", n_shown))
    sub = f"screened region: {flagged} of {b.get('nodes_screened', 0)} nodes replaced, {n_shown} shown (x)"
    if "injected_flagged" in b:
        sub += f"\n{b['injected_flagged']} of {b['injected_in_region']} injected blunders found, " \
               f"{b['false_flags']} false flags"
    ax.set_title(f"{title}\n{sub}", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def fusion_figures(ds, summary: dict, out_dir) -> list[Path]:
    """track_map.png and fused_errors.png in out_dir, estimators.png when the run holds an estimator besides the
    factor graph's solvers (a baseline), and
    map_screening.png when the blunder screen replaced nodes (or faults were injected)."""
    return [draw(p) for p, draw in fusion_jobs(ds, summary, Path(out_dir))]


def fusion_jobs(ds, summary: dict, out: Path) -> list:
    """The fusion's figures of `fusion_figures` as (path, draw), draw(path) writing it and returning the path."""
    name = summary.get("scenario", "run")
    jobs = [(out / "track_map.png", lambda p: track_map_figure(ds, f"{name}: tracks over the map", p)),
            (out / "fused_errors.png",
             lambda p: fused_errors_figure(ds, summary, f"{name}: gravity-aided position errors", p))]
    if any(not e.graph for e in present(ds)):
        jobs.append((out / "estimators.png",
                     lambda p: estimators_figure(ds, summary, f"{name}: horizontal error of every estimator", p)))
    if "screen_lat" in ds or "blunder_lat" in ds:
        jobs.append((out / "map_screening.png",
                     lambda p: map_screening_figure(ds, summary, f"{name}: map blunder screen", p)))
    return jobs
