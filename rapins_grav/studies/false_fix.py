"""Diagnosis of false fixes: why a smoother leaves the INS solution for a wrong one (docs/false_fix.md).

The measures it uses (arrays in, numbers out) are `studies.fix_diagnostics`; this module adds the case (one run
with its problem, truth and solutions), the diagnosis tables and:

* `evidence`: the gravity likelihood ratio of a solution against the INS and the misleading fraction under the
  solution-separation protection level of docs/false_fix.md.

    python -m rapins_grav.studies.false_fix scan --seeds 1-30
    python -m rapins_grav.studies.false_fix diagnose --seeds 9,4,1
    python -m rapins_grav.studies.false_fix ins-mc --runs 100
    python -m rapins_grav.studies.false_fix evidence --seeds 1-30

print Markdown tables (the numbers of docs/false_fix.md). The case is the 8 h abyssal-plain survey
(`CASE_OVERRIDES` on scenarios/survey_lawnmower.toml); ``--set key=value`` adds overrides.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

import numpy as np

from pathlib import Path

from rapins_grav.estimation.problem import FusionProblem, sample_map_safe, true_position
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.estimators import graph_outputs
from rapins_grav.mission.run import run_scenario
from rapins_grav.studies.fix_diagnostics import (OffsetPosterior, curvature_term, filtered_position_sigma,
                                                 ins_consistency, map_hessian, offset_posterior,
                                                 open_loop_position_cov, profile_cost, window_information)

SCENARIO = str(Path(__file__).resolve().parents[2] / "scenarios" / "survey_lawnmower.toml")
CASE_OVERRIDES = ["duration_h=8", 'gravity.area="abyssal_plain"', "output.figures=false"]


# ----------------------------------------------------------------------------------------------------------------
# the case: one run with its problem, truth and solutions


@dataclass
class Case:
    seed: int
    summary: dict
    ds: object                      # result Dataset
    parts: object                   # mission.measurement.ProblemParts
    truth_epoch_m: np.ndarray       # (K, 2) true horizontal error of the INS at the epochs (INS - true)
    batch_epoch_m: np.ndarray       # (K, 2) the batch's estimated error
    online_epoch_m: np.ndarray
    batch_cov_m2: np.ndarray        # (K, 2, 2)


def load_case(seed: int, overrides=(), scenario: str = SCENARIO) -> Case:
    """Run the case for `seed` and rebuild its fusion problem (the same function the run used)."""
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.measurement import build_problem

    sc = check_scenario(load_scenario(scenario, list(CASE_OVERRIDES) + list(overrides)))
    r = run_scenario(sc, seed=seed, keep_internals=True)
    it = r.internals
    parts = build_problem(sc, nav=it["nav"], env=it["env"], meas=it["meas"], gains=it["gains"])
    ds = r.dataset
    tru = np.column_stack([ds["err_north_ins_epoch"].values, ds["err_east_ins_epoch"].values])

    def est(tag):
        return tru - np.column_stack([ds[f"err_north_{tag}"].values, ds[f"err_east_{tag}"].values])

    sn, se, cne = (ds[f"{k}_batch"].values for k in ("sigma_north", "sigma_east", "cov_ne"))
    cov = np.stack([np.stack([sn ** 2, cne], -1), np.stack([cne, se ** 2], -1)], -2)
    return Case(seed, r.summary, ds, parts, tru, est("batch"), est("online"), cov)


def _windows(p: FusionProblem, window_s: float) -> list:
    t = p.meas_time_s
    edges = np.arange(t[0], t[-1] + 1e-9, window_s)
    out = [np.flatnonzero((t >= a) & (t < a + window_s)) for a in edges]
    return [w for w in out if w.size >= 10]


def map_error_sigma_eff(parts, window_s: float) -> float:
    """The correlated map error as white noise over a window: sigma_emap x sqrt(min(tau, window) / interval)
    (n correlated samples carry ~ window / tau independent values)."""
    n = parts.noise
    tau = n["map_error_state_tau_s"]
    return n["map_error_state_sigma_mgal"] * math.sqrt(max(1.0, min(tau, window_s) / n["measurement_interval_s"]))


def diagnose(case: Case, *, window_s: float = 3600.0, grid_half_m: float = 12000.0, grid_step_m: float = 250.0,
             progress=None) -> dict:
    """The measurements of docs/false_fix.md for one case: costs, windows (information, grid posterior, batch),
    noise at the truth, curvature."""
    parts = case.parts
    pt = parts.temporal
    K = pt.n_epochs
    out = {"seed": case.seed}
    # a. the cost at the truth, the batch, the online solution and the INS
    for name, e in (("truth", case.truth_epoch_m), ("batch", case.batch_epoch_m), ("ins", np.zeros((K, 2)))):
        out[f"cost_{name}"] = profile_cost(pt, e)
    # b. the INS-alone covariance at the truth of this run
    P_ol = open_loop_position_cov(pt)
    nees_ins = np.einsum("ki,kij,kj->k", case.truth_epoch_m, np.linalg.inv(P_ol), case.truth_epoch_m)
    out["ins_nees_mean"] = float(nees_ins.mean())
    out["ins_nees_final"] = float(nees_ins[-1])
    sig = {name: filtered_position_sigma(pt, e, use_map=um) for name, e, um in
           (("map_at_batch", case.batch_epoch_m, True), ("map_at_truth", case.truth_epoch_m, True),
            ("linear_only", case.batch_epoch_m, False))}
    out["filtered_sigma_final_m"] = {k: float(v[-1]) for k, v in sig.items()} | {
        "ins": float(np.sqrt(np.trace(P_ol[-1]) / 2)), "batch_smoothed": float(np.sqrt(np.trace(case.batch_cov_m2[-1]) / 2))}
    # c. windows: information, grid posterior on the batch track, where the truth and the batch are
    out["windows"] = window_table(case, P_ol, window_s=window_s, grid_half_m=grid_half_m,
                                  grid_step_m=grid_step_m, progress=progress)
    # d. noise at the truth: map - truth and gravimeter - truth along the true track
    em_truth = case.truth_epoch_m[pt.meas_epoch]
    ds = case.ds
    lat_t, lon_t = true_position(pt.meas_lat_ins_rad, pt.meas_lon_ins_rad, em_truth[:, 0], em_truth[:, 1])
    v_t, _, _, ok = sample_map_safe(pt.map_sample, lat_t, lon_t)
    tm = ds["meas_time"].values if "meas_time" in ds.coords else None
    truth_dg = np.interp(pt.meas_time_s, tm, ds["dg_true_m"].values)
    map_err = v_t - truth_dg
    grav_err = pt.meas_value_mgal - truth_dg
    # the gravimeter's own noise: minus its linear terms at the true INS errors (Eotvos from the velocity errors,
    # normal gravity from the north error); what remains is the sensor and its processing (and a constant bias)
    from rapins_grav.ins.state_layout import INS

    tt = ds["time"].values
    lin_true = sum(pt.meas_linear[:, i] * np.interp(pt.meas_time_s, tt, ds[v].values)
                   for i, v in ((INS.vel_e, "err_vel_e_ins"), (INS.vel_n, "err_vel_n_ins"),
                                (INS.north, "err_north_ins")))
    noise = grav_err - lin_true
    noise = noise - np.mean(noise)
    n = parts.noise
    out["noise"] = dict(
        map_minus_truth_sd_mgal=float(np.nanstd(map_err)), map_minus_truth_mean_mgal=float(np.nanmean(map_err)),
        map_minus_truth_corr_time_s=_corr_time(map_err, n["measurement_interval_s"]),
        gravimeter_minus_truth_sd_mgal=float(np.std(grav_err - np.mean(grav_err))),
        gravimeter_minus_truth_corr_time_s=_corr_time(grav_err - np.mean(grav_err), n["measurement_interval_s"]),
        gravimeter_noise_sd_mgal=float(np.std(noise)),
        gravimeter_noise_corr_time_s=_corr_time(noise, n["measurement_interval_s"]),
        gravimeter_linear_terms_sd_mgal=float(np.std(lin_true)),
        budget_map_sigma_mgal=n["map_error_state_sigma_mgal"], budget_map_tau_s=n["map_error_state_tau_s"],
        budget_white_sigma_mgal=float(np.median(pt.meas_sigma_mgal)),
        budget_gravimeter_sigma_mgal=n["gravimeter_sigma_mgal"],
        map_signal_sd_mgal=float(np.std(truth_dg)),
        **_roughness_split(pt, lat_t, lon_t, map_err))
    # e. curvature the linearization drops, with the INS and the batch covariances
    H = map_hessian(pt.map_sample, lat_t, lon_t)
    curv = {}
    for name, cov in (("ins", P_ol[pt.meas_epoch]), ("batch", case.batch_cov_m2[pt.meas_epoch])):
        mean_b, sd_b = curvature_term(H, cov)
        curv[name] = dict(mean_abs_mgal_median=float(np.median(np.abs(mean_b))), sd_mgal_median=float(np.median(sd_b)),
                          sd_mgal_p90=float(np.percentile(sd_b, 90)),
                          frac_sd_above_sigma=float(np.mean(sd_b > pt.meas_sigma_mgal)))
    out["curvature"] = curv
    out["iterations"] = case.summary["batch"]["iterations"]
    return out


def window_table(case: Case, P_ol: np.ndarray, *, window_s: float, grid_half_m: float, grid_step_m: float,
                 progress=None) -> list[dict]:
    """Per window of the track: the INS sigma, the map-only sigma (Fisher information of a constant offset, map error
    correlated / white), the CRLB with the INS prior, the batch's sigma and error, the grid posterior of an offset
    on the batch track (sigma, modes, log density at the truth, the INS and the batch)."""
    parts = case.parts
    pt = parts.temporal
    me = map_error_sigma_eff(parts, window_s)
    em_truth = case.truth_epoch_m[pt.meas_epoch]
    em_batch = case.batch_epoch_m[pt.meas_epoch]
    wins = _windows(pt, window_s)
    info = window_information(pt, em_truth, wins, extra_sigma_mgal=me)
    info_w = window_information(pt, em_truth, wins, extra_sigma_mgal=parts.noise["map_error_state_sigma_mgal"])
    from rapins_grav.estimation.baselines.common import other_linear, reference

    lin = other_linear(pt, reference(pt))
    u = np.arange(-grid_half_m, grid_half_m + 1e-9, grid_step_m)
    rows = []
    for w, sel in enumerate(wins):
        kc = int(pt.meas_epoch[sel[sel.size // 2]])
        post = offset_posterior(pt, sel, em_batch, u, u, lin_ref_mgal=lin, extra_sigma_mgal=me,
                                prior_cov_m2=P_ol[kc])
        # optimistic: the map error as white noise of its own sigma (overstates the information of a window)
        post_w = offset_posterior(pt, sel, em_batch, u, u, lin_ref_mgal=lin,
                                  extra_sigma_mgal=parts.noise["map_error_state_sigma_mgal"], prior_cov_m2=P_ol[kc])
        truth_off = np.mean(em_truth[sel] - em_batch[sel], axis=0)
        ins_off = np.mean(-em_batch[sel], axis=0)
        crlb = np.linalg.inv(info[w] + np.linalg.inv(P_ol[kc]))
        rows.append(dict(
            t0_h=float(pt.meas_time_s[sel[0]] / 3600), t1_h=float(pt.meas_time_s[sel[-1]] / 3600),
            ins_sigma_m=float(np.sqrt(np.trace(P_ol[kc]) / 2)),
            info_sigma_m=float(np.sqrt(np.trace(np.linalg.inv(info[w])) / 2)) if np.linalg.det(info[w]) > 0
            else float("inf"),
            info_sigma_white_m=float(np.sqrt(np.trace(np.linalg.inv(info_w[w])) / 2))
            if np.linalg.det(info_w[w]) > 0 else float("inf"),
            grid_sigma_white_m=float(np.sqrt(np.trace(post_w.cov_m2) / 2)), n_modes_white=len(post_w.modes),
            truth_log_post_white=post_w.log_post_at(*truth_off), ins_log_post_white=post_w.log_post_at(*ins_off),
            crlb_sigma_m=float(np.sqrt(np.trace(crlb) / 2)),
            batch_sigma_m=float(np.sqrt(np.trace(case.batch_cov_m2[kc]) / 2)),
            batch_err_m=float(np.hypot(*(case.batch_epoch_m[kc] - case.truth_epoch_m[kc]))),
            ins_err_m=float(np.hypot(*case.truth_epoch_m[kc])),
            grid_sigma_m=float(np.sqrt(np.trace(post.cov_m2) / 2)),
            grid_mean_to_truth_m=float(np.hypot(*(post.mean_m - truth_off))),
            n_modes=len(post.modes), main_mode_mass=post.modes[0][2] if post.modes else float("nan"),
            truth_mode_mass=_mode_mass_at(post, truth_off),
            truth_log_post=post.log_post_at(*truth_off), ins_log_post=post.log_post_at(*ins_off),
            batch_log_post=post.log_post_at(0.0, 0.0),
            truth_in_batch_95=bool(_maha(case.batch_epoch_m[kc] - case.truth_epoch_m[kc], case.batch_cov_m2[kc])
                                   <= 5.991),
            modes=[(round(a), round(b), round(c, 3)) for a, b, c in post.modes[:4]]))
        if progress:
            progress(w, len(wins))
    return rows


def _roughness_split(p: FusionProblem, lat, lon, map_err) -> dict:
    """map - truth sd (mGal) in the smoothest and the roughest third of the track by |map gradient|, and their
    correlation: an omission error that follows the local roughness shows as a rough/smooth ratio well above 1."""
    _, dn, de, _ = sample_map_safe(p.map_sample, lat, lon)
    g = np.hypot(dn, de)
    lo, hi = np.nanpercentile(g, [100 / 3, 200 / 3])
    e = map_err - np.nanmean(map_err)
    return dict(map_err_sd_smooth_third_mgal=float(np.nanstd(e[g <= lo])),
                map_err_sd_rough_third_mgal=float(np.nanstd(e[g >= hi])),
                corr_abs_err_gradient=float(np.corrcoef(np.abs(e), g)[0, 1]),
                gradient_mgal_per_km_median=float(np.nanmedian(g) * 1e3))


def _maha(e, P) -> float:
    return float(e @ np.linalg.solve(P, e))


def _mode_mass_at(post: OffsetPosterior, off) -> float:
    """Mass of the mode whose top is nearest the given offset."""
    if not post.modes:
        return float("nan")
    d = [math.hypot(a - off[0], b - off[1]) for a, b, _ in post.modes]
    return post.modes[int(np.argmin(d))][2] if min(d) < 3 * max(np.sqrt(np.trace(post.cov_m2) / 2), 1.0) else 0.0


def _corr_time(x: np.ndarray, dt: float) -> float:
    """1/e correlation time, s, of a series sampled every dt."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)] - np.nanmean(x)
    n = x.size
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac = ac / ac[0]
    below = np.flatnonzero(ac < math.exp(-1))
    return float(below[0] * dt) if below.size else float("inf")


