"""Diagnosis of false fixes: why a smoother leaves the INS solution for a wrong one (docs/false_fix.md).

Reusable pieces (arrays in, numbers out; no file is written):

* `offset_posterior`: the grid posterior of a constant horizontal offset added to a reference error track over a
  window of gravity measurements (the point-mass filter's likelihood over one window), with the unknown constant of
  the gravimeter de-meaned and a Gaussian prior on the total error; its modes and the mass of each.
* `profile_cost`: the negative log posterior of a fusion problem minimized over every state but the horizontal
  position, for a given horizontal error track (a Kalman filter over the linear model with the position pinned: the
  minimum of a linear least-squares cost is the sum of its normalized innovations squared). Evaluated at the truth,
  at a smoother's solution and at the INS (zero correction) it tells an optimizer failure (the truth costs less)
  from a model failure (the wrong solution costs less).
* `window_information`: the map's Fisher information on a constant offset over windows of the track.
* `curvature_term`: the second-order map term the linearization drops, 0.5 tr(H P) and its spread, against the
  measurement sigma.
* `ins_consistency`: Monte Carlo of the INS alone against the error model's open-loop covariance (NEES per epoch).
* `filtered_position_sigma`: the linearized filter's horizontal sigma with and without the map gradient (the map's
  share of the covariance shrink against the linear terms').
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

from rapins_grav.estimation.integrity import gravity_cost_along, ins_position_covariance
from rapins_grav.estimation.problem import FusionProblem, sample_map_safe, true_position
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.run import run_scenario

SCENARIO = str(Path(__file__).resolve().parents[2] / "scenarios" / "survey_lawnmower.toml")
CASE_OVERRIDES = ["duration_h=8", 'gravity.area="abyssal_plain"', "output.figures=false"]


# ----------------------------------------------------------------------------------------------------------------
# grid posterior of a horizontal offset over a window


@dataclass(frozen=True)
class OffsetPosterior:
    """Posterior of a constant horizontal offset (north, east), m, over one window, on a grid (rows: north)."""

    grid_north_m: np.ndarray        # (Nn,)
    grid_east_m: np.ndarray         # (Ne,)
    log_post: np.ndarray            # (Nn, Ne), max 0, -inf where the window leaves the map
    prob: np.ndarray                # (Nn, Ne), sums to 1
    mean_m: np.ndarray              # (2,)
    cov_m2: np.ndarray              # (2, 2)
    modes: list                     # [(north_m, east_m, mass)], by mass, mass = probability of the mode's basin

    def log_post_at(self, north_m: float, east_m: float) -> float:
        """Bilinear log posterior at an offset (-inf outside the grid)."""
        from scipy.interpolate import RegularGridInterpolator

        lp = np.where(np.isfinite(self.log_post), self.log_post, -1e300)
        f = RegularGridInterpolator((self.grid_north_m, self.grid_east_m), lp, bounds_error=False,
                                    fill_value=-np.inf)
        return float(f([[north_m, east_m]])[0])

    def mass_within(self, north_m: float, east_m: float, radius_m: float) -> float:
        on, oe = np.meshgrid(self.grid_north_m, self.grid_east_m, indexing="ij")
        return float(self.prob[(on - north_m) ** 2 + (oe - east_m) ** 2 <= radius_m ** 2].sum())


def offset_posterior(p: FusionProblem, sel: np.ndarray, ref_err_m: np.ndarray, grid_north_m: np.ndarray,
                     grid_east_m: np.ndarray, *, lin_ref_mgal: np.ndarray | None = None,
                     extra_sigma_mgal: float = 0.0, prior_mean_m=None, prior_cov_m2=None,
                     demean: bool = True, min_mode_mass: float = 0.01) -> OffsetPosterior:
    """Grid posterior of a constant offset o added to the reference horizontal error over measurements ``sel``.

    The horizontal error at measurement j is ``ref_err_m[j] + o`` (error = INS - true, m); the likelihood is
    Gaussian in d_j = z_j - map(true position) - lin_ref_mgal[j] - c_j,pos . o with variance
    meas_sigma_mgal_j^2 + extra_sigma_mgal^2, the unknown constant removed by a weighted de-meaning (``demean``).
    Prior: Gaussian on the total error ref + o at the window (``prior_mean_m`` (2,), ``prior_cov_m2`` (2, 2) in m,
    m^2; None: flat). Modes: grid maxima over their 8 neighbours; each grid cell's mass goes to the mode it climbs
    to (steepest ascent), modes with less than ``min_mode_mass`` are dropped.
    """
    sel = np.asarray(sel)
    ref = np.asarray(ref_err_m, dtype=float)[sel]
    gn, ge = np.asarray(grid_north_m, float), np.asarray(grid_east_m, float)
    on, oe = np.meshgrid(gn, ge, indexing="ij")
    off = np.stack([on.ravel(), oe.ravel()], axis=1)
    z = p.meas_value_mgal[sel]
    lin = np.zeros(sel.size) if lin_ref_mgal is None else np.asarray(lin_ref_mgal, float)[sel]
    cpos = p.meas_linear[sel][:, [p.i_north, p.i_east]]
    w = 1.0 / (p.meas_sigma_mgal[sel] ** 2 + extra_sigma_mgal ** 2)
    lat_i, lon_i = p.meas_lat_ins_rad[sel], p.meas_lon_ins_rad[sel]
    chi2 = np.empty(off.shape[0])
    rows = max(1, 2_000_000 // sel.size)
    for g0 in range(0, off.shape[0], rows):
        o = off[g0:g0 + rows]
        en = ref[None, :, 0] + o[:, None, 0]
        ee = ref[None, :, 1] + o[:, None, 1]
        lat, lon = true_position(lat_i[None], lon_i[None], en, ee)
        v, _, _, inside = sample_map_safe(p.map_sample, lat, lon)
        d = z[None] - v - lin[None] - o @ cpos.T
        if demean:
            d = d - (np.sum(w * np.nan_to_num(d), axis=1) / np.sum(w))[:, None]
        chi2[g0:g0 + rows] = np.where(np.all(inside, axis=1), np.sum(w * np.nan_to_num(d) ** 2, axis=1), np.inf)
    lp = -0.5 * chi2
    if prior_cov_m2 is not None:
        m0 = np.zeros(2) if prior_mean_m is None else np.asarray(prior_mean_m, float)
        tot = np.mean(ref, axis=0)[None] + off - m0[None]
        lp = lp - 0.5 * np.einsum("gi,gi->g", tot, np.linalg.solve(np.asarray(prior_cov_m2, float), tot.T).T)
    if not np.any(np.isfinite(lp)):
        raise ValueError("offset_posterior: every offset of the grid leaves the map")
    lp = (lp - np.max(lp)).reshape(on.shape)
    prob = np.exp(lp)
    prob /= prob.sum()
    mean = np.array([np.sum(prob * on), np.sum(prob * oe)])
    dn, de = on - mean[0], oe - mean[1]
    cov = np.array([[np.sum(prob * dn * dn), np.sum(prob * dn * de)], [np.sum(prob * dn * de), np.sum(prob * de * de)]])
    return OffsetPosterior(gn, ge, lp, prob, mean, cov, _modes(lp, prob, gn, ge, min_mode_mass))


def _modes(lp: np.ndarray, prob: np.ndarray, gn, ge, min_mass: float) -> list:
    """Basins of attraction of the grid maxima by steepest ascent over the 8 neighbours."""
    n0, n1 = lp.shape
    pad = np.pad(np.where(np.isfinite(lp), lp, -np.inf), 1, constant_values=-np.inf)
    best = np.full(lp.shape, -1, dtype=np.int64)
    bestv = pad[1:-1, 1:-1].copy()
    idx = np.arange(n0 * n1).reshape(n0, n1)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            nb = pad[1 + di:1 + di + n0, 1 + dj:1 + dj + n1]
            tgt = np.clip(idx + di * n1 + dj, 0, n0 * n1 - 1)
            better = nb > bestv
            best = np.where(better, tgt, best)
            bestv = np.where(better, nb, bestv)
    nxt = np.where(best < 0, idx, best).ravel()
    for _ in range(n0 + n1 + 2):         # pointer jumping to the basin's top
        nn = nxt[nxt]
        if np.array_equal(nn, nxt):
            break
        nxt = nn
    mass = np.bincount(nxt, weights=prob.ravel(), minlength=n0 * n1)
    tops = np.flatnonzero(mass >= min_mass)
    tops = tops[np.argsort(-mass[tops])]
    return [(float(gn[t // n1]), float(ge[t % n1]), float(mass[t])) for t in tops]


# ----------------------------------------------------------------------------------------------------------------
# profile cost at a horizontal error track


def profile_cost(p: FusionProblem, err_epoch_m: np.ndarray, *, pin_sigma_m: float = 1.0) -> dict:
    """Minimum over all other states of the fusion cost (0.5 x sum of squared normalized residuals: prior, dynamics,
    gravity, least squares) with the horizontal error pinned to ``err_epoch_m`` (K, 2), m
    (`estimation.integrity.gravity_cost_along`, whose pinned filter it sums). Returns dict(cost, cost_dynamics (the
    position pins' share: the prior and dynamics cost of the track), cost_gravity (the rest), chi2_gravity_per_meas,
    n_meas, outside (measurements off the map, left out)). Use a temporal problem (no map-error nodes)."""
    if p.map_field is not None:
        raise ValueError("profile_cost needs the temporal problem (the map error as a state in time)")
    grav, dyn, inside = gravity_cost_along(p, err_epoch_m, pin_sigma_m=pin_sigma_m)
    c_grav, c_dyn = float(np.sum(grav)), float(np.sum(dyn))
    m = int(np.sum(inside))
    return dict(cost=c_dyn + c_grav, cost_dynamics=c_dyn, cost_gravity=c_grav,
                chi2_gravity_per_meas=2 * c_grav / max(m, 1), n_meas=m, outside=int(p.n_meas - m))


# ----------------------------------------------------------------------------------------------------------------
# information and curvature along the track


def filtered_position_sigma(p: FusionProblem, err_epoch_m: np.ndarray, *, use_map: bool = True) -> np.ndarray:
    """Horizontal sigma (K,), m, of the linearized Kalman filter over the problem's rows linearized at the horizontal
    error track ``err_epoch_m`` (K, 2): with ``use_map`` False the map gradient is left out of the Jacobian, so what
    remains is the information of the linear terms alone (normal gravity from the north error, Eotvos from the
    east-velocity error, bias); the gap between the two is the map's share. Temporal problem only."""
    if p.map_field is not None:
        raise ValueError("filtered_position_sigma needs the temporal problem")
    e = np.asarray(err_epoch_m, float)[p.meas_epoch]
    lat, lon = true_position(p.meas_lat_ins_rad, p.meas_lon_ins_rad, e[:, 0], e[:, 1])
    _, dn, de, inside = sample_map_safe(p.map_sample, lat, lon)
    H = p.meas_linear.copy()
    if use_map:
        H[:, p.i_north] -= np.where(inside, dn, 0.0)
        H[:, p.i_east] -= np.where(inside, de, 0.0)
    ij = [p.i_north, p.i_east]
    bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1))
    P = p.prior_cov.copy()
    out = np.empty(p.n_epochs)
    for k in range(p.n_epochs):
        if k:
            P = p.transition[k - 1] @ P @ p.transition[k - 1].T + p.process_cov[k - 1]
        for j in range(bounds[k], bounds[k + 1]):
            h = H[j]
            ph = P @ h
            P = P - np.outer(ph, ph) / (h @ ph + p.meas_sigma_mgal[j] ** 2)
        P = 0.5 * (P + P.T)
        out[k] = math.sqrt(0.5 * np.trace(P[np.ix_(ij, ij)]))
    return out


