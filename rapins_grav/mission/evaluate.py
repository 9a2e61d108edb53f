"""Evaluation against the truth: summary statistics of navigation errors (RMS/max/final, drift rate, spectral
peaks, CEP) and the fusion stage's errors, bounds and consistency."""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError, RunFailed
from rapins_grav.estimation.map_error import model_of
from rapins_grav.estimation.pcrb import nees
from rapins_grav.ins import earth
from rapins_grav.ins.rapins import navigation_errors
from rapins_grav.mission import estimators as registry
from rapins_grav.ins.state_layout import INS
from rapins_grav.mission.measurement import true_jacobian
from rapins_grav.units import HOUR, NMI


def require_finite(what: str, time_s: np.ndarray | None, *arrays, detail: str = "") -> None:
    """RunFailed naming `what` and the first time (s; sample index without `time_s`) at which any of `arrays` is
    NaN or infinite."""
    bad = ~np.all([np.isfinite(np.asarray(a, dtype=float)) for a in arrays], axis=0)
    if bad.any():
        i = int(np.argmax(bad))
        at = f"sample {i}" if time_s is None else f"t = {float(np.asarray(time_s)[i]):g} s"
        why = detail.strip().splitlines()[0] if detail and detail.strip() else "it diverged"
        raise RunFailed(f"the run failed: the {what} is not finite from {at} on ({why}); no statistics are made "
                        "from a non-finite estimate")


def _finite_statistic(what: str, value: float, hor: np.ndarray) -> float:
    """`value`, or RunFailed when a statistic of finite errors overflows (errors near the floating-point limit)."""
    if not math.isfinite(value):
        raise RunFailed(f"the run failed: the {what} overflows (the horizontal position error reaches "
                        f"{float(np.max(hor)):.3g} m); no statistics are made from it")
    return value


def position_stats(err_north_m: np.ndarray, err_east_m: np.ndarray) -> dict:
    """RMS, max and final of the horizontal position error, m; RunFailed if any sample is not finite."""
    hor = np.hypot(err_north_m, err_east_m)
    require_finite("horizontal position error", None, hor)
    with np.errstate(over="ignore"):
        rms = float(np.sqrt(np.mean(hor**2)))
    return {"rms": _finite_statistic("RMS of the horizontal position error", rms, hor), "max": float(hor.max()),
            "final": float(hor[-1])}


def drift_rate_nmi_per_h(time_s: np.ndarray, err_north_m: np.ndarray, err_east_m: np.ndarray,
                         until_s: float | None = None) -> float:
    """Least-squares slope through the origin of the horizontal error against time, nmi/h."""
    t = np.asarray(time_s)
    hor = np.hypot(err_north_m, err_east_m)
    require_finite("horizontal position error", t, hor)
    m = np.ones(t.shape, bool) if until_s is None else (t <= until_s)
    with np.errstate(over="ignore", invalid="ignore"):
        rate = float(np.sum(hor[m] * t[m]) / np.sum(t[m] ** 2) * HOUR / NMI)
    return _finite_statistic("drift rate", rate, hor)


