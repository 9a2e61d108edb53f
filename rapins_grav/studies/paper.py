"""Our numbers beside the seed paper's (§3, Figs. 2-5; docs/paper.md).

`paper_comparison(seeds)` runs scenarios/paper_undamped.toml and paper_damped.toml for every seed and returns the
statistics over seeds; `python -m rapins_grav.studies.paper` prints them as a Markdown table.

The paper gives bounds for one (unstated) realization. A random realization crosses a bound at some time, so beside
each maximum we give the horizon over which the paper's bound holds: the first time the quantity exceeds the bound
(the whole record if never), median over seeds. Definitions:
- drift rate: least-squares slope through the origin of the horizontal position error over the first 24 h, nmi/h;
- "after the initial transient": from 15 min on (> 13 time constants 1/(zeta w_n) = 68 s of the 5 min damped loop;
  the initial 30" tilt has decayed by e^-13 by then);
- Schuler-line reduction: the largest pitch/roll spectral amplitude within +-15 % of the Schuler period (at the
  record's mean latitude), damped over undamped, the larger of pitch and roll, per seed.
The rate gyro's correlation time is not in the paper: the undamped drift rate is given for tau = 60 s (the
scenario) and 6 min.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rapins_grav.ins import earth
from rapins_grav.mission.config import load_scenario
from rapins_grav.units import ARCMIN, ARCSEC, HOUR
from rapins_grav.mission import evaluate as metrics
from rapins_grav.mission.run import run_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
TRANSIENT_S = 15 * 60.0
PAPER = {"drift_nmi_per_h": 3.0, "tilt_arcsec": 33.0, "azimuth_arcmin": 7.0, "position_m": 1130.0}


def _first_exceedance_h(t, x, bound, start_s=0.0):
    """Hours from the start until x first exceeds `bound` (at t >= start_s); the record length if never."""
    m = t >= start_s
    over = np.nonzero(x[m] > bound)[0]
    return float(t[m][over[0]] / HOUR) if over.size else float(t[-1] / HOUR)


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "median": float(np.median(v)),
            "min": float(v.min()), "max": float(v.max()), "values": [float(x) for x in v]}


def _run(name, seed, overrides=()):
    cfg = load_scenario(SCENARIOS / f"{name}.toml", list(overrides))
    return cfg, run_scenario(cfg, seed=seed, keep_internals=True).internals


def paper_comparison(seeds=range(8)) -> dict:
    """Statistics over `seeds` of the paper's quantities (see the module docstring). Returns a nested dict."""
    seeds = list(seeds)
    drift = {"tau_60s": [], "tau_6min": []}
    damped = {k: [] for k in ("tilt_max_arcsec", "tilt_holds_h", "azimuth_max_arcmin", "azimuth_holds_h",
                              "position_max_m", "position_holds_h", "position_max_24h_m", "schuler_ratio")}
    duration_h = None
    for seed in seeds:
        cfg_u, und = _run("paper_undamped", seed)
        _, und6 = _run("paper_undamped", seed, ["gyro.rate.markov_tau_h=0.1"])
        cfg_d, dmp = _run("paper_damped", seed)
        duration_h = cfg_d["duration_h"]
        for key, rec in (("tau_60s", und), ("tau_6min", und6)):
            e = rec["err"]
            drift[key].append(metrics.drift_rate_nmi_per_h(rec["traj"].time_s, e["err_north"], e["err_east"],
                                                           until_s=24 * HOUR))
        t = dmp["traj"].time_s
        e = dmp["err"]
        tilt = np.maximum(np.abs(e["err_pitch"]), np.abs(e["err_roll"])) / ARCSEC
        az = np.abs(e["err_azimuth"]) / ARCMIN
        hor = np.hypot(e["err_north"], e["err_east"])
        after = t >= TRANSIENT_S
        damped["tilt_max_arcsec"].append(float(tilt[after].max()))
        damped["tilt_holds_h"].append(_first_exceedance_h(t, tilt, PAPER["tilt_arcsec"], TRANSIENT_S))
        damped["azimuth_max_arcmin"].append(float(az.max()))
        damped["azimuth_holds_h"].append(_first_exceedance_h(t, az, PAPER["azimuth_arcmin"]))
        damped["position_max_m"].append(float(hor.max()))
        damped["position_max_24h_m"].append(float(hor[t <= 24 * HOUR].max()))
        damped["position_holds_h"].append(_first_exceedance_h(t, hor, PAPER["position_m"]))
        ts = earth.schuler_period(float(np.mean(dmp["traj"].lat_rad)))
        d = slice(None, None, 10)
        ratio = max(metrics.band_amplitude(t[d], dmp["err"][k][d], ts, 0.15)
                    / metrics.band_amplitude(t[d], und["err"][k][d], ts, 0.15) for k in ("err_pitch", "err_roll"))
        damped["schuler_ratio"].append(float(ratio))
    return {
        "seeds": seeds,
        "duration_h": duration_h,
        "paper": dict(PAPER),
        "undamped_drift_nmi_per_h": {k: _stats(v) for k, v in drift.items()},
        "damped": {k: _stats(v) for k, v in damped.items()},
    }


