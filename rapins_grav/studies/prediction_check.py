"""Study: does the information map / the predicted PCRB predict the achieved accuracy? Against a Monte Carlo sweep.

    python -m rapins_grav.studies.prediction_check SWEEP_DIR [--sweep scenarios/resolution_sweep.toml] [--out F]

For every grid point of the sweep (e.g. `rapins-grav sweep scenarios/resolution_sweep.toml --runs 5 --out DIR`):
  * `predict` of the point's scenario for the seed of each of the sweep's runs (the map-error realization is the
    run's): the smoothing PCRB RMS (the batch smoother's bound), reported as the median over the runs and for the
    first run alone;
  * the information map of that map along the route (mean trace of the heading-averaged information, and the
    planner's recursion's sigma RMS along the route: `mission.planning.predict_path`);
  * the classical suitability statistics along the route (means over the route of the windowed standard deviation,
    roughness, mean absolute gradient, correlation length);
and the achieved accuracy: the median over the runs of the batch smoother's horizontal RMS error. Reported: the
ratio predicted / achieved per point, and Spearman's rank correlation of every predictor with the achieved
accuracy over the points (expected sign: + for the bounds and the correlation length, - for the others).

`against_run(scenario)` (`rapins-grav predict --timing`) is the cost check: the prediction and the run it predicts
(same seed), each in a fresh process one after the other, their CPU times and their bounds side by side.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
EXPECTED_SIGN = {"pcrb_smoothing_rms_m": 1, "pcrb_smoothing_rms_m_first_run": 1, "planner_sigma_rms_m": 1,
                 "info_trace_mean": -1, "std_mgal": -1, "roughness_mgal": -1, "mean_abs_gradient_mgal_per_km": -1,
                 "correlation_length_km": 1}


def _along(ds, var, lat_deg, lon_deg) -> float:
    v = ds[var].interp(lat=("p", lat_deg), lon=("p", lon_deg)).values
    return float(np.nanmean(v))


def check_point(cfg: dict, seeds: list[int]) -> dict:
    """Predictors of one sweep point (its resolved configuration `cfg`): the PCRB over the runs' seeds, and the map
    statistics along the route."""
    from rapins_grav.mission.information import information_dataset
    from rapins_grav.mission.planning import planning_model, predict_path
    from rapins_grav.mission.route_planning import ON_MAP_MARGIN_M, _on_map
    from rapins_grav.mission.information import map_noise
    from rapins_grav.mission.predict import predict_scenario
    from rapins_grav.mission.scenario import parse_scenario

    sc = parse_scenario(cfg)
    pcrb = []
    first = None
    for k, seed in enumerate(seeds):
        pred = predict_scenario(sc, seed=seed)
        pcrb.append(float(np.sqrt(np.mean(pred.sigma_smoothing_m ** 2))))
        if k == 0:
            first = pred
    traj, env = first.internals["traj"], first.internals["env"]
    lat, lon = np.degrees(traj.lat_rad), np.degrees(traj.lon_rad)
    pad = 1.2
    sub = env.map.sel(lat=slice(lat.min() - pad, lat.max() + pad), lon=slice(lon.min() - pad, lon.max() + pad))
    speed = float(np.mean(traj.speed))
    info = information_dataset(sub, speed_m_s=speed, scenario=sc)
    noise = map_noise(sub, speed_m_s=speed, scenario=sc)
    model = planning_model(sc, info, noise, lat_mid_rad=float(np.mean(traj.lat_rad)),
                           duration_h=sc.duration_h, on_map=_on_map(noise.map_sampler, ON_MAP_MARGIN_M))
    dt = float(traj.time_s[1] - traj.time_s[0])     # (the prediction's track holds every few navigator steps)
    step = max(1, int(1500.0 / speed / dt))
    ix = np.r_[np.arange(0, lat.size, step), lat.size - 1]
    path = predict_path(model, lat[ix], lon[ix], piece_m=1600.0)
    every = max(1, int(round(60.0 / dt)))
    la, lo = lat[::every], lon[::every]
    filt = first.sigma_filtering_m
    out = {"pcrb_smoothing_rms_m": float(np.median(pcrb)), "pcrb_smoothing_rms_m_first_run": pcrb[0],
           "pcrb_smoothing_rms_m_runs": pcrb, "planner_sigma_rms_m": path.rms_sigma_m,
           "pcrb_filtering_rms_m_first_run": float(np.sqrt(np.mean(filt ** 2))),
           "pcrb_filtering_final_m_first_run": float(filt[-1]), "planner_sigma_final_m": path.final_sigma_m,
           "info_trace_mean": _along(info, "info_trace", la, lo)}
    for var in ("std_mgal", "roughness_mgal", "mean_abs_gradient_mgal_per_km", "correlation_length_km"):
        out[var] = _along(info, var, la, lo)
    return out


def run_check(sweep_dir, sweep_file=None, *, progress: bool = True) -> dict:
    """Every point of the sweep in `sweep_dir` against its predictors; returns the report dict."""
    import xarray as xr
    from scipy.stats import spearmanr

    from rapins_grav.mission.config import load_scenario
    from rapins_grav.studies.sweep import load_sweep, point_overrides, run_seed

    sweep_dir = Path(sweep_dir)
    ds = xr.open_dataset(sweep_dir / "sweep.nc")
    spec = load_sweep(sweep_file or ROOT / ds.attrs.get("sweep_file", "scenarios/resolution_sweep.toml"),
                      runs=int(ds.sizes["run"]))
    rows = []
    for p, point in enumerate(spec.points()):
        sel = {k: v for k, v in zip(spec.keys, point)}
        runs = ds.sel(sel).sel(estimator="batch")
        ok = np.isfinite(runs["rms_m"].values)
        seeds = [run_seed(spec.seed, p, r, common=spec.common_seeds) for r in range(ds.sizes["run"])]
        cfg = load_scenario(spec.base, point_overrides(spec, point))
        pred = check_point(cfg, [s for s, o in zip(seeds, ok) if o])
        row = {"point": {k: (v if isinstance(v, str) else float(v)) for k, v in sel.items()},
               "achieved_batch_rms_median_m": float(np.median(runs["rms_m"].values[ok])),
               "achieved_batch_rms_m_runs": [float(x) for x in runs["rms_m"].values[ok]],
               "runs": int(ok.sum()),
               "run_pcrb_rms_median_m": float(np.median(runs["pcrb_rms_m"].values[ok])), **pred}
        row["ratio_predicted_to_achieved"] = row["pcrb_smoothing_rms_m"] / row["achieved_batch_rms_median_m"]
        # the planner's recursion against the full filtering PCRB of the same map (run 0's) along the same route
        row["planner_over_filtering_pcrb_rms"] = row["planner_sigma_rms_m"] / row["pcrb_filtering_rms_m_first_run"]
        row["planner_over_filtering_pcrb_final"] = (row["planner_sigma_final_m"]
                                                    / row["pcrb_filtering_final_m_first_run"])
        rows.append(row)
        if progress:
            print(f"  {p + 1}/{spec.n_points} {point}: achieved {row['achieved_batch_rms_median_m']:.0f} m, "
                  f"predicted {row['pcrb_smoothing_rms_m']:.0f} m (ratio {row['ratio_predicted_to_achieved']:.2f})",
                  file=sys.stderr, flush=True)
    achieved = [r["achieved_batch_rms_median_m"] for r in rows]
    rank = {}
    for key, sign in EXPECTED_SIGN.items():
        rho = float(spearmanr([r[key] for r in rows], achieved, nan_policy="omit").statistic)
        rank[key] = {"spearman": rho, "expected_sign": sign, "signed": sign * rho}
    # within groups: the points that differ in one grid key only (e.g. the 5 resolutions of one area)
    within = {}
    for key in spec.keys:
        others = [k for k in spec.keys if k != key]
        groups = {}
        for r in rows:
            groups.setdefault(tuple(str(r["point"][k]) for k in others), []).append(r)
        for label, grp in groups.items():
            if len(grp) < 3 or not others:
                continue
            ach = [r["achieved_batch_rms_median_m"] for r in grp]
            name = f"over {key} at " + ", ".join(f"{k}={v}" for k, v in zip(others, label))
            within[name] = {k: sign * float(spearmanr([r[k] for r in grp], ach, nan_policy="omit").statistic)
                            for k, sign in EXPECTED_SIGN.items()}
    ratios = [r["ratio_predicted_to_achieved"] for r in rows]
    factor = max(max(ratios), 1.0 / min(ratios))
    return {"sweep_dir": str(sweep_dir), "points": rows, "rank_correlation": rank,
            "rank_correlation_within_signed": within,
            "worst_agreement_factor": factor, "points_within_1.3": int(sum(1 / 1.3 <= x <= 1.3 for x in ratios))}


# ---- the cost of a prediction against the run it predicts

_CHILD = r"""
import json, os, resource, sys, time
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})   # one core: no thread spins on a shared machine
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
args = json.loads(sys.argv[1])
import importlib
for m in args["preload"]:
    importlib.import_module(m)