def amplitude_spectrum(time_s: np.ndarray, x: np.ndarray, pad_factor: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum (units of x) of a uniformly sampled record, mean and linear trend removed,
    Hann window (amplitude-corrected), zero-padded `pad_factor` times for a fine frequency grid. Returns (f_hz, amp)."""
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(x, dtype=float)
    dt = float(t[1] - t[0])
    x = x - np.polyval(np.polyfit(t, x, 1), t)
    w = np.hanning(x.size)
    nfft = int(2 ** np.ceil(np.log2(x.size * pad_factor)))
    spec = np.fft.rfft(x * w, nfft)
    amp = 2.0 * np.abs(spec) / w.sum()
    return np.fft.rfftfreq(nfft, dt), amp


def spectral_peak_period_s(time_s, x, period_min_s: float, period_max_s: float) -> tuple[float, float]:
    """Period (s) and amplitude of the largest amplitude-spectrum peak with period in [period_min_s, period_max_s]."""
    f, amp = amplitude_spectrum(time_s, x)
    band = (f >= 1.0 / period_max_s) & (f <= 1.0 / period_min_s)
    i = np.argmax(np.where(band, amp, -np.inf))
    return float(1.0 / f[i]), float(amp[i])


def band_amplitude(time_s, x, period_s: float, rel_halfwidth: float = 0.1) -> float:
    """Largest spectral amplitude within +-rel_halfwidth of `period_s` (e.g. the Schuler line)."""
    return spectral_peak_period_s(time_s, x, period_s / (1 + rel_halfwidth), period_s * (1 + rel_halfwidth))[1]


def cep50(err_north_m: np.ndarray, err_east_m: np.ndarray) -> float:
    """Circular error probable: the median horizontal error, m."""
    hor = np.hypot(err_north_m, err_east_m)
    require_finite("horizontal position error", None, hor)
    return float(np.median(hor))


# ----------------------------------------------------------------------------------------------------------------
# the fusion stage against the truth

MAP_FIGURE_NODES = 240     # the stored map subset is decimated to at most this many nodes a side


def _quarters(t, e_n, e_e) -> list:
    hor = np.hypot(e_n, e_e)
    edges = np.linspace(t[0], t[-1], 5)
    out = []
    for i in range(4):
        m = (t >= edges[i]) & ((t < edges[i + 1]) if i < 3 else (t <= edges[i + 1]))
        out.append(float(np.sqrt(np.mean(hor[m] ** 2))) if m.any() else float("nan"))
    return out


CHI2_2DOF_95 = 5.991464547107979       # the 95 % ellipse of a 2-D Gaussian: NEES <= chi2(2).ppf(0.95)


def protection_level_factor(integrity_risk: float) -> float:
    """k with P(|e| > k sigma_major) <= integrity_risk for a 2-D Gaussian error: exp(-k^2 / 2) bounds that tail
    (exact for a circular error, conservative for an elongated one), so k = sqrt(-2 ln risk): 3.72 at 1e-3."""
    return math.sqrt(-2.0 * math.log(integrity_risk))


def integrity(e_n, e_e, pos_cov, integrity_risk: float) -> dict:
    """Per-epoch NEES, horizontal protection level (k x the major-axis sigma, m) and misleading flags (error > HPL)
    of a solution against the truth. NaN where the covariance or the error is not finite."""
    ok = np.all(np.isfinite(pos_cov.reshape(len(e_n), -1)), axis=1) & np.isfinite(e_n) & np.isfinite(e_e)
    ne = np.full(len(e_n), np.nan)
    hpl = np.full(len(e_n), np.nan)
    if ok.any():
        ne[ok] = nees(np.column_stack([e_n[ok], e_e[ok]]), pos_cov[ok])
        lam = np.linalg.eigvalsh(0.5 * (pos_cov[ok] + np.swapaxes(pos_cov[ok], 1, 2)))[:, -1]
        hpl[ok] = protection_level_factor(integrity_risk) * np.sqrt(np.maximum(lam, 0.0))
    mis = np.where(ok, np.hypot(e_n, e_e) > hpl, False)
    return {"nees": ne, "hpl": hpl, "misleading": mis, "ok": ok}


def _block(t, e_n, e_e, pos_cov, bound, sol, amb, integrity_risk) -> tuple[dict, dict]:
    it = integrity(e_n, e_e, pos_cov, integrity_risk)
    ok = it["ok"]
    ne = it["nees"][ok] if ok.any() else np.array([np.nan])
    pb = np.sqrt(bound[:, 0, 0] + bound[:, 1, 1])
    block = {
        "position_error_m": position_stats(e_n, e_e),
        "pcrb_m_rms": float(np.sqrt(np.mean(pb ** 2))),
        "sigma_m_rms": float(np.sqrt(np.nanmean(pos_cov[:, 0, 0] + pos_cov[:, 1, 1]))),
        "nees_mean": float(np.mean(ne)),
        "nees_median": float(np.median(ne)),
        "coverage_95": float(np.mean(ne <= CHI2_2DOF_95)) if ok.any() else float("nan"),
        "hpl_m": {"integrity_risk": integrity_risk, "k": protection_level_factor(integrity_risk),
                  "median": float(np.nanmedian(it["hpl"])) if ok.any() else float("nan"),
                  "max": float(np.nanmax(it["hpl"])) if ok.any() else float("nan"),
                  "misleading_epochs": int(it["misleading"].sum()), "epochs": int(ok.sum()),
                  "misleading_fraction": float(it["misleading"][ok].mean()) if ok.any() else float("nan")},
        "quarter_rms_m": _quarters(t, e_n, e_e),
        "ambiguity": amb,
        "converged": bool(sol.converged),
        "iterations": int(sol.iterations),
        "message": sol.message,
        "epochs_valid": int(ok.sum()),
    }
    if sol.monitor is not None:
        block["monitor"] = sol.monitor
    if sol.integrity is not None:
        block["integrity"] = sol.integrity
    return block, it


def _map_subset(env, lat, lon, margin_deg=0.15) -> xr.Dataset:
    mp = env.map["dg"].transpose("lat", "lon")
    sub = mp.sel(lat=slice(np.nanmin(lat) - margin_deg, np.nanmax(lat) + margin_deg),
                 lon=slice(np.nanmin(lon) - margin_deg, np.nanmax(lon) + margin_deg))
    s_lat = max(1, int(np.ceil(sub.sizes["lat"] / MAP_FIGURE_NODES)))
    s_lon = max(1, int(np.ceil(sub.sizes["lon"] / MAP_FIGURE_NODES)))
    sub = sub.isel(lat=slice(None, None, s_lat), lon=slice(None, None, s_lon))
    return xr.Dataset(
        {"map_dg": (("map_lat", "map_lon"), np.asarray(sub.values, float),
                    {"units": "mGal", "long_name": "navigator's gravity anomaly map (subset around the track)"})},
        coords={"map_lat": ("map_lat", np.asarray(sub["lat"].values, float),
                            {"units": "degrees_north", "long_name": "latitude of the stored map subset's nodes"}),
                "map_lon": ("map_lon", np.asarray(sub["lon"].values, float),
                            {"units": "degrees_east", "long_name": "longitude of the stored map subset's nodes"})})



def position_bounds(parts, sols: dict, traj, env, window_h: float | None = None) -> dict:
    """Horizontal PCRB (K, 2, 2), m^2, per estimator, of the kind its registry entry names (mission.estimators):
    smoothing for the batch, filtering for the causal ones, none (no entry) for an estimator without a bound. The
    Jacobian is taken at the TRUE track; no bound (empty) if the true track left the map. `window_h`: the batch's
    window, h (fusion.batch_window_h: a mission it windows has its smoothing bound computed in windows)."""
    p = parts.problem
    bounds = {}
    kinds = {name: registry.get(name).bound for name in sols}
    if all(k == "none" for k in kinds.values()):
        return bounds
    try:
        H, ids, hn = true_jacobian(parts, traj, env)
        model, ij = model_of(p), INS.horizontal
        by_kind = {}
        for kind, fn in (("smoothing", model.bound_smoother), ("filtering", model.bound_filter)):
            if kind in kinds.values():
                kw = {"window_h": window_h} if kind == "smoothing" else {}
                by_kind[kind] = fn(p, H, ids, hn, states=ij, **kw)     # the (K, 2, 2) block only
        bounds = {name: by_kind[k] for name, k in kinds.items() if k != "none"}
    except InputError as exc:   # the true track left the map: no bound
        print(f"warning: no PCRB: {exc}", file=sys.stderr)
    return bounds


def _at(record, ix: np.ndarray):
    """A per-sample record (ins.trajectory.Trajectory, ins.rapins.NavigatorOutput) at the samples `ix` only (its
    arrays indexed along their first axis, the fields the run freed left None)."""
    return dataclasses.replace(record, **{f.name: getattr(record, f.name)[ix] for f in dataclasses.fields(record)
                                          if getattr(record, f.name) is not None})


def evaluate_fusion(parts, fc, sols: dict, amb, *, traj, nav, env, timing: dict, faults=None, unchecked=None,
                    bounds: dict | None = None) -> tuple[xr.Dataset, dict]:
    """Errors of every solution against the truth, their bounds and NEES (truth is read here only).

    Dataset (dimension `epoch_time`, s): lat/lon<suffix> (degrees), err_north/east<suffix>, sigma_north/east<suffix>,
    pcrb_north/east<suffix> (m) per estimator (suffix `_<output name>`, mission.estimators), err_north/east_ins_epoch (m), the
    map subset map_dg(map_lat, map_lon) and the blunder screen's flagged nodes (dimension `screen_node`). Summary
    blocks: one per estimator (with `unchecked`: the solutions before the false-fix check, by solver, their figures
    as the integrity block's "unchecked"), "fusion" (configuration, noise budget, timing per update), "quarter_rms_m", and
    "map_screening" when the map screen ran, "reading_screening" when the reading screen ran. `bounds`: the
    solutions' `position_bounds`, when computed already (default: computed here).
    """
    p = parts.problem
    ix = parts.epoch_index
    err = navigation_errors(_at(traj, ix), _at(nav, ix))   # elementwise: at the epochs only
    t_ep = p.epoch_time_s
    lat_t, lon_t = traj.lat_rad[ix], traj.lon_rad[ix]
    lat_i, lon_i = nav.lat[ix], nav.lon[ix]
    bounds = position_bounds(parts, sols, traj, env, fc.batch_window_h) if bounds is None else bounds
    dsv = xr.Dataset(coords={"epoch_time": ("epoch_time", t_ep, {"units": "s",
                                                                   "long_name": "fusion epoch time since start"})})

    def put(name, values, units, long_name):
        dsv[name] = ("epoch_time", np.asarray(values, dtype=float), {"units": units, "long_name": long_name})

    e_ins_n, e_ins_e = err["err_north"], err["err_east"]
    put("err_north_ins_epoch", e_ins_n, "m", "RAPINS north position error at the fusion epochs")
    put("err_east_ins_epoch", e_ins_e, "m", "RAPINS east position error at the fusion epochs")
    summary = {}
    quarters = {"ins": _quarters(t_ep, e_ins_n, e_ins_e)}
    for solver, sol in sols.items():
        entry = registry.get(solver)
        block, suf, what = entry.output, entry.suffix, entry.description
        lat_f, lon_f, e_n, e_e = _corrected(sol.mean, traj, nav, ix)
        require_finite(f"position estimate of the {what}", t_ep, e_n, e_e, detail=sol.message)
        bound = bounds.get(solver, np.full((p.n_epochs, 2, 2), np.nan))
        put("lat" + suf, np.degrees(lat_f), "degrees_north", f"latitude corrected by the {what}")
        put("lon" + suf, np.degrees(lon_f), "degrees_east", f"longitude corrected by the {what}")
        put("err_north" + suf, e_n, "m", f"north position error after the {what} (computed - true)")
        put("err_east" + suf, e_e, "m", f"east position error after the {what} (computed - true)")
        put("sigma_north" + suf, np.sqrt(sol.pos_cov[:, 0, 0]), "m", f"reported north sigma of the {what}")
        put("sigma_east" + suf, np.sqrt(sol.pos_cov[:, 1, 1]), "m", f"reported east sigma of the {what}")
        put("pcrb_north" + suf, np.sqrt(bound[:, 0, 0]), "m", f"posterior Cramer-Rao bound, north ({entry.bound})")
        put("pcrb_east" + suf, np.sqrt(bound[:, 1, 1]), "m", f"posterior Cramer-Rao bound, east ({entry.bound})")
        summary[block], it = _block(t_ep, e_n, e_e, sol.pos_cov, bound, sol, amb if entry.graph else None,
                                    fc.integrity_risk)
        raw = (unchecked or {}).get(solver)
        if raw is not None and "integrity" in summary[block]:
            summary[block]["integrity"]["unchecked"] = _unchecked_figures(raw, traj, nav, ix, bound, fc)
        put("cov_ne" + suf, sol.pos_cov[:, 0, 1], "m2", f"north-east covariance of the {what}")
        put("nees" + suf, it["nees"], "1", f"normalized estimation error squared of the {what} (2 dof)")
        if entry.graph:
            _solver_flags(put, dsv, sol, suf, what, it["hpl"], fc.integrity_risk)
        else:
            summary[block]["bound"] = f"{entry.bound} PCRB" if entry.bound != "none" else "none"
            summary[block]["estimator_time_s"] = timing.get(entry.timing_key)
        summary[block]["solver_time_s"] = sol.timing_s
        quarters[block] = summary[block]["quarter_rms_m"]
        if sol.message or not sol.converged:
            print(f"warning: {what}: {'not converged; ' if not sol.converged else ''}{sol.message}", file=sys.stderr)
    for block in registry.graph_outputs():
        summary.setdefault(block, None)
    summary["fusion"] = _fusion_block(parts, fc, sols, amb)
    summary["quarter_rms_m"] = quarters
    dsv = dsv.merge(_map_subset(env, np.degrees(np.r_[lat_t, lat_i]), np.degrees(np.r_[lon_t, lon_i])))
    if "map_screen_nodes" in parts.noise or (faults or {}).get("map_blunders") is not None:
        screen_ds, summary["map_screening"] = _screening(parts, env, faults or {})
        dsv = dsv.merge(screen_ds)
    if parts.reading_flags is not None:
        summary["reading_screening"] = _reading_screening(parts.reading_flags, (faults or {}).get("outliers"))
    return dsv, summary


def _solver_flags(put, dsv, sol, suf, what, hpl, integrity_risk) -> None:
    """A factor-graph solution's protection level, false-fix verdict and consistency-monitor variables."""
    put("hpl" + suf, hpl, "m", f"horizontal protection level of the {what} (integrity risk {integrity_risk:g} per "
        f"epoch)")
    if sol.integrity_flag is not None:
        dsv["integrity_alert" + suf] = ("epoch_time", sol.integrity_flag.astype(np.int8),
                                        {"units": "1", "long_name": f"false-fix check of the {what}: 0 none, 1 "
                                         f"departure (fell back to the window's grid posterior), 2 ambiguous "
                                         f"(covariance covers a rival mode), 3 departure from the INS not verified "
                                         f"(covariance of the INS hypothesis)"})
    if sol.monitor_flag is not None:
        dsv["monitor_alert" + suf] = ("epoch_time", sol.monitor_flag.astype(np.int8),
                                      {"units": "1", "long_name": f"1 inside a consistency-monitor alert of the "
                                                                  f"{what}"})
        put("monitor_scale" + suf, sol.monitor_scale, "1", f"measurement-variance factor applied by the {what}'s "
            f"consistency monitor")


def _corrected(mean, traj, nav, ix):
    """The INS position at the epochs `ix` corrected by an estimated error state `mean` (K, n), rad, and its error
    against the truth, m: (lat, lon, err_north, err_east)."""
    lat_t, lon_t, h_t = traj.lat_rad[ix], traj.lon_rad[ix], traj.h_m[ix]
    lat_i, lon_i = nav.lat[ix], nav.lon[ix]
    r_mt, r_nt = earth.radii(lat_t)
    r_mi, r_ni = earth.radii(lat_i)
    lat_f = lat_i - mean[:, INS.north] / (r_mi + h_t)
    lon_f = lon_i - mean[:, INS.east] / ((r_ni + h_t) * np.cos(lat_i))
    return lat_f, lon_f, (lat_f - lat_t) * (r_mt + h_t), (lon_f - lon_t) * (r_nt + h_t) * np.cos(lat_t)


def _unchecked_figures(raw, traj, nav, ix, bound, fc) -> dict:
    """RMS, NEES, coverage and misleading fraction of a solution before the false-fix check."""
    _, _, e_n, e_e = _corrected(raw.mean, traj, nav, ix)
    rb, _ = _block(raw.epoch_time_s, e_n, e_e, raw.pos_cov, bound, raw, None, fc.integrity_risk)
    return {"rms_m": rb["position_error_m"]["rms"], "nees_mean": rb["nees_mean"], "nees_median": rb["nees_median"],
            "coverage_95": rb["coverage_95"], "misleading_fraction": rb["hpl_m"]["misleading_fraction"]}


def _screening(parts, env, faults: dict) -> tuple[xr.Dataset, dict]:
    """The blunder screen's flagged nodes (and the injected blunders, when faults were injected) inside the screened
    region: a `screen_node` table for result.nc and the summary block (counts; detection against the injection)."""
    flagged = parts.map_flagged
    noise = parts.noise
    block = {"nodes_screened": noise.get("map_screen_nodes", 0), "nodes_flagged": noise.get("map_screen_flagged", 0),
             "rounds": noise.get("map_screen_rounds", 0),
             "fill_sigma_mgal_median": noise.get("map_screen_fill_sigma_mgal_median"),
             "measurements_affected_fraction": noise.get("map_screen_affected_fraction", 0.0),
             "skipped": noise.get("map_screen_skipped", False),
             "field_length_nodes": noise.get("map_screen_field_length_nodes")}
    ds = xr.Dataset()
    if flagged is not None:
        ii, jj = np.nonzero(flagged.values)
        ds = xr.Dataset({
            "screen_lat": ("screen_node", flagged["lat"].values[ii], {"units": "degrees_north",
                                                                     "long_name": "latitude of a map node the "
                                                                     "blunder screen replaced"}),
            "screen_lon": ("screen_node", flagged["lon"].values[jj], {"units": "degrees_east",
                                                                     "long_name": "longitude of a map node the "
                                                                     "blunder screen replaced"})})
    inj = faults.get("map_blunders")
    if inj is not None:
        mp = env.map["dg"].transpose("lat", "lon")
        mask = xr.DataArray(inj, coords=mp.coords, dims=mp.dims)
        if flagged is not None:
            mask = mask.sel(lat=flagged["lat"], lon=flagged["lon"])
            hit = mask.values & (flagged.values > 0)
            block.update(injected_in_region=int(mask.values.sum()), injected_flagged=int(hit.sum()),
                         false_flags=int(((flagged.values > 0) & ~mask.values).sum()))
        else:
            block.update(injected_in_region=int(mask.values.sum()))
        ii, jj = np.nonzero(mask.values)
        ds["blunder_lat"] = ("blunder_node", mask["lat"].values[ii], {"units": "degrees_north",
                                                                     "long_name": "latitude of an injected map "
                                                                     "blunder (fault injection)"})
        ds["blunder_lon"] = ("blunder_node", mask["lon"].values[jj], {"units": "degrees_east",
                                                                     "long_name": "longitude of an injected map "
                                                                     "blunder (fault injection)"})
    return ds, block


def _reading_screening(flags: np.ndarray, injected) -> dict:
    """The reading screen's summary block: readings screened and left out; with injected outliers, how many of
    them were found and how many clean readings were left out."""
    block = {"readings_screened": int(flags.size), "readings_flagged": int(flags.sum())}
    if injected is not None:
        injected = np.asarray(injected, dtype=bool)
        block.update(injected=int(injected.sum()), injected_flagged=int((flags & injected).sum()),
                     false_flags=int((flags & ~injected).sum()))
    return block


def _fusion_block(parts, fc, sols: dict, amb) -> dict:
    """The summary's "fusion" block: configuration, problem size, noise budget, online update timing."""
    p = parts.problem
    t_ep = p.epoch_time_s
    online = registry.bound_owner("filtering").name    # the online solver: its per-update wall times
    upd = sols[online].update_time_s if online in sols else None
    mission_s = float(t_ep[-1] - t_ep[0]) + fc.epoch_s
    return {
        "epoch_s": fc.epoch_s, "lag_s": fc.lag_s, "robust": fc.robust, "robust_k": fc.robust_k,
        "solvers": list(fc.solvers), "estimators": list(fc.estimators), "n_states": p.n_states,
        "n_epochs": p.n_epochs, "n_meas": p.n_meas,
        "noise": parts.noise, "field_length_km": parts.field_length_m / 1e3,
        "prior_position_sigma_m": parts.prior_position_sigma_m,
        "basin_search": amb,
        "online_realtime_factor": (mission_s / float(np.nansum(upd))) if upd is not None and np.nansum(upd) > 0
        else None,
        "online_update_ms_median": 1e3 * float(np.nanmedian(upd)) if upd is not None else None,
        "online_update_ms_max": 1e3 * float(np.nanmax(upd)) if upd is not None else None,
    }