def markdown_table(res: dict) -> str:
    """The comparison as a Markdown table (statistics over seeds)."""
    u = res["undamped_drift_nmi_per_h"]
    d = res["damped"]
    dur = res["duration_h"]
    n = len(res["seeds"])

    def holds(s):
        return "whole record" if s["median"] >= dur - 1e-9 else f"first {s['median']:.1f} h"

    def mm(s, fmt):
        return f"{s['mean']:{fmt}} ± {s['std']:{fmt}} (range {s['min']:{fmt}}-{s['max']:{fmt}})"

    rows = [
        ("Undamped drift rate, first 24 h", "about 3 nmi/h",
         f"{mm(u['tau_60s'], '.2f')} nmi/h", "rate-gyro tau = 60 s (scenario)"),
        ("  same, rate-gyro tau = 6 min", "(tau not given)", f"{mm(u['tau_6min'], '.2f')} nmi/h",
         "sensitivity: the paper does not give tau"),
        ("Damped max pitch/roll after 15 min", "< 33\"", f"{mm(d['tilt_max_arcsec'], '.1f')}\"",
         f"< 33\" holds for the {holds(d['tilt_holds_h'])} (median)"),
        ("Damped max azimuth error", "< 7'", f"{mm(d['azimuth_max_arcmin'], '.1f')}'",
         f"< 7' holds for the {holds(d['azimuth_holds_h'])} (median)"),
        (f"Damped max position error, {dur:g} h", "< 1130 m", f"{mm(d['position_max_m'], '.0f')} m",
         f"< 1130 m holds for the {holds(d['position_holds_h'])} (median)"),
        ("Damped max position error, 24 h", "< 1130 m", f"{mm(d['position_max_24h_m'], '.0f')} m", ""),
        ("Schuler line, damped / undamped", "\"smoothed out\"",
         f"{d['schuler_ratio']['median'] * 100:.2f} % median (max {d['schuler_ratio']['max'] * 100:.2f} %)",
         "largest pitch/roll amplitude within ±15 % of T_s"),
    ]
    head = f"| Quantity | Paper | rapins-grav ({n} seeds, mean ± std) | Note |\n|---|---|---|---|\n"
    return head + "\n".join(f"| {a} | {b} | {c} | {e} |" for a, b, c, e in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rapins_grav.studies.paper",
                                description="Our numbers beside the seed paper's, as a Markdown table.")
    p.add_argument("--seeds", type=int, default=8, help="number of seeds (0 .. n-1), default 8")
    args = p.parse_args(argv)
    res = paper_comparison(range(args.seeds))
    print(markdown_table(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
