"""The measurement model's noise budget measured against the truth, term by term (docs/fusion.md, "Noise budget
measured against the truth").

For a simulated run (no fusion), at the thinned measurements t_j of its `FusionProblem`, the reading minus the
navigation map at the TRUE position is split into its parts, each known exactly in the simulation:

    z_j - map(p_j) = n_j                       gravimeter noise after the processing filter (the run's own draw)
                   + [F truth]_j - truth(p_j)  the processing filter's low-pass of the true anomaly (not modelled)
                   - e_prod(p_j)               the map product's error without its map error (omission and
                                               interpolation of the 1' grid: the model's "map white" term)
                   - e_sub(p_j)                the correlated map error the node field does not represent between its
                                               nodes (the node field read at the true position with the nodes'
                                               true values; the model's "node interpolation" term)
                   - e_node(p_j)               the correlated map error at node scale (a state: the nodes)
                   + the processing errors of the INS state and the gravimeter bias (states)

Each white-carried part x (the first four) is compared with what the model carries for it: its variance, its
integral correlation time tau = sum_L rho(L) Delta (measured with the biased sample autocorrelation, lags up to
`MAX_LAG_S`), its zero-frequency white equivalent var tau / Delta (what the model's inflation aims at), and its
gradient-weighted white equivalent

    sigma_eq^2 = g^T C g / g^T g = sum_L C(L) r_g(L),    r_g(L) = sum_j g_j . g_{j+L} / sum_j |g_j|^2,

with g_j the navigation map's horizontal gradient at the true position (mGal/m): the variance a white model must
carry so that its reported variance of a position offset fitted over the track equals the actual one, (G^T G)^-1
G^T C G (G^T G)^-1 (a position error constant over the noise's correlation time). sigma_eq^2 / sigma_model^2 < 1
is a conservative term. For the gravimeter noise, whose covariance is known exactly (the filter's
autocorrelation), the Fisher information of a position offset is also given: I = tr(G^T C^-1 G) of the true
covariance against tr(G^T G) / sigma_model^2 of the white model.

    python -m rapins_grav.studies.noise_budget [--scenario survey|mission2] [--seeds 1-3] [--hours H]
        [--set KEY=VALUE ...] [--json PATH]

prints a Markdown table (means over the seeds) and, with --json, writes the per-seed records.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
WINDOW_MAX_S = 7200.0   # the longest window of the offset fit
WINDOWS_S = (1800.0, 3600.0, 7200.0)
MAX_LAG_S = 1800.0      # the sample autocorrelation's lags: 6 x the processed noise's integral time, 3 cells' travel
SCENARIOS = {   # name: (scenario file, overrides, seed offset): the stock survey and the map chain's mission 2
    "survey": (str(ROOT / "scenarios" / "survey_lawnmower.toml"), [], 0),
    "mission2": (str(ROOT / "scenarios" / "racetrack_revisit.toml"),
                 ['fusion.map_filter="none"', "duration_h=8", "route.start_lat_deg=29.92", "route.start_lon_deg=134.62",
                  "route.heading_deg=90.0", "route.line_length_km=30.0"], 100),
}
PARTS = ("gravimeter", "signal_lowpass", "map_product", "node_subgrid", "white_total")


@dataclass(frozen=True)
class TermStats:
    """One part of the residual at the true position against the model (module docstring). Units mGal, s.

    Attributes
    ----------
    sigma_mgal : float
        Its measured standard deviation (mean removed).
    tau_s : float
        Its measured integral correlation time, s.
    zero_freq_mgal : float
        sqrt(var tau / Delta): its white equivalent at zero frequency.
    gradient_eq_mgal : float
        sigma_eq (module docstring): the white level equivalent for the position.
    model_sigma_mgal : float
        What the model carries as white noise per reading for it (0: not modelled).
    model_tau_s : float
        The model's correlation time for it (inflation^2 x Delta).
    """

    sigma_mgal: float
    tau_s: float
    zero_freq_mgal: float
    gradient_eq_mgal: float
    model_sigma_mgal: float
    model_tau_s: float


def autocovariance(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Biased sample autocovariance of x (mean removed) at lags 0..max_lag, the unit of x squared."""
    x = np.asarray(x, dtype=float) - float(np.mean(x))
    n = x.size
    return np.array([float(np.dot(x[:n - k], x[k:])) / n for k in range(min(max_lag, n - 1) + 1)])