if args["preload"]:   # numba's first dispatch in a process (its typing context) is start-up too
    from rapins_grav.gravity.interp import warm
    warm()
c_imports = cpu()
from rapins_grav.mission.config import load_scenario
if args["what"] == "predict":
    from rapins_grav.mission.predict import predict_scenario as call, prediction_summary as summary
else:
    from rapins_grav.mission.run import run_scenario as call
    summary = lambda res: res.summary
cfg = load_scenario(args["scenario"], args["overrides"])
c0, t0 = cpu(), time.perf_counter()
res = call(cfg, seed=args["seed"])
c1, t1 = cpu(), time.perf_counter()
s = summary(res)
print(json.dumps({"call_cpu_s": c1 - c0, "call_wall_s": t1 - t0, "process_cpu_s": c1, "imports_cpu_s": c_imports,
                  "stages_s": s.get("timing_s", {}), "bounds_m_rms": {b: s[b]["pcrb_m_rms"] for b in args["blocks"]}}))
"""


# imported by both processes before their clocks start (then the map sampler's numba kernel is loaded from its
# cache: numba's first dispatch in a process sets up its typing context), so that the call's CPU time is its
# arithmetic: the heavy third-party modules either command imports on its way, and the two commands' own modules,
# with those their calls import lazily (either command's: the same list for both; tests/test_predict_cost.py holds
# that a prediction's call imports none beyond it)
PRELOAD = ("numpy", "xarray", "scipy.fft", "scipy.linalg", "scipy.ndimage", "scipy.signal", "scipy.special", "gtsam",
           "numba", "dask", "threadpoolctl", "rapins_grav.mission.run", "rapins_grav.mission.fusion",
           "rapins_grav.mission.predict", "rapins_grav.gravity.environment", "rapins_grav.gravity.field",
           "rapins_grav.gravity.maps", "rapins_grav.gravity.wiener", "rapins_grav.gravity.gravimeter",
           "rapins_grav.ins.recursive_filters", "rapins_grav.estimation.map_field_kernel",
           "rapins_grav.estimation.pcrb_backward", "rapins_grav.estimation.batch", "rapins_grav.estimation.departure",
           "rapins_grav.estimation.fixed_lag", "rapins_grav.estimation.forward", "rapins_grav.estimation.integrity",
           "rapins_grav.estimation.monitor", "rapins_grav.estimation.node_posterior",
           "rapins_grav.estimation.windowed_batch", "rapins_grav.estimation.windowed_filter")


def _child(what: str, scenario, overrides, seed: int, blocks, preload=PRELOAD) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    args = {"what": what, "scenario": str(Path(scenario).resolve()), "overrides": list(overrides), "seed": seed,
            "blocks": list(blocks), "preload": list(preload)}
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(args)], capture_output=True, text=True, env=env,
                          cwd=ROOT)     # (`python -c` puts the working directory first on the path: this package's)
    line = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    if proc.returncode != 0 or not line.startswith("{"):
        err = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        raise RuntimeError(f"the {what} process failed: {err[-1] if err else proc.returncode}")
    return json.loads(line)


def against_run(scenario, overrides=(), seed: int | None = None) -> dict:
    """The prediction of `scenario` (a TOML path; `overrides` as --set) and the run it predicts, each in a fresh
    Python process pinned to one core (threads that wait by spinning, GTSAM's and BLAS's, would bill a loaded
    machine's waiting as CPU time), one after the other: CPU seconds of the call (`predict_scenario`, `run_scenario`;
    both processes import `PRELOAD` and load the map sampler's kernel first, so this is the calls' work, not their
    imports or numba's start-up) and of the whole process
    (interpreter and every import included), and the bounds (RMS of the horizontal PCRB, m) per summary block.

    Parameters
    ----------
    scenario : str or Path
    overrides : sequence of str
        dotted.key=value overrides.
    seed : int, optional
        The run's seed (default: the scenario's).

    Returns
    -------
    dict
        "predict", "run": each {call_cpu_s, call_wall_s, process_cpu_s (the prediction's from a second process
        without PRELOAD), imports_cpu_s, stages_s (the summary's timing_s), bounds_m_rms {block: m}};
        "cpu_ratio" (call), "process_cpu_ratio" and "bound_relative_difference" {block: predicted / run - 1}.
    """
    from rapins_grav.mission import estimators
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.scenario import parse_scenario

    sc = parse_scenario(load_scenario(scenario, list(overrides)))
    seed = sc.simulation.seed if seed is None else int(seed)
    solvers = sc.fusion.solvers if sc.fusion is not None else ()
    blocks = [e.output for e in estimators.registered() if e.graph and e.name in solvers]
    pred = _child("predict", scenario, overrides, seed, blocks)
    # the whole command's CPU: a prediction imports less than a run (the run's process imports little more than
    # it needs itself, PRELOAD being mostly the run's own imports)
    pred["process_cpu_s"] = _child("predict", scenario, overrides, seed, blocks, preload=())["process_cpu_s"]
    run = _child("run", scenario, overrides, seed, blocks)
    return {"scenario": str(scenario), "overrides": list(overrides), "seed": seed, "predict": pred, "run": run,
            "cpu_ratio": pred["call_cpu_s"] / run["call_cpu_s"],
            "process_cpu_ratio": pred["process_cpu_s"] / run["process_cpu_s"],
            "bound_relative_difference": {b: pred["bounds_m_rms"][b] / run["bounds_m_rms"][b] - 1 for b in blocks}}


def main(argv=None) -> int:
    from rapins_grav.errors import InputError
    from rapins_grav.mission.outputs import write_json

    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.prediction_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep_dir", help="output folder of a finished `rapins-grav sweep` (sweep.nc)")
    ap.add_argument("--sweep", default=None, help="the sweep TOML (default: the one sweep.nc names)")
    ap.add_argument("--out", default=None, help="report JSON (default SWEEP_DIR/prediction_check.json)")
    args = ap.parse_args(argv)
    try:
        if not (Path(args.sweep_dir) / "sweep.nc").is_file():
            raise InputError("has no sweep.nc (run the sweep first)", file=args.sweep_dir)
        rep = run_check(args.sweep_dir, args.sweep)
    except InputError as err:
        print(f"prediction_check: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out or Path(args.sweep_dir) / "prediction_check.json")
    write_json(rep, out)
    keys = list(rep["points"][0]["point"])
    print("| " + " | ".join(keys) + " | runs | achieved batch RMS | predicted PCRB (median / run 0) | ratio | "
          "run's PCRB | planner sigma | info trace |")
    print("|" + "---|" * (len(keys) + 7))
    for r in rep["points"]:
        print("| " + " | ".join(str(r["point"][k]) for k in keys) + f" | {r['runs']} | "
              f"{r['achieved_batch_rms_median_m']:.0f} | {r['pcrb_smoothing_rms_m']:.0f} / "
              f"{r['pcrb_smoothing_rms_m_first_run']:.0f} | {r['ratio_predicted_to_achieved']:.2f} | "
              f"{r['run_pcrb_rms_median_m']:.0f} | {r['planner_sigma_rms_m']:.0f} | {r['info_trace_mean']:.3g} |")
    print(f"\nworst agreement factor {rep['worst_agreement_factor']:.2f}; {rep['points_within_1.3']} of "
          f"{len(rep['points'])} points within 1.3")
    print("Spearman rank correlation with the achieved accuracy (signed: + = predicts in the expected direction):")
    for k, v in rep["rank_correlation"].items():
        print(f"  {k:34s} {v['spearman']:+.2f} (signed {v['signed']:+.2f})")
    for name, v in rep["rank_correlation_within_signed"].items():
        print(f"  signed, {name}: " + ", ".join(f"{k} {x:+.2f}" for k, x in v.items()))
    print("planner sigma / filtering PCRB of run 0's map (rms, final): " + "; ".join(
        "/".join(str(r["point"][k]) for k in keys) + f" {r['planner_over_filtering_pcrb_rms']:.2f}, "
        f"{r['planner_over_filtering_pcrb_final']:.2f}" for r in rep["points"]))
    print("achieved batch RMS per run: " + "; ".join(
        "/".join(str(r["point"][k]) for k in keys) + " " + ", ".join(f"{x:.0f}" for x in r["achieved_batch_rms_m_runs"])
        for r in rep["points"]))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
