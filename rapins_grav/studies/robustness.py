"""Fault-injection study: the fused RMS with map blunders or gravimeter outliers over the same seed's clean run.

Each case is run seed by seed beside the clean run of the same seed (the truth, sensors and map error draws are the
same; only the `[faults]` stream corrupts the map or the readings), so the ratio faulty / clean isolates the fault.
The cases are those of the issue that introduced the screen (docs/robustness.md): 5 % of the map's nodes off by
+-20 mGal, 1 % at 20 mGal, 5 % at 5 mGal, 5 % of the gravimeter readings off by +-20 mGal, and the first case with
the screen switched off (what the fusion did before) with the Huber, no and Cauchy kernels.

    python -m rapins_grav.studies.robustness [--seeds 10] [--duration-h 8] [--workers 2] [--out out/robustness]

Prints one row per case (median and maximum ratio, batch and online) and writes robustness.json atomically.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write
from rapins_grav.mission.estimators import graph_outputs

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "survey_lawnmower.toml"

# case id -> overrides: map<percent of nodes>x<mGal>, grav<percent of readings>x<mGal>
CASES = {
    "clean": [],
    "map5x20": ["faults.map_blunder_fraction=0.05", "faults.map_blunder_mgal=20"],
    "map1x20": ["faults.map_blunder_fraction=0.01", "faults.map_blunder_mgal=20"],
    "map5x5": ["faults.map_blunder_fraction=0.05", "faults.map_blunder_mgal=5"],
    "grav5x20": ["faults.gravimeter_outlier_fraction=0.05", "faults.gravimeter_outlier_mgal=20"],
    "map5x20_noscreen": ["faults.map_blunder_fraction=0.05", "faults.map_blunder_mgal=20",
                                     "fusion.map_screening=false", "fusion.estimators=['batch']"],
    # both screens off on the clean data: ratio ~1 means the screens cost nothing where there is no fault
    "clean_noscreen": ["fusion.map_screening=false", "fusion.reading_screening=false"],
    # the kernels alone (no screen): Huber is the default above; none and Cauchy show what the kernel buys
    "map5x20_noscreen_nokernel": ["faults.map_blunder_fraction=0.05", "faults.map_blunder_mgal=20",
                                  "fusion.map_screening=false", "fusion.estimators=['batch']", "fusion.robust='none'"],
    "map5x20_noscreen_cauchy": ["faults.map_blunder_fraction=0.05", "faults.map_blunder_mgal=20",
                                "fusion.map_screening=false", "fusion.estimators=['batch']", "fusion.robust='cauchy'"],
}


def _one(job):
    """(case, seed, scenario, overrides) -> (case, seed, (RMS m of each factor-graph solver, in `graph_outputs()`
    order: batch, online; None for one that did not run), INS RMS m)."""
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.run import run_scenario

    case, seed, scenario, overrides = job
    r = run_scenario(load_scenario(scenario, ["output.figures=false", *overrides]), seed=seed)
    s = r.summary
    solvers = tuple(s[k]["position_error_m"]["rms"] if s.get(k) else None for k in graph_outputs())
    return case, seed, solvers, s["ins"]["position_error_m"]["rms"]


def run_study(seeds, duration_h=8.0, workers=1, scenario=SCENARIO, cases=CASES, log=print, overrides=()):
    """RMS per case and seed and the ratios to the clean run: dict case -> {batch, online, ins: lists}, ratios.
    `overrides`: --set values applied to every case (another area or map resolution)."""
    jobs = [(c, s, str(scenario), [f"duration_h={duration_h}", *overrides, *ov]) for c, ov in cases.items()
            for s in seeds]
    rms = {c: {} for c in cases}
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else contextlib.nullcontext() as pool:
        results = pool.map(_one, jobs) if pool is not None else map(_one, jobs)
        for i, (c, s, solvers, ins) in enumerate(results, 1):
            rms[c][s] = (*solvers, ins)
            log(f"[{i}/{len(jobs)}] {c}, seed {s}: "
                + ", ".join(f"{k} {v:.0f} m" for k, v in zip(graph_outputs(), solvers) if v))
    out = {"scenario": Path(scenario).name, "duration_h": duration_h, "seeds": list(seeds), "set": list(overrides),
           "cases": {}}
    clean = rms["clean"]
    for c in cases:
        row = {f"{est}_rms_m": [rms[c][s][k] for s in seeds] for k, est in enumerate(graph_outputs())}
        row["ins_rms_m"] = [rms[c][s][-1] for s in seeds]
        if c != "clean":
            for k, est in enumerate(graph_outputs()):
                r = [rms[c][s][k] / clean[s][k] for s in seeds if rms[c][s][k] is not None]
                row[f"{est}_ratio"] = r
                row[f"{est}_ratio_median"] = float(np.median(r)) if r else None
                row[f"{est}_ratio_max"] = float(np.max(r)) if r else None
        out["cases"][c] = row
    return out


def table(out) -> str:
    lines = [f"{'case':26s} {'batch med':>9s} {'max':>6s} {'online med':>10s} {'max':>6s}   (ratio to the clean run, "
             f"{len(out['seeds'])} seeds, {out['duration_h']:g} h {out['scenario']}"
             + "".join(f" --set {v}" for v in out.get("set", [])) + ")"]
    c0 = out["cases"]["clean"]
    lines.append(f"{'clean median RMS m':26s} {np.median(c0['batch_rms_m']):9.0f} {'':6s} "
                 f"{np.median([v for v in c0['online_rms_m'] if v]):10.0f}   INS {np.median(c0['ins_rms_m']):.0f} m")
    f = lambda v, w: f"{v:{w}.2f}" if v is not None else f"{'-':>{w}s}"
    for c, row in out["cases"].items():
        if c == "clean":
            continue
        lines.append(f"{c:26s} {f(row['batch_ratio_median'], 9)} {f(row['batch_ratio_max'], 6)} "
                     f"{f(row['online_ratio_median'], 10)} {f(row['online_ratio_max'], 6)}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rapins_grav.studies.robustness", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=10, help="number of seeds (1..N; default 10)")
    p.add_argument("--duration-h", type=float, default=8.0, help="mission length in hours (default 8)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--cases", default=",".join(CASES),
                   help=f"comma-separated case ids (default all: {','.join(CASES)}; clean is always run)")
    p.add_argument("--set", action="append", default=[], metavar="dotted.key=value",
                   help="override a scenario value for every case (TOML syntax), may repeat")
    p.add_argument("--out", default="out/robustness", help="folder for robustness.json (default out/robustness)")
    a = p.parse_args(argv)
    if a.seeds < 1 or a.workers < 1 or not np.isfinite(a.duration_h) or a.duration_h <= 0:
        print("robustness: --seeds and --workers must be >= 1 and --duration-h a positive number of hours",
              file=sys.stderr)
        return 2
    wanted = [c.strip() for c in a.cases.split(",") if c.strip()]
    unknown = [c for c in wanted if c not in CASES]
    if unknown:
        print(f"robustness: unknown case {unknown[0]!r} in --cases (known: {', '.join(CASES)})", file=sys.stderr)
        return 2
    cases = {c: CASES[c] for c in CASES if c == "clean" or c in wanted}
    from rapins_grav.errors import InputError
    from rapins_grav.mission.config import load_scenario
    try:   # bad --set values are one sentence, before anything runs
        load_scenario(SCENARIO, [f"duration_h={a.duration_h}", *a.set])
    except InputError as exc:
        print(f"robustness: {exc}", file=sys.stderr)
        return 2
    out = run_study(list(range(1, a.seeds + 1)), a.duration_h, a.workers, cases=cases, overrides=a.set,
                    log=lambda m: print(m, file=sys.stderr, flush=True))
    print(table(out))
    path = Path(a.out) / "robustness.json"
    atomic_write(path, lambda t: Path(t).write_text(json.dumps(out, indent=1, allow_nan=False)))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