def gradient_autocorrelation(g: np.ndarray, max_lag: int) -> np.ndarray:
    """r_g(L) = sum_j g_j . g_{j+L} / sum_j |g_j|^2 at lags 0..max_lag (g (M, 2), the mean NOT removed)."""
    g = np.asarray(g, dtype=float)
    n = g.shape[0]
    den = float(np.sum(g * g))
    return np.array([float(np.sum(g[:n - k] * g[k:])) / den for k in range(min(max_lag, n - 1) + 1)])


def two_sided(c: np.ndarray, r: np.ndarray | None = None) -> float:
    """sum over lags -L..L of c(L) (x r(L)), from one-sided arrays c, r at lags 0..L."""
    w = c if r is None else c * r[:c.size]
    return float(2.0 * np.sum(w) - w[0])


def term_stats(x: np.ndarray, r_g: np.ndarray, delta_s: float, model_sigma: float, model_tau: float) -> TermStats:
    """`TermStats` of the part x (M,) at readings delta_s apart, with the gradient autocorrelation r_g."""
    c = autocovariance(x, r_g.size - 1)
    var = float(c[0])
    tau = delta_s * two_sided(c) / var if var > 0 else 0.0
    return TermStats(math.sqrt(var), tau, math.sqrt(max(var * tau / delta_s, 0.0)),
                     math.sqrt(max(two_sided(c, r_g), 0.0)), float(model_sigma), float(model_tau))


def fisher_ratio(g: np.ndarray, rho: np.ndarray, sigma: float, model_sigma: float) -> tuple[float, float]:
    """(tr G^T C^-1 G, tr G^T G / model_sigma^2) for the stationary covariance C(L) = sigma^2 rho(L) (rho at lags
    0..L in readings), m^-2: the position information of the true covariance and of the white model."""
    import scipy.linalg

    m = g.shape[0]
    col = np.zeros(m)
    col[:rho.size] = sigma ** 2 * rho[:m]
    x = scipy.linalg.solve_toeplitz(col, g)
    return float(np.sum(g * x)), float(np.sum(g * g)) / model_sigma ** 2