def evidence(case: Case) -> dict:
    """What a run's own data say about its batch solution, beside what the truth says (docs/false_fix.md, "Recommended
    fix"): the gravity log-likelihood ratio of the batch solution against the INS (profile costs on the temporal
    problem), the batch's departure from the INS in the INS's own metric, and the misleading fraction (error > HPL)
    with the batch covariance, with the INS-alone covariance, and with the batch covariance floored at a fraction
    of the INS one."""
    from rapins_grav.mission.evaluate import protection_level_factor

    pt = case.parts.temporal
    P_ol = open_loop_position_cov(pt)
    c_ins, c_b = profile_cost(pt, np.zeros((pt.n_epochs, 2))), profile_cost(pt, case.batch_epoch_m)
    err = case.batch_epoch_m - case.truth_epoch_m
    k = protection_level_factor(1e-3)

    def mis(P):
        lam = np.linalg.eigvalsh(P)[:, -1]
        return float(np.mean(np.hypot(err[:, 0], err[:, 1]) > k * np.sqrt(lam)))

    d = case.batch_epoch_m
    dep = np.einsum("ki,kij,kj->k", d, np.linalg.inv(P_ol), d)
    # solution separation against the INS-alone hypothesis (the map fixed nothing): HPL_sep = max(HPL_batch,
    # |batch - INS| + k sigma_major(INS))
    hpl_b = k * np.sqrt(np.linalg.eigvalsh(case.batch_cov_m2)[:, -1])
    hpl_sep = np.maximum(hpl_b, np.hypot(d[:, 0], d[:, 1]) + k * np.sqrt(np.linalg.eigvalsh(P_ol)[:, -1]))
    mis_sep = float(np.mean(np.hypot(err[:, 0], err[:, 1]) > hpl_sep))
    return dict(seed=case.seed, ins_rms_m=float(np.sqrt(np.mean(np.sum(case.truth_epoch_m ** 2, 1)))),
                batch_rms_m=float(np.sqrt(np.mean(np.sum(err ** 2, 1)))),
                llr_gravity=c_ins["cost_gravity"] - c_b["cost_gravity"], llr_total=c_ins["cost"] - c_b["cost"],
                departure_cost=c_b["cost_dynamics"],
                departure_nees_max=float(dep.max()),
                mis_batch=mis(case.batch_cov_m2), mis_ins_cov=mis(P_ol),
                mis_floor_half=mis(np.maximum(case.batch_cov_m2, 0.25 * P_ol)),
                mis_separation=mis_sep, hpl_sep_over_batch_median=float(np.median(hpl_sep / hpl_b)),
                hpl_batch_median_m=float(np.median(hpl_b)), hpl_sep_median_m=float(np.median(hpl_sep)),
                sigma_ratio_final=float(np.sqrt(np.trace(case.batch_cov_m2[-1]) / np.trace(P_ol[-1]))))


