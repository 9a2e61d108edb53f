"""Measures for diagnosing false fixes (arrays in, numbers out; no file is written), used by `studies.false_fix`
(docs/false_fix.md):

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rapins_grav.estimation.departure import gravity_cost_along, ins_position_covariance
from rapins_grav.estimation.problem import FusionProblem, sample_map_safe, true_position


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


def profile_cost(p: FusionProblem, err_epoch_m: np.ndarray, *, pin_sigma_m: float = 1.0) -> dict:
    """Minimum over all other states of the fusion cost (0.5 x sum of squared normalized residuals: prior, dynamics,
    gravity, least squares) with the horizontal error pinned to ``err_epoch_m`` (K, 2), m
    (`estimation.departure.gravity_cost_along`, whose pinned filter it sums). Returns dict(cost, cost_dynamics (the
    position pins' share: the prior and dynamics cost of the track), cost_gravity (the rest), chi2_gravity_per_meas,
    n_meas, outside (measurements off the map, left out)). Use a temporal problem (no map-error nodes)."""
    if p.map_field is not None:
        raise ValueError("profile_cost needs the temporal problem (the map error as a state in time)")
    grav, dyn, inside = gravity_cost_along(p, err_epoch_m, pin_sigma_m=pin_sigma_m)
    c_grav, c_dyn = float(np.sum(grav)), float(np.sum(dyn))
    m = int(np.sum(inside))
    return dict(cost=c_dyn + c_grav, cost_dynamics=c_dyn, cost_gravity=c_grav,
                chi2_gravity_per_meas=2 * c_grav / max(m, 1), n_meas=m, outside=int(p.n_meas - m))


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