def decompose(scenario: str, seed: int, overrides=()) -> dict:
    """The parts of the residual at the true position of run `seed` of `scenario` (a TOML path) with `overrides`,
    and the model's budget: {"parts": {name: (M,) mGal}, "gradient": (M, 2) mGal/m, "budget": dict,
    "delta_s": float, "rho_gravimeter": (L+1,)}."""
    from rapins_grav.gravity.area import resolve_area_path
    from rapins_grav.gravity.environment import _map_noiseless
    from rapins_grav.gravity.gravimeter import read_gravimeter
    from rapins_grav.gravity.gravimeter_filter import apply_processing_filter, processed_noise_autocorrelation
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.ins.earth import radii
    from rapins_grav.ins.sensors import stream
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.measurement import build_problem
    from rapins_grav.mission.progress import Progress
    from rapins_grav.mission.run import simulate
    from rapins_grav.units import MGAL

    sc = check_scenario(load_scenario(scenario, ["output.figures=false", *overrides]))
    sim = simulate(sc, seed, Progress(stages=[], enabled=False), {})
    traj, nav, env, meas, g = sim.traj, sim.nav, sim.env, sim.meas, sc.gravity.gravimeter
    parts = build_problem(sc, nav=nav, env=env, meas=meas, gains=sim.gains)
    p = parts.problem
    tm = p.meas_time_s
    lat_t = np.interp(tm, traj.time_s, traj.lat_rad)
    lon_t = np.interp(tm, traj.time_s, np.unwrap(traj.lon_rad))
    truth = env.truth_dg.sample(lat_t, lon_t)[0]
    nav_map, dn, de = p.map_sample(lat_t, lon_t)
    noiseless = MapSampler.from_dataarray(
        _map_noiseless(str(resolve_area_path(sc.gravity.area)), sc.gravity.map_resolution_arcmin)["dg"],
        name="noiseless").sample
    prod = noiseless(lat_t, lon_t)[0] - truth            # omission + interpolation of the product
    corr = nav_map - noiseless(lat_t, lon_t)[0]          # the correlated map error (after the map's filter)
    f = p.map_field
    sub = np.zeros_like(corr)
    if f is not None:
        ids, w, _, _, inside = f.interpolate(lat_t, lon_t)
        at_nodes = p.map_sample(f.node_lat_rad, f.node_lon_rad)[0] - noiseless(f.node_lat_rad, f.node_lon_rad)[0]
        sub = np.where(inside, corr - np.sum(w * at_nodes[ids], axis=1), 0.0)
    # the gravimeter's processed noise: the run's own draw (the same stream with and without the white noise)
    r_all = read_gravimeter(traj.time_s, nav.f_z_platform, g, stream(seed, "gravimeter"))
    r_clean = read_gravimeter(traj.time_s, nav.f_z_platform, dataclasses.replace(g, noise_mgal=0.0),
                              stream(seed, "gravimeter"))
    t_meas, n_all = apply_processing_filter(traj.time_s, (r_all - r_clean) / MGAL, g)
    sel = parts.meas_index
    if not np.allclose(t_meas[sel], tm):
        raise RuntimeError("the processed noise's times differ from the problem's measurement times")
    along = lambda fn: np.concatenate([fn(traj.lat_rad[a:a + 65536], traj.lon_rad[a:a + 65536])   # noqa: E731
                                       for a in range(0, traj.time_s.size, 65536)])
    dg_track = along(lambda la, lo: env.truth_dg.sample(la, lo)[0])
    lowpass = apply_processing_filter(traj.time_s, dg_track, g)[1][sel] - truth
    # the same parts of a prediction filtered as the reading: F(map) - F(truth) along the true track
    prod_1s = along(lambda la, lo: noiseless(la, lo)[0]) - dg_track
    corr_1s = along(lambda la, lo: p.map_sample(la, lo)[0]) - dg_track - prod_1s
    sub_1s = np.zeros_like(corr_1s)
    if f is not None:
        def sub_at(la, lo):
            i, w1, _, _, ok = f.interpolate(la, lo)
            return np.where(ok, np.sum(w1 * at_nodes[i], axis=1), np.nan)
        sub_1s = corr_1s - along(sub_at)
        sub_1s = np.where(np.isfinite(sub_1s), sub_1s, 0.0)
    filt = lambda x: apply_processing_filter(traj.time_s, x, g)[1][sel]   # noqa: E731
    filtered = {"gravimeter": n_all[sel], "signal_lowpass": np.zeros_like(truth), "map_product": -filt(prod_1s),
                "node_subgrid": -filt(sub_1s), "node_scale": -filt(corr_1s - sub_1s)}
    delta = float(np.median(np.diff(tm)))
    max_lag = int(MAX_LAG_S / delta)
    z = p.meas_value_mgal
    rest = z - nav_map - n_all[sel] - lowpass + prod + corr   # the processing errors and the bias (states)
    r_m, r_n = radii(lat_t)
    xy = np.column_stack([(lat_t - lat_t[0]) * r_m, (lon_t - lon_t[0]) * r_n * np.cos(lat_t)])
    return {"parts": {"gravimeter": n_all[sel], "signal_lowpass": lowpass, "map_product": -prod,
                      "node_subgrid": -sub, "node_scale": -(corr - sub), "states": rest}, "filtered": filtered,
            "gradient": np.column_stack([dn, de]), "budget": parts.noise, "delta_s": delta, "time_s": tm,
            "xy_m": xy, "sigma_white_mgal": np.asarray(p.meas_sigma_mgal), "map_error_cov": parts.map_error_cov,
            "rho_gravimeter": processed_noise_autocorrelation(g, np.arange(max(max_lag, int(WINDOW_MAX_S / delta)) + 1)
                                                              * delta, sc.step_s)}


