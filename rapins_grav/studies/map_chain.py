"""Missions that learn: a chain of missions over the rough survey area, each on the previous one's posterior map
(map_posterior.nc as `gravity.map_posterior_file`, docs/map_learning.md).

Per seed s (philippine_sea_rough, 1' map with a 2 mGal / 10 km map error, fusion.map_filter = "none" throughout: a
posterior map is never Wiener-filtered, so the stock map is not either):

  1. mission 1, the lawnmower survey (scenarios/survey_lawnmower.toml, shortened to `M1_HOURS`), run seed s, writes
     posterior 1;
  2. mission 2, a racetrack across the survey lines (scenarios/racetrack_revisit.toml turned east, `M2_ROUTE`), run
     seed s + 100, on posterior 1 and on the stock map;
  3. mission 3, a diagonal transit across both (`M3_ROUTE`), run seed s + 200, on mission 2's posterior and on the
     stock map.

"Stock map" is mission 1's own prior map (the same map-error realization) with the stock stationary prior: the
posterior file reduced to its prior (`prior_only`: corrected = prior, informed nowhere), which the fusion reads as
exactly the stock model (tests/test_map_chain.py). The later missions have their own run seeds, so their sensor
errors and gravimeter bias are independent of mission 1's. Per mission and seed: the RMS of (map - truth) along
the mission's true route for the stock map and for each earlier posterior, the fused RMS position error and the
NEES median of both factor-graph solvers.

    python -m rapins_grav.studies.map_chain --seeds 1-10 [--out out/map_chain] [--figure docs/figures/map_chain.png]
        [--set KEY=VALUE ...]

prints a Markdown table and writes map_chain.json into --out. Each --set (the scenario override syntax, e.g.
``--set 'fusion.gravimeter_noise="shaping"'``) applies to every mission of the chain, after the chain's own.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from rapins_grav.mission.estimators import graph_outputs

ROOT = Path(__file__).resolve().parents[2]
SURVEY = str(ROOT / "scenarios" / "survey_lawnmower.toml")
RACETRACK = str(ROOT / "scenarios" / "racetrack_revisit.toml")
AREA = "philippine_sea_rough"             # the scenarios' area (the figure's truth)
M1_HOURS = 10.0
COMMON = ["output.figures=false", "output.map_posterior=true", 'fusion.map_filter="none"']
M2_ROUTE = ["duration_h=8", "route.start_lat_deg=29.92", "route.start_lon_deg=134.62", "route.heading_deg=90.0",
            "route.line_length_km=30.0"]
M3_ROUTE = ["duration_h=6"]
M3_LEGS = {"kind": "legs", "start_lat_deg": 29.72, "start_lon_deg": 134.60, "depth_m": 100.0, "speed_m_s": 5.0,
           "legs": [{"heading_deg": 45.0, "length_km": 110.0}]}       # SW to NE across the survey and the racetrack
SEED_STEP = 100
SOLVERS = graph_outputs()                  # the factor-graph solvers, whose runs write a node posterior
Z95 = 1.959963984540054


def prior_only(ds):
    """The posterior file `ds` reduced to its prior: every solver's corrected anomaly = the prior map, sigma = the
    prior sigma, correction 0, informed nowhere (a run on it has the stock map and the stock prior)."""
    out = ds.copy(deep=True)
    for sfx in SOLVERS:
        if f"corrected_anomaly_{sfx}" not in out:
            continue
        out[f"corrected_anomaly_{sfx}"] = out["prior_anomaly"].copy()
        out[f"sigma_{sfx}"] = out["prior_sigma"].copy()
        out[f"correction_{sfx}"] = out[f"correction_{sfx}"] * 0.0
        out[f"informed_{sfx}"] = out[f"informed_{sfx}"] * 0
    return out


def run_mission(scenario: str, seed: int, overrides, map_file: str | None = None, route: dict | None = None):
    """One run with output.map_posterior (and `map_file` as gravity.map_posterior_file, `route` as its [route]
    table): the RunResult."""
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.run import run_scenario

    extra = [f'gravity.map_posterior_file="{map_file}"'] if map_file else []
    cfg = load_scenario(scenario, [*COMMON, *overrides, *extra])
    if route is not None:
        cfg["route"] = dict(route)
    return run_scenario(cfg, seed=seed, keep_internals=True)


def map_rms_along(res, maps: dict, step: int = 60) -> tuple[dict, dict]:
    """Along run `res`'s true route (every `step`-th sample): the RMS of (map - truth), mGal, and the fraction of
    points with |map - truth| <= 1.96 sigma, for each map {name: (map DataArray, sigma DataArray)}."""
    from rapins_grav.gravity.interp import MapSampler

    traj = res.internals["traj"]
    lat, lon = traj.lat_rad[::step], traj.lon_rad[::step]
    truth = res.internals["env"].truth_dg.sample(lat, lon)[0]
    rms, cover = {}, {}
    for name, (da, sd) in maps.items():
        err = MapSampler.from_dataarray(da.transpose("lat", "lon"), name=name).sample(lat, lon)[0] - truth
        sig = MapSampler.from_dataarray(sd.transpose("lat", "lon"), name=name).sample(lat, lon)[0]
        rms[name] = math.sqrt(float(np.mean(err ** 2)))
        cover[name] = float(np.mean(np.abs(err) <= Z95 * sig))
    return rms, cover


def fused(res) -> dict:
    """{solver: {"rms_m", "nees_median", "nees_median_unchecked", "unverified_fraction", ...}} of a run's summary
    (also its NEES mean, sigma RMS, quarter RMS and final error, m, and the false-fix check's alert and departure
    windows, for the per-seed look).

    "nees_median" is the reported solution's, after the false-fix check; "nees_median_unchecked" the solver's own
    covariance, before it. The online solver's check is causal: until its departure from the INS is verified
    (`unverified_fraction` of the epochs) its covariance is inflated, which is a property of the check, not of the
    solver's covariance or of the map it ran on."""
    out = {}
    for s in SOLVERS:
        if s not in res.summary:
            continue
        b = res.summary[s]
        ig = b.get("integrity") or {}
        out[s] = {"rms_m": b["position_error_m"]["rms"], "nees_median": b["nees_median"],
                  "nees_median_unchecked": (ig.get("unchecked") or {}).get("nees_median", b["nees_median"]),
                  "unverified_fraction": ig.get("unverified_epoch_fraction", 0.0),
                  "nees_mean": b.get("nees_mean"), "sigma_m_rms": b.get("sigma_m_rms"),
                  "quarter_rms_m": b.get("quarter_rms_m"), "final_m": b["position_error_m"].get("final"),
                  "alert": ig.get("alert"), "departure_windows": ig.get("departure_windows")}
    return out


