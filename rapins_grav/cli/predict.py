"""`rapins-grav predict` and `rapins-grav plan`: the predicted PCRB of a scenario's route (no sensors simulated) and
routes planned through informative ground (mission.predict, mission.planning)."""

from __future__ import annotations

import math
import time
from pathlib import Path

from rapins_grav.errors import InputError
from rapins_grav.files import check_output_dir, check_output_file, check_readable


def cmd_predict(args) -> int:
    from rapins_grav.mission.config import load_scenario

    t0, c0 = time.perf_counter(), time.process_time()
    cfg = load_scenario(args.scenario, args.set)    # before the heavy imports: a bad scenario is refused at once
    if args.route:
        check_readable(args.route, "route TOML file (from `rapins-grav plan`)")
        if args.timing:
            raise InputError("times the prediction against the run of the scenario's own route: leave out --route",
                             key="--timing")
    c1 = time.process_time()
    from rapins_grav.mission.predict import predict_scenario, prediction_summary, write_prediction
    from rapins_grav.mission.scenario import parse_scenario

    c2 = time.process_time()

    if args.route:
        from rapins_grav.mission.route_planning import with_route

        keys = [s.split("=", 1)[0].strip() for s in args.set]
        cfg = with_route(cfg, args.route, keep_duration="duration_h" in keys, keep_keys=keys)
    sc = parse_scenario(cfg)
    out = check_output_dir(args.out or f"out/{sc.name}_predict", "--out")    # before the bound, not after it
    c3 = time.process_time()
    pred = predict_scenario(sc, seed=args.seed)
    c4 = time.process_time()
    write_prediction(pred, out, figures=not args.no_figures and sc.output.figures)
    c5 = time.process_time()
    s = prediction_summary(pred)
    f, o = s["batch"]["pcrb_m"], s["online"]["pcrb_m"]
    print(f"  scenario                     {sc.name} (seed {pred.seed}, {sc.duration_h:g} h)")
    print(f"  smoothing PCRB rms/max/final {f['rms']:.0f} / {f['max']:.0f} / {f['final']:.0f} m")
    print(f"  filtering PCRB rms/max/final {o['rms']:.0f} / {o['max']:.0f} / {o['final']:.0f} m")
    cpu = pred.timing_s["cpu"]
    print(f"  bound time                   {pred.timing_s['problem'] + pred.timing_s['bounds']:.2f} s (map "
          f"{pred.timing_s['map']:.2f} s; total with outputs {time.perf_counter() - t0:.2f} s; CPU of the stages "
          f"{cpu['total']:.2f} s)")
    print(f"  outputs                      {out}")
    if args.timing:   # this process's CPU by stage (the prediction's own from its timing_s)
        stages = {"scenario": c1 - c0 + c3 - c2, "imports": c2 - c1, **{k: v for k, v in cpu.items() if k != "total"},
                  "imports in the call, other": c4 - c3 - cpu["total"], "outputs": c5 - c4}
        print("  CPU by stage (this process)  " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()) + " s")
        _print_against_run(args, out)
    return 0


def _print_against_run(args, out: Path) -> None:
    """`predict --timing`: the prediction and the run it predicts, each in a fresh one-core process
    (`studies.prediction_check.against_run`); the figures also go to out/timing.json."""
    from rapins_grav.mission.outputs import write_json
    from rapins_grav.studies.prediction_check import against_run

    print("  timing against the run (same seed; each in a fresh process on one core; takes a run's time) ...",
          flush=True)
    r = against_run(args.scenario, args.set, seed=args.seed)
    p, q = r["predict"], r["run"]
    print(f"  CPU, prediction / run        call {p['call_cpu_s']:.2f} / {q['call_cpu_s']:.2f} s (ratio "
          f"{r['cpu_ratio']:.3f}); whole process {p['process_cpu_s']:.2f} / {q['process_cpu_s']:.2f} s (ratio "
          f"{r['process_cpu_ratio']:.3f})")
    stages = {"prediction, CPU": p["stages_s"].get("cpu", {}), "run, wall": q["stages_s"]}
    for what, st in stages.items():   # (a run's summary times its stages on the wall clock)
        print(f"  {what + ' by stage':28s} " + ", ".join(f"{k} {v:.2f}" for k, v in st.items() if not
                                                       isinstance(v, dict) and k not in ("total", "total_run")) + " s")
    for block, d in r["bound_relative_difference"].items():
        print(f"  PCRB rms [{block}], pred./run  {p['bounds_m_rms'][block]:.1f} / {q['bounds_m_rms'][block]:.1f} m "
              f"({100 * d:+.2f} %)")
    write_json(r, out / "timing.json")
    print(f"  wrote                        {out / 'timing.json'}")


def _point(text: str, key: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"expected LAT,LON in degrees, got {text!r}", key=key) from None
    if not (math.isfinite(a) and math.isfinite(b) and -90 < a < 90):
        raise InputError(f"expected LAT,LON in degrees with |LAT| < 90, got {text!r}", key=key)
    return a, b