def offset_consistency(d: dict, window_s: float, surrogate: bool = True) -> dict:
    """The measurement model's consistency for a position offset, per model, from the run's decomposition `d`.

    Over windows of `window_s`, the generalized least-squares fit of a constant horizontal offset and a bias to the
    residual at the true position, x_j = g_j . dp + b + (noise parts): G = [g_N, g_E, 1], weight W = C_m^-1 with
    C_m the model's covariance (its white variance per reading, plus the correlated map error's covariance at the
    true positions' distances, the node field marginalized: the nodes' sparse prior, `sparse_surrogate`, or with
    `surrogate` False the map error's own covariance), reported covariance P = (G^T W G)^-1 and actual
    error P G^T W x of the realized parts x. Models: "inflated" (the white budget as the run carries it),
    "shaping" (the gravimeter noise with its exact autocorrelation instead of its inflated white term), and each
    with the prediction filtered as the reading ("+ filtered prediction": the map along the true track through the
    processing filter, so that the signal's low-pass cancels and the map's errors enter filtered).

    Returns
    -------
    dict
        {model: {"ratio": sum |err|^2 / sum tr P (1 for a consistent model), "sigma_m": sqrt(mean tr P),
        "parts": {part: sum |err_part|^2 / sum tr P}}}.
    """
    import scipy.linalg

    b, delta = d["budget"], d["delta_s"]
    parts = {k: v for k, v in d["parts"].items() if k != "states"}
    from rapins_grav.estimation.map_field import sparse_surrogate

    cov = d["map_error_cov"]
    prior = None if cov is None else (sparse_surrogate(cov) if surrogate else cov)
    g_infl2 = (b["gravimeter_sigma_mgal"] * b["gravimeter_inflation"]) ** 2
    v_prod = (b["map_white_sigma_mgal"] * b["map_white_inflation"]) ** 2
    v_sub = (b.get("node_interpolation_sigma_mgal", 0.0) * b.get("node_interpolation_inflation", 0.0)) ** 2
    n_win = max(int(round(window_s / delta)), 4)
    m = d["time_s"].size
    acc = {}
    for a in range(0, m - n_win + 1, n_win):
        sl = slice(a, a + n_win)
        G = np.column_stack([d["gradient"][sl], np.ones(n_win)])
        xy = d["xy_m"][sl]
        dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        c_e = prior(dist) if prior is not None else np.zeros((n_win, n_win))
        lag = np.abs(np.arange(n_win)[:, None] - np.arange(n_win)[None, :])
        white = d["sigma_white_mgal"][sl] ** 2
        eye = np.eye(n_win)
        exact_g = b["gravimeter_sigma_mgal"] ** 2 * d["rho_gravimeter"][lag]
        terms = {"map_product": v_prod * eye, "node_subgrid": v_sub * eye, "node_scale": c_e}
        rest = np.clip(white - g_infl2 - v_prod - v_sub, 0.0, None)
        covs = {"inflated": dict(terms, gravimeter=g_infl2 * eye, other_white=np.diag(rest)),
                "shaping": dict(terms, gravimeter=exact_g, other_white=np.diag(rest))}
        for name, cterms in covs.items():
            C = sum(cterms.values())
            cf = scipy.linalg.cho_factor(C)
            WG = scipy.linalg.cho_solve(cf, G)
            P = np.linalg.inv(G.T @ WG)
            A = (P @ WG.T)[:2]
            for filt in (False, True):
                key = name + (" + filtered prediction" if filt else "")
                r = acc.setdefault(key, {"trP": 0.0, "err2": 0.0, "parts": dict.fromkeys(parts, 0.0),
                                         "model": dict.fromkeys(cterms, 0.0), "gravimeter_expected": 0.0, "n": 0})
                r["n"] += 1
                use = d["filtered"] if filt else parts
                x = sum(v[sl] for v in use.values())
                r["trP"] += float(P[0, 0] + P[1, 1])
                r["err2"] += float(np.sum((A @ x) ** 2))
                r["gravimeter_expected"] += float(np.trace(A @ exact_g @ A.T))
                for k, v in use.items():
                    r["parts"][k] += float(np.sum((A @ v[sl]) ** 2))
                for k, v in cterms.items():
                    r["model"][k] += float(np.trace(A @ v @ A.T))
    return acc


