"""Map learning over the rough survey: how much better is the posterior map (map_posterior.nc) than the prior map,
and does its sigma cover its real error (docs/map_learning.md).

For each seed the survey scenario (scenarios/survey_lawnmower.toml: philippine_sea_rough, 1' map with a 2 mGal /
10 km map error) runs with `output.map_posterior = true`; the posterior map of each factor-graph solver is compared
with the truth at the navigation map's grid points

  * informed: where the posterior sigma is below 0.9 x the prior sigma (the file's `informed` mask);
  * track: the grid points within `TRACK_RADIUS_M` of the true track (the surveyed corridor itself);

giving the RMS of (prior map - truth) and of (corrected map - truth) over each set, their ratio, and the coverage of
the truth by the posterior's 95 % interval (|corrected - truth| <= 1.96 sigma) and by the prior's.

    python -m rapins_grav.studies.map_learning --seeds 1-4 [--set duration_h=8] [--out out/map_learning]
        [--figure docs/figures/map_learning.png]

prints a Markdown table and writes map_learning.json (per seed and pooled over the seeds) into --out.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

SCENARIO = str(Path(__file__).resolve().parents[2] / "scenarios" / "survey_lawnmower.toml")
TRACK_RADIUS_M = 2000.0
Z95 = 1.959963984540054


@dataclass(frozen=True)
class MapScore:
    """One posterior map against the truth over one set of grid points (mGal)."""

    n_points: int
    prior_rms_mgal: float
    posterior_rms_mgal: float
    ratio: float
    coverage95: float               # of the truth by the posterior's 95 % interval
    prior_coverage95: float         # of the truth by the prior's 95 % interval
    posterior_sigma_rms_mgal: float


def score(prior, corrected, sigma, prior_sigma, truth, mask) -> MapScore:
    """The score over the points `mask` (arrays of one shape, mGal)."""
    e0 = (prior - truth)[mask]
    e1 = (corrected - truth)[mask]
    s1 = sigma[mask]
    n = int(mask.sum())
    if n == 0:
        nan = float("nan")
        return MapScore(0, nan, nan, nan, nan, nan, nan)
    r0, r1 = math.sqrt(float(np.mean(e0 ** 2))), math.sqrt(float(np.mean(e1 ** 2)))
    return MapScore(n, r0, r1, r1 / r0, float(np.mean(np.abs(e1) <= Z95 * s1)),
                    float(np.mean(np.abs(e0) <= Z95 * prior_sigma[mask])), math.sqrt(float(np.mean(s1 ** 2))))


def near_track(lat_deg, lon_deg, track_lat_rad, track_lon_rad, radius_m: float) -> np.ndarray:
    """(ny, nx) mask of the grid points within radius_m of the track (local flat coordinates)."""
    from scipy.spatial import cKDTree

    from rapins_grav.ins.earth import radii

    lat0 = float(np.mean(track_lat_rad))
    r_m, r_n = (float(r) for r in radii(lat0))
    la, lo = np.meshgrid(np.radians(lat_deg), np.radians(lon_deg), indexing="ij")
    xy = lambda a, b: np.column_stack([np.ravel(a) * r_m, np.ravel(b) * r_n * math.cos(lat0)])  # noqa: E731
    d = cKDTree(xy(track_lat_rad, track_lon_rad)).query(xy(la, lo))[0]
    return (d <= radius_m).reshape(la.shape)


@dataclass(frozen=True)
class SeedRun:
    """One run's posterior map (map_posterior.nc as a Dataset), the truth at its grid points (mGal), the grid
    points within TRACK_RADIUS_M of the true track, the true track (rad) and the run's summary."""

    ds: object
    truth_mgal: np.ndarray
    track: np.ndarray
    track_lat_rad: np.ndarray
    track_lon_rad: np.ndarray
    summary: dict


def simulate_seed(seed: int, overrides=(), scenario: str = SCENARIO) -> SeedRun:
    """Run the scenario for `seed` with output.map_posterior and read the truth at the posterior map's grid."""
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.map_posterior import FILE_NAME
    from rapins_grav.mission.run import run_scenario

    cfg = load_scenario(scenario, ["output.figures=false", "output.map_posterior=true", *overrides])
    res = run_scenario(cfg, seed=seed, keep_internals=True)
    ds = res.products[FILE_NAME]
    traj = res.internals["traj"]
    la, lo = np.meshgrid(np.radians(ds["lat"].values), np.radians(ds["lon"].values), indexing="ij")
    truth = res.internals["env"].truth_dg.sample(la.ravel(), lo.ravel())[0].reshape(la.shape)
    track = near_track(ds["lat"].values, ds["lon"].values, traj.lat_rad, traj.lon_rad, TRACK_RADIUS_M)
    return SeedRun(ds, truth, track, traj.lat_rad, traj.lon_rad, res.summary)


def scores(run: SeedRun) -> dict:
    """{estimator output name: {"informed": MapScore, "track": MapScore, "fused_rms_m": float}} of one run."""
    ds = run.ds
    prior, prior_sigma = ds["prior_anomaly"].values, ds["prior_sigma"].values
    ok = np.isfinite(prior) & np.isfinite(prior_sigma)
    out = {}
    for name in ds.data_vars:
        if not name.startswith("corrected_anomaly_"):
            continue
        sfx = name.removeprefix("corrected_anomaly_")
        corr, sig = ds[name].values, ds[f"sigma_{sfx}"].values
        informed = (ds[f"informed_{sfx}"].values == 1) & ok
        out[sfx] = {"informed": score(prior, corr, sig, prior_sigma, run.truth_mgal, informed),
                    "track": score(prior, corr, sig, prior_sigma, run.truth_mgal, run.track & ok),
                    "fused_rms_m": run.summary.get(sfx, {}).get("position_error_m", {}).get("rms")}
    return out