def window_information(p: FusionProblem, err_m: np.ndarray, windows: list, *, extra_sigma_mgal: float = 0.0):
    """Fisher information (2, 2), 1/m^2, of a constant offset per window of measurements: sum_j g_j g_j^T / s_j^2
    with g_j the map gradient (mGal/m) at the true position for the horizontal error ``err_m`` (M, 2) and
    s_j^2 = meas_sigma^2 + extra_sigma_mgal^2; the gradient is de-meaned over the window (the unknown constant
    absorbs its mean). windows: list of index arrays. Returns (W, 2, 2)."""
    lat, lon = true_position(p.meas_lat_ins_rad, p.meas_lon_ins_rad, err_m[:, 0], err_m[:, 1])
    _, dn, de, _ = sample_map_safe(p.map_sample, lat, lon)
    out = []
    for sel in windows:
        g = np.column_stack([dn[sel], de[sel]])
        w = 1.0 / (p.meas_sigma_mgal[sel] ** 2 + extra_sigma_mgal ** 2)
        g = g - np.sum(w[:, None] * g, axis=0) / np.sum(w)
        out.append(np.einsum("m,mi,mj->ij", w, g, g))
    return np.array(out)


def map_hessian(map_sample, lat, lon, *, step_m: float = 200.0) -> np.ndarray:
    """Hessian (M, 2, 2) of the map, mGal/m^2, in (north, east), by central differences of its analytic gradient
    over +-step_m (a Catmull-Rom map's gradient is continuous; step_m well below its node spacing)."""
    from rapins_grav.ins.earth import radii

    r_m, r_n = radii(lat)
    dlat, dlon = step_m / r_m, step_m / (r_n * np.cos(lat))
    _, gn_p, ge_p, _ = sample_map_safe(map_sample, lat + dlat, lon)
    _, gn_m, ge_m, _ = sample_map_safe(map_sample, lat - dlat, lon)
    _, gn_e, ge_e, _ = sample_map_safe(map_sample, lat, lon + dlon)
    _, gn_w, ge_w, _ = sample_map_safe(map_sample, lat, lon - dlon)
    hnn = (gn_p - gn_m) / (2 * step_m)
    hee = (ge_e - ge_w) / (2 * step_m)
    hne = 0.5 * ((ge_p - ge_m) + (gn_e - gn_w)) / (2 * step_m)
    return np.stack([np.stack([hnn, hne], -1), np.stack([hne, hee], -1)], -2)