def pooled(accs: list) -> dict:
    """`offset_consistency` results of several runs pooled: {model: {"ratio", "sigma_m", "parts"}}."""
    out = {}
    for key in accs[0]:
        trp = sum(a[key]["trP"] for a in accs)
        nwin = sum(a[key]["n"] for a in accs)
        err2 = sum(a[key]["err2"] for a in accs)
        out[key] = {"ratio": err2 / trp, "rms_err_m": math.sqrt(err2 / nwin), "sigma_m": math.sqrt(trp / nwin),
                    "parts": {k: sum(a[key]["parts"][k] for a in accs) / trp for k in accs[0][key]["parts"]},
                    "model": {k: sum(a[key]["model"][k] for a in accs) / trp for k in accs[0][key]["model"]},
                    "gravimeter_expected": sum(a[key]["gravimeter_expected"] for a in accs) / trp,
                    "windows": nwin}
    return out


def measure(scenario: str, seed: int, overrides=()) -> dict:
    """One run's table rows: {part: TermStats as a dict}, the gravimeter's Fisher ratio and the node-scale and
    state parts' sigma (mGal)."""
    d = decompose(scenario, seed, overrides)
    b, delta, gr = d["budget"], d["delta_s"], d["gradient"]
    r_g = gradient_autocorrelation(gr, int(MAX_LAG_S / delta))
    model = {   # (sigma mGal, tau s) the model carries as white per reading
        "gravimeter": (b["gravimeter_sigma_mgal"] * b["gravimeter_inflation"], b["gravimeter_corr_time_s"]),
        "signal_lowpass": (0.0, 0.0),
        "map_product": (b["map_white_sigma_mgal"] * b["map_white_inflation"], b["map_white_inflation"] ** 2 * delta),
        "node_subgrid": (b.get("node_interpolation_sigma_mgal", 0.0) * b.get("node_interpolation_inflation", 0.0),
                         b.get("node_interpolation_inflation", 0.0) ** 2 * delta),
    }
    white = sum(d["parts"][k] for k in model)
    model["white_total"] = (math.sqrt(b["white_variance_mgal2"] + model["node_subgrid"][0] ** 2), float("nan"))
    out = {k: dataclasses.asdict(term_stats(white if k == "white_total" else d["parts"][k], r_g, delta, *model[k]))
           for k in PARTS}
    s_g = out["gravimeter"]["sigma_mgal"]
    i_true, i_white = fisher_ratio(gr, d["rho_gravimeter"], b["gravimeter_sigma_mgal"], model["gravimeter"][0])
    out["gravimeter_fisher"] = {"true_cov_m2inv": i_true, "white_model_m2inv": i_white, "ratio": i_true / i_white,
                                "sigma_measured_mgal": s_g}
    out["node_scale_sigma_mgal"] = float(np.std(d["parts"]["node_scale"]))
    out["states_sigma_mgal"] = float(np.std(d["parts"]["states"]))
    out["gradient_r_at_lag"] = {f"{int(k * delta)}s": float(r_g[k]) for k in (1, 2, 5, 10) if k < r_g.size}
    out["offset_fit"] = {f"{int(w)}s": offset_consistency(d, w) for w in WINDOWS_S}
    out["offset_fit_true_prior"] = {f"{int(w)}s": offset_consistency(d, w, surrogate=False) for w in WINDOWS_S}
    return out