# ----------------------------------------------------------------------------------------------------------------
# command line


def _seeds(text: str) -> list[int]:
    """'1-30' or '9,4,1' -> seeds; raises ValueError on anything else."""
    out = []
    for part in text.split(","):
        a, _, b = part.strip().partition("-")
        lo = int(a)
        hi = int(b) if b else lo
        if lo < 0 or hi < lo:
            raise ValueError(part)
        out += list(range(lo, hi + 1))
    return out


def scan(seeds, overrides=()) -> list[dict]:
    """Summary rows of the case over seeds (the INS and each factor-graph solver: batch, online)."""
    cfg = load_scenario(SCENARIO, list(CASE_OVERRIDES) + list(overrides))
    rows = []
    for seed in seeds:
        s = run_scenario(cfg, seed=seed).summary
        row = {"seed": seed, "ins_rms": s["ins"]["position_error_m"]["rms"]}
        for k in graph_outputs():
            b = s[k]
            row[k] = dict(rms=b["position_error_m"]["rms"], nees=b["nees_mean"], cov=b["coverage_95"],
                          mis=b["hpl_m"]["misleading_fraction"], pcrb=b["pcrb_m_rms"], it=b["iterations"],
                          alerts=len((b.get("monitor") or {}).get("alerts", [])))
        rows.append(row)
    return rows