def curvature_term(hess: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The second-order term a linearization drops for a position error e ~ N(0, P): b = 0.5 e^T H e has mean
    0.5 tr(HP) and standard deviation sqrt(0.5 tr(HPHP)), mGal. hess (M, 2, 2) mGal/m^2, cov (M, 2, 2) m^2."""
    hp = hess @ cov
    return 0.5 * np.einsum("mii->m", hp), np.sqrt(0.5 * np.einsum("mij,mji->m", hp, hp))


# ----------------------------------------------------------------------------------------------------------------
# INS alone: Monte Carlo against the error model


def open_loop_position_cov(p: FusionProblem) -> np.ndarray:
    """(K, 2, 2) horizontal covariance of the INS alone (the prior propagated, no measurement), m^2."""
    return ins_position_covariance(p)


def ins_consistency(errors_m: np.ndarray, cov_m2: np.ndarray) -> dict:
    """errors (R, K, 2) of R runs, model covariance (K, 2, 2): per-epoch NEES mean over runs (K,), the sample
    covariance ratio (K, 2) (sample variance / model variance per axis) and the correlation (sample, model) (K,)."""
    e = np.asarray(errors_m, float)
    inv = np.linalg.inv(cov_m2)
    nees = np.einsum("rki,kij,rkj->rk", e, inv, e)
    sc = np.einsum("rki,rkj->kij", e, e) / e.shape[0]
    ratio = np.stack([sc[:, 0, 0] / cov_m2[:, 0, 0], sc[:, 1, 1] / cov_m2[:, 1, 1]], -1)
    corr_s = sc[:, 0, 1] / np.sqrt(sc[:, 0, 0] * sc[:, 1, 1] + 1e-300)
    corr_m = cov_m2[:, 0, 1] / np.sqrt(cov_m2[:, 0, 0] * cov_m2[:, 1, 1] + 1e-300)
    return dict(nees_mean=nees.mean(axis=0), nees=nees, var_ratio=ratio, corr_sample=corr_s, corr_model=corr_m)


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
    from rapins_grav.mission.measurement import I_N, I_VE, I_VN

    tt = ds["time"].values
    lin_true = sum(pt.meas_linear[:, i] * np.interp(pt.meas_time_s, tt, ds[v].values)
                   for i, v in ((I_VE, "err_vel_e_ins"), (I_VN, "err_vel_n_ins"), (I_N, "err_north_ins")))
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
    """Summary rows of the case over seeds (batch, online, INS)."""
    cfg = load_scenario(SCENARIO, list(CASE_OVERRIDES) + list(overrides))
    rows = []
    for seed in seeds:
        s = run_scenario(cfg, seed=seed).summary
        row = {"seed": seed, "ins_rms": s["ins"]["position_error_m"]["rms"]}
        for k in ("batch", "online"):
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