def chain_seed(seed: int, out: Path, missions: int = 3, solver: str = "batch", sets=()) -> dict:
    """The chain of one seed (module docstring); posterior files into `out`/seed<s>/. The later missions read the
    `solver`'s posterior; `sets` (scenario overrides) apply to every mission."""
    from rapins_grav.mission.map_posterior import FILE_NAME

    d = out.resolve() / f"seed{seed}"
    d.mkdir(parents=True, exist_ok=True)
    sets = list(sets)
    r1 = run_mission(SURVEY, seed, [f"duration_h={M1_HOURS:g}", *sets])
    p1, stock = d / f"m1_{FILE_NAME}", d / f"stock_{FILE_NAME}"
    ds1 = r1.products[FILE_NAME]
    ds1.to_netcdf(p1)
    prior_only(ds1).to_netcdf(stock)
    rec = {"seed": seed, "m1": fused(r1)}
    r2p = run_mission(RACETRACK, seed + SEED_STEP, [*M2_ROUTE, *sets], str(p1))
    r2s = run_mission(RACETRACK, seed + SEED_STEP, [*M2_ROUTE, *sets], str(stock))
    maps = {"stock": (ds1["prior_anomaly"], ds1["prior_sigma"]),
            "m1": (ds1[f"corrected_anomaly_{solver}"], ds1[f"sigma_{solver}"])}
    rms, cover = map_rms_along(r2p, maps)
    rec["m2"] = {"map_rms_mgal": rms, "map_coverage95": cover, "posterior": fused(r2p), "stock": fused(r2s)}
    if missions >= 3:
        p2 = d / f"m2_{FILE_NAME}"
        ds2 = r2p.products[FILE_NAME]
        ds2.to_netcdf(p2)
        r3p = run_mission(RACETRACK, seed + 2 * SEED_STEP, [*M3_ROUTE, *sets], str(p2), M3_LEGS)
        r3s = run_mission(RACETRACK, seed + 2 * SEED_STEP, [*M3_ROUTE, *sets], str(stock), M3_LEGS)
        maps["m2"] = (ds2[f"corrected_anomaly_{solver}"], ds2[f"sigma_{solver}"])
        rms, cover = map_rms_along(r3p, maps)
        rec["m3"] = {"map_rms_mgal": rms, "map_coverage95": cover, "posterior": fused(r3p), "stock": fused(r3s)}
    return rec


