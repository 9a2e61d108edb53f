"""TERCOM-style batch correlation for gravity map matching.

Source: J. P. Golden, "Terrain contour matching (TERCOM): a cruise missile guidance aid", Proc. SPIE 238, 1980
(the MAD/MSD correlation over a profile and a grid of candidate offsets); the gravity version: A. Jircitano and
D. E. Dosch, "Gravity aided inertial navigation system (GAINS)", ION Annual Meeting 1991 (de-meaned MSD against a
gravity anomaly map).

Method. The measurements are cut into sliding windows of ``window_s`` seconds (step ``step_s``, default half a
window). In each window the horizontal position error is assumed CONSTANT relative to the reference (the prior mean
propagated through the problem's transition, usually zero): e_j = e_ref(k_j) + o. A square grid of offsets
o = (dN, dE), |dN|, |dE| <= search_radius_m, spacing grid_step_m, is evaluated with one vectorized map call per
window; for each offset the residuals d_j = z_j - h_j(e_j) (``common.residuals``, the non-horizontal states at the
reference) give

  * metric "msd": mean squared difference; with ``remove_bias`` the residuals are de-meaned first (the unknown
    gravimeter bias, and any slowly varying part such as the Eotvos error of a velocity error, drops out);
  * metric "mad": mean absolute difference; with ``remove_bias`` the residuals' median is removed (the constant
    that minimises the MAD).

The best offset of each window is assigned to the window's centre time; epochs get the offset interpolated linearly
between window centres (held before the first and after the last centre), plus the reference error.

Uncertainty (``cov_method``):
  * "spread" (default): the covariance of the grid offsets weighted by the likelihood the metric implies, with
    sigma_j^2 + model_sigma_mgal^2 the residual variance: exp(-sum d^2 / (2 sigma^2)) for MSD (Gaussian),
    exp(-sum |d| sqrt(2) / sigma) for MAD (Laplace of the same variance); plus grid_step^2/12 for the quantization.
    It includes every near-optimal offset, so a second basin or a flat map (uniform spread: (2 R)^2/12 per axis)
    shows up as a large covariance;
  * "curvature": minus the inverse Hessian of that log-likelihood from a quadratic fit over the 3x3 grid cells
    around the best offset (the local, Cramer-Rao-like value; blind to other basins), each principal variance
    capped at the "spread" value's largest eigenvalue.
pos_cov is interpolated between windows like the offset.

Assumptions: the horizontal error is constant over a window (choose window_s short compared with the time in which
the INS drift changes by a grid step); the track within a window carries enough map variation (a straight track
over a field that varies only across it leaves the along-track offset undetermined; the "spread" covariance says
so); the true offset lies within the search radius (a best offset on the grid's edge is reported in the message);
the non-horizontal states are at their reference. The result is a batch (non-causal within a window) estimate.

Tracking (``track=True``). A fixed grid around the reference must cover the whole INS drift of the mission: over a
24 h survey the drift reaches 3-5 km, and a +-1.5 km grid left the best offset on the grid's edge in 58 of 95
windows. With tracking, each window's grid is centred on the previous window's best offset (the first window's on
the reference), so the radius only has to cover the prior uncertainty at the start and the drift's change over one
window step plus the previous window's error (a few hundred metres per 15 min step for a damped RAPINS), however
long the mission. The price is the classical one of a tracking correlator: a wrong lock carries over to the next
window (it is left by the grid only if the true offset lies within the radius of the wrong one).
"""

from __future__ import annotations

import time

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, FusionSolution
from rapins_grav.estimation.baselines.common import (
    horizontal_solution,
    interp_windows,
    need_measurements,
    other_linear,
    positive,
    reference,
    residuals,
    windows,
)

METRICS = ("msd", "mad")
COV_METHODS = ("spread", "curvature")