def ins_monte_carlo(runs: int, overrides=(), first_seed: int = 1000) -> dict:
    """INS alone over `runs` seeds (the fusion and the gravimeter off; the truth field stays for the deflections)
    against the open-loop covariance of the error model of the first run's problem."""
    case = load_case(first_seed, overrides)
    P = open_loop_position_cov(case.parts.temporal)
    ep = case.parts.epoch_index
    cfg = load_scenario(SCENARIO, list(CASE_OVERRIDES) + list(overrides))
    cfg.pop("fusion")
    errs = []
    for seed in range(first_seed, first_seed + runs):
        it = run_scenario(cfg, seed=seed, keep_internals=True).internals
        errs.append(np.column_stack([it["err"]["err_north"][ep], it["err"]["err_east"][ep]]))
    res = ins_consistency(np.array(errs), P)
    res["time_h"] = case.parts.temporal.epoch_time_s / 3600
    res["model_sigma_m"] = np.sqrt(np.einsum("kii->ki", P))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.false_fix", description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("scan", "diagnose", "ins-mc", "evidence"))
    ap.add_argument("--seeds", default="9", help="seeds: 1-30 or 9,4,1")
    ap.add_argument("--runs", type=int, default=100, help="ins-mc: Monte Carlo runs")
    ap.add_argument("--window-h", type=float, default=1.0, help="diagnose: window of the grid posterior, h")
    ap.add_argument("--set", action="append", default=[], help="extra scenario override key=value")
    ap.add_argument("--json", help="also write the raw numbers to this file")
    a = ap.parse_args(argv)
    try:
        seeds = _seeds(a.seeds)
    except ValueError:
        ap.error(f"--seeds must be like 1-30 or 9,4,1 (non-negative integers), got {a.seeds!r}")
    if a.runs < 2:
        ap.error(f"--runs must be at least 2, got {a.runs}")
    from rapins_grav.errors import InputError

    try:
        return _main(a, seeds)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _main(a, seeds) -> int:
    if a.what == "scan":
        rows = scan(seeds, a.set)
        print("| seed | INS RMS m | batch RMS m | batch NEES | batch cov95 | batch misleading | batch it | "
              "online RMS m | online NEES | online misleading |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            f, o = r["batch"], r["online"]
            print(f"| {r['seed']} | {r['ins_rms']:.0f} | {f['rms']:.0f} | {f['nees']:.2f} | {f['cov']:.2f} | "
                  f"{f['mis']:.3f} | {f['it']} | {o['rms']:.0f} | {o['nees']:.2f} | {o['mis']:.3f} |")
        out = rows
    elif a.what == "diagnose":
        out = []
        for seed in seeds:
            d = diagnose(load_case(seed, a.set), window_s=a.window_h * 3600)
            out.append(d)
            _print_diag(d)
    elif a.what == "evidence":
        out = []
        print("| seed | INS RMS m | batch RMS m | gravity LLR batch vs INS | total LLR | departure cost | "
              "max departure NEES | "
              "misleading: batch cov | INS cov | floor 0.25 P_ins | separation | HPL batch / separation median m | "
              "sigma batch/INS at end |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for seed in seeds:
            e = evidence(load_case(seed, a.set))
            out.append(e)
            print(f"| {e['seed']} | {e['ins_rms_m']:.0f} | {e['batch_rms_m']:.0f} | {e['llr_gravity']:.1f} | "
                  f"{e['llr_total']:.1f} | {e['departure_cost']:.1f} | {e['departure_nees_max']:.1f} | {e['mis_batch']:.3f} | "
                  f"{e['mis_ins_cov']:.3f} | {e['mis_floor_half']:.3f} | {e['mis_separation']:.3f} | "
                  f"{e['hpl_batch_median_m']:.0f} / {e['hpl_sep_median_m']:.0f} | {e['sigma_ratio_final']:.2f} |", flush=True)
    else:
        r = ins_monte_carlo(a.runs, a.set)
        print(f"INS alone, {a.runs} runs: NEES (2 dof) mean over runs, variance ratio sample/model (N, E), "
              "correlation sample/model")
        print("| t h | model sigma N/E m | NEES mean | var ratio N | var ratio E | corr sample | corr model |")
        print("|---:|---:|---:|---:|---:|---:|---:|")
        K = r["time_h"].size
        for k in sorted({K // 8, K // 4, K // 2, 3 * K // 4, K - 1}):
            print(f"| {r['time_h'][k]:.1f} | {r['model_sigma_m'][k, 0]:.0f}/{r['model_sigma_m'][k, 1]:.0f} | "
                  f"{r['nees_mean'][k]:.2f} | {r['var_ratio'][k, 0]:.2f} | {r['var_ratio'][k, 1]:.2f} | "
                  f"{r['corr_sample'][k]:.2f} | {r['corr_model'][k]:.2f} |")
        per_run = r["nees"].mean(axis=1)
        print(f"per-run time-mean NEES: median {np.median(per_run):.2f}, 90th pct {np.percentile(per_run, 90):.2f}, "
              f"max {per_run.max():.2f}; pooled mean {r['nees'].mean():.2f} (2 for a consistent model)")
        out = {k: np.asarray(v).tolist() for k, v in r.items()}
    if a.json:
        from rapins_grav.atomic import atomic_write

        text = json.dumps(out, indent=1, default=float)
        atomic_write(a.json, lambda tmp: open(tmp, "w").write(text))
    return 0


def _print_diag(d: dict) -> None:
    print(f"\n### seed {d['seed']} (batch iterations {d['iterations']}; INS NEES vs its model: mean "
          f"{d['ins_nees_mean']:.2f}, final {d['ins_nees_final']:.2f})")
    print("| track | cost | dynamics | gravity | gravity chi2/meas |")
    print("|---|---:|---:|---:|---:|")
    for k in ("truth", "batch", "ins"):
        c = d[f"cost_{k}"]
        print(f"| {k} | {c['cost']:.1f} | {c['cost_dynamics']:.1f} | {c['cost_gravity']:.1f} | "
              f"{c['chi2_gravity_per_meas']:.3f} |")
    print("filtered sigma at the end (m):", json.dumps({k: round(v) for k, v in d["filtered_sigma_final_m"].items()}))
    print("\n| window h | INS sigma | map-only sigma (corr / white) | CRLB sigma | batch sigma | batch err | INS err | grid sigma | "
          "grid sigma white | grid mean-truth | modes (white) | main mass | truth-mode mass | logpost truth/INS/batch | truth in batch 95% |")
    print("|---|" + "---:|" * 14 + "---|")
    for w in d["windows"]:
        print(f"| {w['t0_h']:.1f}-{w['t1_h']:.1f} | {w['ins_sigma_m']:.0f} | {w['info_sigma_m']:.0f} / "
              f"{w['info_sigma_white_m']:.0f} | "
              f"{w['crlb_sigma_m']:.0f} | {w['batch_sigma_m']:.0f} | {w['batch_err_m']:.0f} | {w['ins_err_m']:.0f} | "
              f"{w['grid_sigma_m']:.0f} | {w['grid_sigma_white_m']:.0f} | {w['grid_mean_to_truth_m']:.0f} | "
              f"{w['n_modes']} ({w['n_modes_white']}) | "
              f"{w['main_mode_mass']:.2f} | {w['truth_mode_mass']:.2f} | {w['truth_log_post']:.1f}/"
              f"{w['ins_log_post']:.1f}/{w['batch_log_post']:.1f} (white {w['truth_log_post_white']:.1f}/"
              f"{w['ins_log_post_white']:.1f}) | {w['truth_in_batch_95']} |")
    print("\nnoise at the truth:", json.dumps({k: round(v, 3) for k, v in d["noise"].items()}))
    print("curvature (mGal):", json.dumps(d["curvature"]))


if __name__ == "__main__":
    sys.exit(main())