def table(recs: list) -> str:
    """Markdown: medians over the seeds per mission (map RMS along its route, fused RMS, NEES median after and
    before the false-fix check and the fraction of epochs it left unverified; the 95 % coverage of the last
    posterior's sigma along the route, mean over the seeds); then per mission and solver the seeds improved, the
    reported NEES mean over the epochs (mean over the seeds) and the pooled ratio 2 E[err^2] / E[sigma^2] over the
    seeds (2 for a consistent horizontal covariance; the per-run NEES median scatters widely between seeds, since
    one run's error is strongly correlated in time)."""
    lines = ["| mission | solver | map RMS stock | after m1 | after m2 | 95 % coverage (last posterior) | "
             "fused RMS stock (m) | on posterior (m) | ratio | NEES median stock | on posterior | "
             "before the check: stock / posterior | unverified epochs: stock / posterior |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    med = lambda xs: float(np.median(xs)) if xs else float("nan")   # noqa: E731
    for m in ("m2", "m3"):
        rs = [r[m] for r in recs if m in r]
        if not rs:
            continue
        mp = {k: med([r["map_rms_mgal"].get(k, np.nan) for r in rs]) for k in ("stock", "m1", "m2")}
        last = "m1" if m == "m2" else "m2"
        cov95 = float(np.mean([r["map_coverage95"][last] for r in rs]))
        for s in SOLVERS:
            st, po = [r["stock"][s]["rms_m"] for r in rs], [r["posterior"][s]["rms_m"] for r in rs]
            ratio = med([b / a for a, b in zip(st, po)])
            lines.append(f"| {m[1]} | {s} | {mp['stock']:.2f} | {mp['m1']:.2f} | "
                         f"{'-' if math.isnan(mp['m2']) else format(mp['m2'], '.2f')} | {cov95:.3f} | {med(st):.0f} | "
                         f"{med(po):.0f} | {med(po) / med(st):.2f} (per seed {ratio:.2f}) | "
                         f"{med([r['stock'][s]['nees_median'] for r in rs]):.2f} | "
                         f"{med([r['posterior'][s]['nees_median'] for r in rs]):.2f} | "
                         f"{med([r['stock'][s]['nees_median_unchecked'] for r in rs]):.2f} / "
                         f"{med([r['posterior'][s]['nees_median_unchecked'] for r in rs]):.2f} | "
                         f"{med([r['stock'][s]['unverified_fraction'] for r in rs]):.2f} / "
                         f"{med([r['posterior'][s]['unverified_fraction'] for r in rs]):.2f} |")
    lines += ["", "| mission | solver | seeds improved | NEES mean stock | on posterior | "
              "pooled 2 E[err^2] / E[sigma^2]: stock / posterior |", "|---|---|---|---|---|---|"]
    for m in ("m2", "m3"):
        rs = [r[m] for r in recs if m in r and r[m]["stock"].get(SOLVERS[0], {}).get("nees_mean") is not None]
        for s in SOLVERS if rs else ():
            pooled = [2.0 * np.mean([r[k][s]["rms_m"] ** 2 for r in rs]) / np.mean([r[k][s]["sigma_m_rms"] ** 2
                                                                                  for r in rs])
                      for k in ("stock", "posterior")]
            better = sum(r["posterior"][s]["rms_m"] < r["stock"][s]["rms_m"] for r in rs)
            lines.append(f"| {m[1]} | {s} | {better} of {len(rs)} | "
                         f"{np.mean([r['stock'][s]['nees_mean'] for r in rs]):.2f} | "
                         f"{np.mean([r['posterior'][s]['nees_mean'] for r in rs]):.2f} | "
                         f"{pooled[0]:.2f} / {pooled[1]:.2f} |")
    return "\n".join(lines)


def figure(recs: list, out: Path, path, solver: str = "batch"):
    """Left: the map error (map - truth) of seed 1's stock map and of its posteriors over the survey box; right:
    the fused RMS against mission number (median over the seeds, stock and posterior maps). PNG at `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import xarray as xr

    from rapins_grav.gravity.area import resolve_area_path
    from rapins_grav.gravity.environment import _truth

    seed = recs[0]["seed"]
    truth = _truth(str(resolve_area_path(AREA)))["dg"]
    files = [("stock map", "stock_map_posterior.nc", "prior_anomaly"),
             ("after mission 1", "m1_map_posterior.nc", f"corrected_anomaly_{solver}"),
             ("after mission 2", "m2_map_posterior.nc", f"corrected_anomaly_{solver}")]
    files = [f for f in files if (out / f"seed{seed}" / f[1]).is_file()]
    fig, axes = plt.subplots(1, len(files) + 1, figsize=(4.2 * (len(files) + 1), 4.0))
    box = dict(lat=slice(29.6, 30.5), lon=slice(134.5, 135.5))
    for ax, (title, name, var) in zip(axes, files):
        with xr.open_dataset(out / f"seed{seed}" / name) as ds:
            m = ds[var].sel(**box)
            t = truth.interp(lat=m["lat"], lon=m["lon"])
            im = ax.pcolormesh(m["lon"], m["lat"], (m - t).values, cmap="RdBu_r", vmin=-5, vmax=5, shading="auto")
        ax.set_title(f"{title} (seed {seed})")
        ax.set_xlabel("lon (deg)")
    axes[0].set_ylabel("lat (deg)")
    fig.colorbar(im, ax=axes[len(files) - 1], label="map - truth (mGal)")
    ax = axes[-1]
    for kind, style in (("stock", "o--"), ("posterior", "s-")):
        xs, ys = [1], [float(np.median([r["m1"][solver]["rms_m"] for r in recs]))]
        for k, m in ((2, "m2"), (3, "m3")):
            rs = [r[m] for r in recs if m in r]
            if rs:
                xs.append(k)
                ys.append(float(np.median([r[kind][solver]["rms_m"] for r in rs])))
        ax.plot(xs, ys, style, label=f"{kind} map")
    ax.set_xticks([1, 2, 3])
    ax.set_xlabel("mission")
    ax.set_ylabel(f"fused RMS position error, {solver} (m, median)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from rapins_grav.errors import InputError
    from rapins_grav.studies.map_learning import _seeds as parse_seeds

    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.map_chain", description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--missions", type=int, default=3, choices=(2, 3))
    ap.add_argument("--out", default="out/map_chain")
    ap.add_argument("--figure", default=None)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario override for every mission (repeatable)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    try:
        seeds = parse_seeds(a.seeds)
        recs = []
        for s in seeds:
            recs.append(chain_seed(s, out, a.missions, sets=a.sets))
            print(f"seed {s}: {json.dumps(recs[-1])}", file=sys.stderr, flush=True)
            (out / "map_chain.json").write_text(json.dumps(recs, indent=1))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(table(recs))
    if a.figure:
        figure(recs, out, a.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