def tercom(problem: FusionProblem, *, window_s: float = 1800.0, search_radius_m: float = 3000.0,
           grid_step_m: float = 100.0, metric: str = "msd", remove_bias: bool = True, step_s: float | None = None,
           cov_method: str = "spread", model_sigma_mgal: float = 0.0, track: bool = False,
           max_points_per_call: int = 4_000_000) -> FusionSolution:
    """TERCOM correlation of sliding windows of gravity measurements against the map (see the module docstring).

    Parameters
    ----------
    problem : FusionProblem
        The problem whose gravity measurements (mGal) are correlated, with its error-state model.
    window_s, step_s : float
        A window's length and the spacing of window starts, s (step_s None: half a window).
    search_radius_m, grid_step_m : float
        The half-width and the spacing of the square grid of offsets, m.
    metric : {"msd", "mad"}
        The mean squared or the mean absolute difference.
    remove_bias : bool
        De-mean (MSD) or remove the median (MAD) of the residuals in each window.
    cov_method : {"spread", "curvature"}
        The covariance from the likelihood's spread over the grid or from its curvature at the best offset.
    model_sigma_mgal : float
        An extra residual sigma (map error etc.), mGal, added in quadrature.
    track : bool
        Centre each window's grid on the previous window's best offset (module docstring, "Tracking").
    max_points_per_call : int
        The largest number of map samples per call of the map sampler.

    Returns
    -------
    FusionSolution
        Horizontal states only (other states mean 0, var NaN); ``iterations`` = number of windows, ``converged``
        False when some window's best offset lies on the grid's edge or has no valid offset.
    """
    t_start = time.perf_counter()
    p = problem
    window_s, step_s, search_radius_m, grid_step_m, half = _checked_options(
        p, window_s, step_s, search_radius_m, grid_step_m, metric, cov_method, model_sigma_mgal)
    x_ref = reference(p)
    lin_o = other_linear(p, x_ref)
    ref_h = x_ref[:, [p.i_north, p.i_east]]
    u = np.arange(-half, half + 1) * grid_step_m
    on, oe = np.meshgrid(u, u, indexing="ij")
    off = np.stack([on.ravel(), oe.ravel()], axis=1)           # (G, 2)
    wins = windows(p, window_s, step_s)
    if not wins:
        raise InputError(f"no window of {window_s} s holds 3 or more gravity measurements.", key="window_s")
    best_off, covs, centres = [], [], []
    notes = []
    n_edge = 0
    n_empty = 0
    centre = np.zeros(2)                                       # grid centre, relative to the reference
    for sel, tc in wins:
        w_sig = np.sqrt(p.meas_sigma_mgal[sel] ** 2 + model_sigma_mgal**2)
        metric_val, loglik = _window_surface(p, sel, off, centre, ref_h, lin_o, w_sig, metric, remove_bias,
                                             max_points_per_call)
        if not np.any(np.isfinite(metric_val)):
            n_empty += 1
            continue
        b = int(np.nanargmin(metric_val))
        ib, jb = divmod(b, u.size)
        if ib in (0, u.size - 1) or jb in (0, u.size - 1):
            n_edge += 1
        covs.append(_window_cov(loglik, off, ib, jb, u.size, grid_step_m, cov_method))
        best_off.append(off[b] + centre)
        if track:
            centre = off[b] + centre
        centres.append(tc)
    if not best_off:
        raise InputError("TERCOM: in every window every offset of the grid leaves the map.", key="map_sample")
    if n_edge:
        notes.append(f"{n_edge} of {len(best_off)} window(s) had their best offset on the edge of the "
                     f"+-{search_radius_m:.0f} m search grid (the true offset may lie outside it)")
    if n_empty:
        notes.append(f"{n_empty} window(s) left the map for every offset and were skipped")
    offs = interp_windows(p, np.array(centres), np.array(best_off))
    pos_cov = interp_windows(p, np.array(centres), np.array(covs))
    err_h = ref_h + offs
    return horizontal_solution(p, x_ref, err_h, pos_cov, len(best_off), n_edge == 0 and n_empty == 0,
                               "; ".join(notes), time.perf_counter() - t_start)


def _checked_options(p, window_s, step_s, search_radius_m, grid_step_m, metric, cov_method, model_sigma_mgal):
    """The correlation's options checked (InputError naming the option otherwise): (window_s, step_s,
    search_radius_m, grid_step_m, the grid's half-width in steps)."""
    window_s = positive("window_s", window_s)
    step_s = positive("step_s", step_s if step_s is not None else 0.5 * window_s)
    search_radius_m = positive("search_radius_m", search_radius_m)
    grid_step_m = positive("grid_step_m", grid_step_m)
    if metric not in METRICS:
        raise InputError(f"metric must be one of {METRICS}, got {metric!r}.", key="metric")
    if cov_method not in COV_METHODS:
        raise InputError(f"cov_method must be one of {COV_METHODS}, got {cov_method!r}.", key="cov_method")
    if not (np.isfinite(model_sigma_mgal) and model_sigma_mgal >= 0):
        raise InputError(f"model_sigma_mgal must be >= 0 mGal, got {model_sigma_mgal}.", key="model_sigma_mgal")
    half = int(np.floor(search_radius_m / grid_step_m))
    if half < 1:
        raise InputError(f"grid_step_m = {grid_step_m} m must not exceed search_radius_m = {search_radius_m} m.",
                         key="grid_step_m")
    if (2 * half + 1) ** 2 > 4_000_000:
        raise InputError(f"a grid of {(2 * half + 1) ** 2} offsets is too fine; increase grid_step_m.",
                         key="grid_step_m")
    need_measurements(p, "TERCOM")
    return window_s, step_s, search_radius_m, grid_step_m, half