def figure(run: SeedRun, path, estimator: str = "batch", margin_deg: float = 0.15):
    """The map error before (prior map - truth) and after (corrected map - truth) and the posterior sigma, over the
    survey's box, with the true track; PNG at `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rapins_grav.mission.figures import save_figure

    ds = run.ds
    lat_t, lon_t = np.degrees(run.track_lat_rad), np.degrees(run.track_lon_rad)
    box = dict(lat=slice(lat_t.min() - margin_deg, lat_t.max() + margin_deg),
               lon=slice(lon_t.min() - margin_deg, lon_t.max() + margin_deg))
    sub = ds.sel(**box)
    ti = np.searchsorted(ds["lat"].values, sub["lat"].values)
    tj = np.searchsorted(ds["lon"].values, sub["lon"].values)
    truth = run.truth_mgal[np.ix_(ti, tj)]
    panels = [(sub["prior_anomaly"].values - truth, "prior map - truth", "RdBu_r", 6.0),
              (sub[f"corrected_anomaly_{estimator}"].values - truth, f"posterior map ({estimator}) - truth",
               "RdBu_r", 6.0),
              (sub[f"sigma_{estimator}"].values, f"posterior sigma ({estimator})", "viridis", None)]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4), sharey=True)
    ext = [float(sub["lon"].min()), float(sub["lon"].max()), float(sub["lat"].min()), float(sub["lat"].max())]
    for ax, (v, title, cmap, lim) in zip(axes, panels):
        kw = dict(vmin=-lim, vmax=lim) if lim else dict(vmin=0.0, vmax=float(np.nanmax(v)))
        im = ax.imshow(v, origin="lower", extent=ext, cmap=cmap, aspect="auto", **kw)
        ax.plot(lon_t, lat_t, color="k", lw=0.6)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("longitude, deg")
        fig.colorbar(im, ax=ax, label="mGal", shrink=0.85)
    axes[0].set_ylabel("latitude, deg")
    fig.suptitle(f"{run.summary.get('scenario')}, seed {run.summary.get('seed')}: the map error before and after")
    fig.tight_layout()
    return save_figure(fig, Path(path))


def pooled(scores: list[MapScore]) -> MapScore:
    """The scores of several runs pooled point by point (RMS over all points, coverage over all points)."""
    n = sum(s.n_points for s in scores)
    w = [s.n_points / n for s in scores if s.n_points]
    ss = [s for s in scores if s.n_points]
    r0 = math.sqrt(sum(wi * s.prior_rms_mgal ** 2 for wi, s in zip(w, ss)))
    r1 = math.sqrt(sum(wi * s.posterior_rms_mgal ** 2 for wi, s in zip(w, ss)))
    return MapScore(n, r0, r1, r1 / r0, sum(wi * s.coverage95 for wi, s in zip(w, ss)),
                    sum(wi * s.prior_coverage95 for wi, s in zip(w, ss)),
                    math.sqrt(sum(wi * s.posterior_sigma_rms_mgal ** 2 for wi, s in zip(w, ss))))


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1)) if "," not in text else [int(s) for s in text.split(",")]


def _row(label: str, s: MapScore) -> str:
    return (f"| {label} | {s.n_points} | {s.prior_rms_mgal:.2f} | {s.posterior_rms_mgal:.2f} | {s.ratio:.2f} | "
            f"{s.coverage95:.3f} | {s.prior_coverage95:.3f} | {s.posterior_sigma_rms_mgal:.2f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.map_learning",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1-4", help="'1-4' or '1,3,7'")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default="out/map_learning")
    ap.add_argument("--figure", default=None, help="PNG of the first seed's map error before and after")
    a = ap.parse_args(argv)
    from rapins_grav.mission.outputs import write_json

    per_seed = {}
    for seed in _seeds(a.seeds):
        run = simulate_seed(seed, a.overrides)
        per_seed[seed] = scores(run)
        if a.figure and len(per_seed) == 1:
            figure(run, a.figure)
        print(f"seed {seed} done", file=sys.stderr)
    print("| estimator, points, seed | points | prior RMS mGal | posterior RMS mGal | ratio | 95 % coverage | "
          "prior's coverage | posterior sigma RMS mGal |")
    print("|---|---|---|---|---|---|---|---|")
    summary = {"seeds": list(per_seed), "overrides": a.overrides, "track_radius_m": TRACK_RADIUS_M, "pooled": {},
               "per_seed": {str(k): {e: {s: (asdict(v) if isinstance(v, MapScore) else v) for s, v in d.items()}
                                     for e, d in r.items()} for k, r in per_seed.items()}}
    for est in next(iter(per_seed.values())):
        for where in ("informed", "track"):
            for seed, r in per_seed.items():
                print(_row(f"{est}, {where}, {seed}", r[est][where]))
            p = pooled([r[est][where] for r in per_seed.values()])
            summary["pooled"].setdefault(est, {})[where] = asdict(p)
            print(_row(f"**{est}, {where}, pooled**", p))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(summary, out / "map_learning.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