def cmd_plan(args) -> int:
    from rapins_grav.mission.config import load_scenario

    start, goal = _point(args.from_, "--from"), _point(args.to, "--to")
    out = Path(args.out)
    if out.suffix.lower() != ".toml":
        raise InputError(f"expected a .toml file name for the route, got {args.out!r}", key="--out")
    check_output_file(out, "--out")
    check_readable(args.map, "map NetCDF")
    from rapins_grav.mission.scenario import parse_scenario

    # the cheap checks first, then the heavy imports
    sc = parse_scenario(load_scenario(args.scenario)) if args.scenario else None
    from rapins_grav.gravity.progress import EtaProgress
    from rapins_grav.mission.information import check_speed, read_map_file
    from rapins_grav.mission.route_planning import default_scenario_path, plan_on_map, route_gravity, write_route

    speed = check_speed(args.speed_m_s)
    mp = read_map_file(args.map)
    t0 = time.perf_counter()
    bar = EtaProgress("plan", "route search (share estimated from the search front)", 1.0)
    plan, info, model = plan_on_map(mp, start, goal, speed, cfg=sc, max_sigma_m=args.max_sigma_m,
                                    max_detour=args.max_detour, grid_km=args.grid_km, map_name=args.map,
                                    progress=bar.update)
    dt = time.perf_counter() - t0
    header = (f"planned by rapins-grav plan --map {args.map} --from {args.from_} --to {args.to} --speed-m-s "
              f"{speed:g}" + (f" --max-sigma-m {args.max_sigma_m:g}" if args.max_sigma_m is not None else "")
              + (f" --max-detour {args.max_detour:g}" if args.max_detour is not None else "")
              + (f" --scenario {args.scenario}" if args.scenario else "")
              + f"\nuse [route] as a scenario's route (duration_h = [plan].duration_h; [gravity]: the map and map error"
              f"\nthe plan assumed); check the prediction with the full bound (the same sensors, map and map error):"
              f"\n  rapins-grav predict {args.scenario or default_scenario_path()} --route {out.name}")
    depth = sc.route.depth_m if sc is not None else 100.0
    write_route(plan, out, depth_m=depth, header=header, gravity=route_gravity(args.map, mp, sc))
    print(f"  mode                      {plan.mode}")
    print(f"  waypoints                 {len(plan.waypoints_deg)}; length {plan.length_m / 1e3:.1f} km "
          f"(direct {plan.direct.length_m / 1e3:.1f} km, detour {plan.detour:.2f} x), {plan.duration_s / 3600:.2f} h")
    print(f"  predicted sigma final/max {plan.path.final_sigma_m:.0f} / {plan.path.max_sigma_m:.0f} m "
          f"(direct route {plan.direct.final_sigma_m:.0f} / {plan.direct.max_sigma_m:.0f} m)")
    print(f"  search                    {plan.labels} labels on a {plan.grid_km:.2f} km grid, {dt:.1f} s")
    print(f"  wrote                     {out}")
    if args.png:
        from rapins_grav.mission.information_figures import route_figure

        png = out.with_suffix(".png")
        route_figure(info, [("direct", [start[0], goal[0]], [start[1], goal[1]], "w"),
                            ("planned", plan.waypoints_deg[:, 0], plan.waypoints_deg[:, 1], "tab:red")], png,
                     title=f"planned: {plan.path.final_sigma_m:.0f} m final, detour {plan.detour:.2f} x; direct: "
                           f"{plan.direct.final_sigma_m:.0f} m")
        print(f"  wrote                     {png}")
    return 0


def add_predict_commands(sub) -> None:
    """Register `predict` and `plan` on the CLI's subparsers."""
    p = sub.add_parser("predict", help="predicted filtering and smoothing PCRB of a scenario's route (no sensors "
                       "simulated): summary.json, bound.nc, prediction.png")
    p.add_argument("scenario", help="scenario TOML file (with [gravity] and [fusion])")
    p.add_argument("--out", help="output folder (default out/<scenario name>_predict)")
    p.add_argument("--seed", type=int, help="run seed whose map realization to use (default simulation.seed)")
    p.add_argument("--set", action="append", default=[], metavar="dotted.key=value",
                   help="override a scenario value (TOML syntax), may repeat")
    p.add_argument("--route", help="route TOML (from `plan`) replacing the scenario's [route] and duration")
    p.add_argument("--no-figures", action="store_true", help="no prediction.png")
    p.add_argument("--timing", action="store_true", help="also run the mission it predicts (same seed) and compare "
                   "the CPU times and the bounds, each in a fresh one-core process (timing.json; takes a run's time)")
    p.set_defaults(func=cmd_predict)

    q = sub.add_parser("plan", help="plan a route through informative ground (least time under a sigma bound, or "
                       "least final sigma within a detour)")
    q.add_argument("--map", required=True, help="map NetCDF (e.g. from `map make`)")
    q.add_argument("--from", dest="from_", required=True, metavar="LAT,LON", help="start, degrees")
    q.add_argument("--to", required=True, metavar="LAT,LON", help="goal, degrees")
    q.add_argument("--speed-m-s", type=float, required=True, help="vehicle speed, m/s (> 0)")
    q.add_argument("--max-sigma-m", type=float, help="keep the predicted horizontal sigma below this, m")
    q.add_argument("--max-detour", type=float, help="route length at most this x the direct length (>= 1)")
    q.add_argument("--scenario", help="scenario TOML for the sensors (default scenarios/survey_lawnmower.toml)")
    q.add_argument("--grid-km", type=float, help="graph spacing, km (default: direct length / 40, >= 1.5 km)")
    q.add_argument("--out", required=True, help="route TOML to write")
    q.add_argument("--png", action="store_true", help="also write the routes over the information map (.png)")
    q.set_defaults(func=cmd_plan)