def _window_surface(p, sel, off, centre, ref_h, lin_o, w_sig, metric, remove_bias, max_points_per_call):
    """The metric (G,) (mGal^2 for "msd", mGal for "mad"; NaN where a sample leaves the map) and the log-likelihood
    (G,) (-inf there) of the window's measurements `sel` (residual sigmas w_sig, mGal) at the offsets `off` (G, 2) m
    from the grid centre `centre` (2,) m relative to the reference horizontal error ref_h."""
    G = off.shape[0]
    ke = p.meas_epoch[sel]
    metric_val = np.full(G, np.nan)
    loglik = np.full(G, -np.inf)
    rows = max(1, int(max_points_per_call // sel.size))
    for g0 in range(0, G, rows):
        o = off[g0:g0 + rows] + centre
        en = ref_h[ke, 0][None, :] + o[:, 0:1]
        ee = ref_h[ke, 1][None, :] + o[:, 1:2]
        d, inside = residuals(p, sel, en, ee, lin_o)
        ok = np.all(inside, axis=1)
        d = np.where(inside, d, 0.0)
        if metric == "msd":
            if remove_bias:
                wt = 1.0 / w_sig**2
                d = d - (np.sum(wt * d, axis=1) / np.sum(wt))[:, None]
            m_val = np.mean(d * d, axis=1)
            ll = -0.5 * np.sum((d / w_sig) ** 2, axis=1)
        else:
            if remove_bias:
                d = d - np.median(d, axis=1)[:, None]
            m_val = np.mean(np.abs(d), axis=1)
            ll = -np.sqrt(2.0) * np.sum(np.abs(d) / w_sig, axis=1)
        metric_val[g0:g0 + rows] = np.where(ok, m_val, np.nan)
        loglik[g0:g0 + rows] = np.where(ok, ll, -np.inf)
    return metric_val, loglik


def _window_cov(loglik, off, ib, jb, n_side, grid_step_m, cov_method):
    """The window's horizontal covariance (2, 2) m^2 from its log-likelihood surface (G,) over the offsets (G, 2) m:
    the likelihood-weighted spread plus the grid's quantization variance, or ("curvature") the curvature at the best
    offset (ib, jb) capped by the spread's largest variance."""
    lw = loglik - np.max(loglik)
    wgt = np.exp(lw)
    wgt /= wgt.sum()
    mu = wgt @ off
    dev = off - mu                                         # (the spread does not depend on the centre)
    c_spread = np.einsum("g,gi,gj->ij", wgt, dev, dev) + np.eye(2) * grid_step_m**2 / 12.0
    if cov_method == "curvature":
        return _curvature_cov(lw.reshape(n_side, n_side), ib, jb, grid_step_m,
                              float(np.linalg.eigvalsh(c_spread)[-1]))
    return c_spread


def _curvature_cov(ll: np.ndarray, ib: int, jb: int, h: float, max_var: float) -> np.ndarray:
    """-inverse Hessian of the log-likelihood surface ll (rows north, columns east, spacing h) at (ib, jb) from a
    least-squares quadratic fit over the 3x3 neighbourhood; principal variances capped at max_var."""
    n0, n1 = ll.shape
    i0 = min(max(ib, 1), n0 - 2)
    j0 = min(max(jb, 1), n1 - 2)
    patch = ll[i0 - 1:i0 + 2, j0 - 1:j0 + 2]
    if not np.all(np.isfinite(patch)):
        return np.eye(2) * max_var
    a, b = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], indexing="ij")
    a, b = a.ravel() * h, b.ravel() * h
    A = np.stack([np.ones(9), a, b, 0.5 * a * a, a * b, 0.5 * b * b], axis=1)
    coef = np.linalg.lstsq(A, patch.ravel(), rcond=None)[0]
    hess = np.array([[coef[3], coef[4]], [coef[4], coef[5]]])
    info = -hess
    lam, vec = np.linalg.eigh(info)
    var = 1.0 / np.maximum(lam, 1.0 / max_var)
    return (vec * var) @ vec.T
