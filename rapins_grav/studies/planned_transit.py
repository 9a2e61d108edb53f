"""Study: a route planned through informative ground against the direct one, in a Monte Carlo of the full system.

    python -m rapins_grav.studies.planned_transit [--runs 20] [--workers 2] [--out out/planned_transit]

1. the map of the scenario's run seed (scenarios/planned_transit.toml: 129 km north over the flat zone of
   transit_rough_flat_rough, beside its rough zone);
2. `plan` on it: least final predicted sigma within a detour of --max-detour (1.3) -> planned_route.toml;
3. the full PCRB of both routes (`predict`, the run's own model) beside the planner's sigma;
4. a Monte Carlo of `--runs` seeds per route (common random numbers: run r has the same sensors, current,
   gravimeter noise and map-error draw on both routes; every run draws its own map error, the plan was made on
   one), batch and fixed-lag smoothers;
5. summary.json (every number, the checks of docs/planning.md) and planned_transit.png.

Runs are written to DIR/runs/ as they finish (atomically); rerunning resumes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from rapins_grav.mission.estimators import graph_outputs

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "planned_transit.toml"
ROOT_SEED = 20240613


def _run_one(task: dict) -> dict:
    """One Monte Carlo run: the errors the summary reports and the batch error against time."""
    from rapins_grav.mission.run import run_scenario

    t0 = time.perf_counter()
    res = run_scenario(task["scenario"], seed=task["seed"], progress=False)
    s, ds = res.summary, res.dataset
    e = np.hypot(ds["err_north_batch"].values, ds["err_east_batch"].values)
    solvers = graph_outputs()   # batch, online: their errors, bounds and NEES under their output names
    return {"route": task["route"], "run": task["run"], "seed": task["seed"],
            "ins_final_m": s["ins"]["position_error_m"]["final"],
            **{k: s[k]["position_error_m"] for k in solvers},
            **{f"{k}_pcrb_rms_m": s[k]["pcrb_m_rms"] for k in solvers},
            **{f"{k}_nees_mean": s[k]["nees_mean"] for k in solvers},
            "epoch_time_s": ds["epoch_time"].values.tolist(), "batch_error_m": e.tolist(),
            "run_time_s": time.perf_counter() - t0}


def _median(xs):
    return float(np.median(np.asarray(xs, float)))


def _rms(xs):
    return float(np.sqrt(np.mean(np.asarray(xs, float) ** 2)))


def run_study(*, runs: int = 20, workers: int = 2, out="out/planned_transit", max_detour: float = 1.3,
              grid_km: float | None = None, scenario=SCENARIO, progress: bool = True) -> dict:
    """The study (see the module docstring); returns the summary dict (also written to DIR/summary.json)."""
    from rapins_grav.gravity.environment import build_environment
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.outputs import write_json
    from rapins_grav.mission.route_planning import plan_on_map, with_route, write_route
    from rapins_grav.mission.predict import predict_scenario
    from rapins_grav.mission.run import map_seed

    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    cfg = load_scenario(scenario)   # the raw table: the planned route is written into a copy of it
    sc = check_scenario(cfg)
    wps = sc.route.table["waypoints"]
    start, goal = tuple(wps[0]), tuple(wps[-1])
    seed0 = sc.simulation.seed
    env = build_environment(sc.gravity, map_seed(seed0), sc.source)
    t0 = time.perf_counter()
    plan, info, model = plan_on_map(env.map, start, goal, sc.route.speed_m_s, cfg=sc, max_detour=max_detour,
                                    grid_km=grid_km, map_name=f"{Path(sc.gravity.area).stem} map of seed {seed0}")
    t_plan = time.perf_counter() - t0
    route_file = out / "planned_route.toml"
    write_route(plan, route_file, header=f"planned by python -m rapins_grav.studies.planned_transit (max detour "
                                         f"{max_detour:g}) on the map of run seed {seed0}")
    cfgs = {"direct": sc, "planned": check_scenario(with_route(cfg, route_file))}
    preds = {k: predict_scenario(c, env=env) for k, c in cfgs.items()}
    paths = {"planned": plan.path, "direct": plan.direct}
    n_now, t_mc, recs = _monte_carlo(out, cfgs, runs, workers, progress)

    summary = {"scenario": sc.name, "runs": runs, "root_seed": ROOT_SEED, "max_detour": max_detour,
               "plan": {"waypoints_deg": plan.waypoints_deg.tolist(), "length_km": plan.length_m / 1e3,
                        "direct_length_km": plan.direct.length_m / 1e3, "detour": plan.detour,
                        "duration_h": plan.duration_s / 3600.0, "grid_km": plan.grid_km,
                        "labels_expanded": plan.labels, "planning_time_s": t_plan},
               "timing_s": {"planning": t_plan, "monte_carlo": t_mc, "runs_now": n_now}}
    for name in cfgs:
        summary[name] = _route_summary(cfgs[name], recs[name], preds[name], paths[name])
    summary["checks"] = _checks(summary, cfgs, plan, max_detour)
    write_json(summary, out / "summary.json")
    _figure(info, plan, preds, recs, paths, out / "planned_transit.png")
    return summary


def _monte_carlo(out: Path, cfgs: dict, runs: int, workers: int, progress: bool) -> tuple[int, float, dict]:
    """The Monte Carlo runs of each route (common seeds; a run whose record DIR/runs/<route>_rNNNN.json holds its
    seed is kept): the number of runs done now, their wall time (s), and every run's record by route."""
    from rapins_grav.mission.outputs import write_json
    from rapins_grav.studies.sweep import run_seed

    tasks = []
    for r in range(runs):
        seed = run_seed(ROOT_SEED, 0, r, common=True)
        for name, c in cfgs.items():
            rec = out / "runs" / f"{name}_r{r:04d}.json"
            if rec.is_file() and json.loads(rec.read_text()).get("seed") == seed:
                continue
            tasks.append({"route": name, "run": r, "seed": seed, "scenario": c, "file": str(rec)})
    t0 = time.perf_counter()
    done = 0
    if tasks:
        with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
            for task, res in zip(tasks, pool.map(_run_one, [{k: v for k, v in t.items() if k != "file"}
                                                           for t in tasks])):
                write_json(res, Path(task["file"]))
                done += 1
                if progress:
                    print(f"\r  {done}/{len(tasks)} runs", end="", file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
    t_mc = time.perf_counter() - t0
    recs = {name: [json.loads((out / "runs" / f"{name}_r{r:04d}.json").read_text()) for r in range(runs)]
            for name in cfgs}
    return len(tasks), t_mc, recs


def _route_summary(sc, rs: list[dict], pred, path) -> dict:
    """One route's summary (its mission.scenario.Scenario `sc`): its duration (h), the planner's sigma (m), the
    predicted bounds (m) and the medians and rms of the runs' final and rms errors (m) and NEES."""
    from rapins_grav.mission.predict import prediction_summary

    ps = prediction_summary(pred)
    return {
        "duration_h": sc.duration_h,
        "planner_sigma_m": {"final": path.final_sigma_m, "max": path.max_sigma_m, "rms": path.rms_sigma_m},
        "pcrb_filtering_m": ps["online"]["pcrb_m"], "pcrb_smoothing_m": ps["batch"]["pcrb_m"],
        "batch_final_m": {"median": _median([x["batch"]["final"] for x in rs]),
                          "rms": _rms([x["batch"]["final"] for x in rs])},
        "batch_rms_m": {"median": _median([x["batch"]["rms"] for x in rs])},
        "online_final_m": {"median": _median([x["online"]["final"] for x in rs]),
                           "rms": _rms([x["online"]["final"] for x in rs])},
        "online_rms_m": {"median": _median([x["online"]["rms"] for x in rs])},
        "ins_final_m": {"median": _median([x["ins_final_m"] for x in rs])},
        "batch_nees_mean_median": _median([x["batch_nees_mean"] for x in rs]),
    }


def _checks(summary: dict, cfgs: dict, plan, max_detour: float) -> dict:
    """The study's checks: the planned route's final error against the direct one's, its detour, and the planner's
    sigma and the PCRB against the Monte Carlo rms (ratios with their limits)."""
    d, p = summary["direct"], summary["planned"]
    return {
        "final_error_ratio_planned_to_direct": p["batch_final_m"]["median"] / d["batch_final_m"]["median"],
        "final_error_ratio_at_most": 0.5,
        "detour": plan.detour, "detour_at_most": max_detour,
        "planner_final_sigma_over_mc_rms_final": {k: summary[k]["planner_sigma_m"]["final"]
                                                  / summary[k]["batch_final_m"]["rms"] for k in cfgs},
        "planner_final_sigma_over_pcrb_final": {k: summary[k]["planner_sigma_m"]["final"]
                                                / summary[k]["pcrb_filtering_m"]["final"] for k in cfgs},
        "pcrb_final_over_mc_rms_final": {k: summary[k]["pcrb_filtering_m"]["final"]
                                         / summary[k]["batch_final_m"]["rms"] for k in cfgs},
        "agreement_factor_at_most": 1.3,
    }


def _figure(info, plan, preds, recs, paths, path):
    from rapins_grav.mission.information_figures import _image, _range
    from rapins_grav.mission.figures import plt, save_figure

    fig, (a0, a1) = plt.subplots(1, 2, figsize=(14, 5), gridspec_kw={"width_ratios": [1.0, 1.2]})
    lo, hi = _range([info], "info_trace", "log")
    im = _image(a0, info, "info_trace", "log", lo, hi)
    fig.colorbar(im, ax=a0, shrink=0.85, label="information [m$^{-2}$ km$^{-1}$]")
    colours = {"direct": "w", "planned": "tab:red"}
    for name, pr in preds.items():
        a0.plot(np.degrees(pr.lon_rad), np.degrees(pr.lat_rad), color=colours[name], lw=1.5, label=name)
    a0.legend(fontsize=8)
    a0.set_xlim(info["lon"].values[0], info["lon"].values[-1])
    a0.set_xlabel("lon [deg]")
    a0.set_ylabel("lat [deg]")
    a0.set_title("information map and routes", fontsize=10)
    for name, rs in recs.items():
        c = "k" if name == "direct" else "tab:red"
        t = np.asarray(rs[0]["epoch_time_s"]) / 3600.0
        n = min(len(x["batch_error_m"]) for x in rs)
        e = np.array([x["batch_error_m"][:n] for x in rs])
        a1.plot(t[:n], np.sqrt(np.mean(e ** 2, axis=0)), color=c, lw=1.6, label=f"{name}: MC RMS batch error")
        a1.plot(preds[name].epoch_time_s / 3600.0, preds[name].sigma_filtering_m, color=c, ls="--", lw=1.0,
                label=f"{name}: filtering PCRB")
        a1.plot(paths[name].time_s / 3600.0, paths[name].sigma_m, color=c, ls=":", lw=1.4,
                label=f"{name}: planner sigma")
    a1.set_xlabel("time [h]")
    a1.set_ylabel("horizontal error / sigma [m]")
    a1.set_ylim(bottom=0)
    a1.grid(alpha=0.3)
    a1.legend(fontsize=7)
    a1.set_title(f"{len(next(iter(recs.values())))} runs per route; detour {plan.detour:.2f} x", fontsize=10)
    fig.tight_layout()
    save_figure(fig, Path(path))


def main(argv=None) -> int:
    from rapins_grav.errors import InputError

    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.planned_transit", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=20, help="Monte Carlo runs per route")
    ap.add_argument("--workers", type=int, default=2, help="worker processes")
    ap.add_argument("--out", default="out/planned_transit", help="output folder (rerun to resume)")
    ap.add_argument("--max-detour", type=float, default=1.3)
    ap.add_argument("--grid-km", type=float, default=None)
    args = ap.parse_args(argv)
    try:
        if args.runs < 1 or args.workers < 1:
            raise InputError("expected --runs and --workers of at least 1", key="--runs")
        s = run_study(runs=args.runs, workers=args.workers, out=args.out, max_detour=args.max_detour,
                      grid_km=args.grid_km)
    except InputError as err:
        print(f"planned_transit: error: {err}", file=sys.stderr)
        return 2
    c = s["checks"]
    for name in ("direct", "planned"):
        r = s[name]
        print(f"  {name:8s} {r['duration_h']:.2f} h: MC median final batch error {r['batch_final_m']['median']:.0f} m "
              f"(RMS {r['batch_final_m']['rms']:.0f}), median RMS {r['batch_rms_m']['median']:.0f} m; planner sigma "
              f"final {r['planner_sigma_m']['final']:.0f} m, filtering PCRB final {r['pcrb_filtering_m']['final']:.0f}"
              f" m; INS final {r['ins_final_m']['median']:.0f} m")
    print(f"  final-error ratio planned / direct {c['final_error_ratio_planned_to_direct']:.2f} (<= 0.5) at a detour "
          f"of {c['detour']:.2f} x (<= {c['detour_at_most']:g})")
    print("  planner final sigma / MC RMS final: " + ", ".join(f"{k} {v:.2f}" for k, v in
                                                               c["planner_final_sigma_over_mc_rms_final"].items()))
    print(f"  wrote {Path(args.out) / 'summary.json'}, {Path(args.out) / 'planned_transit.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