def table(recs: list) -> str:
    """Markdown: per part, means over the seeds of the measured sigma, tau, zero-frequency and gradient-weighted
    white equivalents against the model's sigma and tau, and the ratio sigma_eq^2 / sigma_model^2."""
    lines = ["| part | sigma measured (mGal) | tau measured (s) | zero-frequency white equivalent (mGal) | "
             "gradient-weighted equivalent sigma_eq (mGal) | model's white sigma (mGal) | model's tau (s) | "
             "sigma_eq^2 / model^2 |", "|---|---|---|---|---|---|---|---|"]
    mean = lambda k, f: float(np.mean([r[k][f] for r in recs]))   # noqa: E731
    for k in PARTS:
        ms = mean(k, "model_sigma_mgal")
        ratio = mean(k, "gradient_eq_mgal") ** 2 / ms ** 2 if ms > 0 else float("inf")
        tau_m = mean(k, "model_tau_s")
        lines.append(f"| {k} | {mean(k, 'sigma_mgal'):.3f} | {mean(k, 'tau_s'):.0f} | "
                     f"{mean(k, 'zero_freq_mgal'):.3f} | {mean(k, 'gradient_eq_mgal'):.3f} | {ms:.3f} | "
                     f"{'-' if not np.isfinite(tau_m) else format(tau_m, '.0f')} | "
                     f"{'not modelled' if not np.isfinite(ratio) else format(ratio, '.2f')} |")
    fr = np.mean([r["gravimeter_fisher"]["ratio"] for r in recs])
    lines += ["", f"gravimeter noise, position information of the true covariance / of the white model: {fr:.2f}; "
              f"node-scale map error sigma {np.mean([r['node_scale_sigma_mgal'] for r in recs]):.2f} mGal (a state); "
              f"processing errors and bias {np.mean([r['states_sigma_mgal'] for r in recs]):.2f} mGal (states); "
              "gradient autocorrelation r_g at lags "
              + ", ".join(f"{k} {np.mean([r['gradient_r_at_lag'][k] for r in recs]):.2f}"
                          for k in recs[0]["gradient_r_at_lag"])]
    lines += ["", "| offset fit, model | window | RMS error / sigma (m) | actual / reported (1: consistent) | "
              "gravimeter: model / actual "
              "(expected) | signal low-pass: model / actual | map product: model / actual | node sub-grid: model / "
              "actual | node-scale map error: model / actual | other white: model |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for fit, prior in (("offset_fit", "nodes' prior"), ("offset_fit_true_prior", "map error's own covariance")):
        for w in recs[0][fit]:
            for key, v in pooled([r[fit][w] for r in recs]).items():
                pp, mm = v["parts"], v["model"]
                lines.append(f"| {key} ({prior}) | {w} | {v['rms_err_m']:.0f} / {v['sigma_m']:.0f} | "
                             f"{v['ratio']:.2f} | {mm['gravimeter']:.2f} / {pp['gravimeter']:.2f} "
                             f"({v['gravimeter_expected']:.2f}) | 0 / {pp['signal_lowpass']:.2f} | "
                             f"{mm['map_product']:.2f} / {pp['map_product']:.2f} | {mm['node_subgrid']:.2f} / "
                             f"{pp['node_subgrid']:.2f} | {mm['node_scale']:.2f} / {pp['node_scale']:.2f} | "
                             f"{mm['other_white']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from rapins_grav.errors import InputError
    from rapins_grav.studies.map_learning import _seeds as parse_seeds

    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.noise_budget", description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), default="survey")
    ap.add_argument("--seeds", default="1-3")
    ap.add_argument("--hours", type=float, default=None, help="duration_h override")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    path, sets, offset = SCENARIOS[a.scenario]
    sets = [*sets, *([f"duration_h={a.hours:g}"] if a.hours else []), *a.sets]
    try:
        recs = []
        for s in parse_seeds(a.seeds):
            recs.append(measure(path, s + offset, sets))
            print(f"seed {s + offset}: {json.dumps(recs[-1])}", file=sys.stderr, flush=True)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(recs, indent=1))
    print(table(recs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
