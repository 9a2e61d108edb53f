"""ICCP: iterative closest contour point matching of gravity measurements to the map.

Sources: B. Behzad and M. Behzad, "Iterative closest contour point: an image registration approach to terrain
navigation", 1995 (ICCP for bathymetry, after Besl & McKay's ICP); J. Bishop, "Gravitational field maps and
navigational errors", IEEE J. Oceanic Eng. 27(3), 2002 (ICCP with gravity maps and its error behaviour).

Method, per sliding window of ``window_s`` s (the same windows as TERCOM):
  1. The INS points of the window in local metric coordinates q_j (north, east about the window's INS centroid).
     The current alignment T maps them to estimated true points y_j = T(q_j) = R(theta) q_j + t; the implied
     horizontal error is e_j = q_j - y_j (error = INS - true). Start: T from the reference error (the propagated
     prior mean) or ``initial_offset``.
  2. Closest contour point: each y_j is moved to the map's iso-contour of its measured value
     c_j = z_j - (linear part at the reference) - bias by Newton steps along the gradient,
     y <- y - (f(y) - c_j) grad f / |grad f|^2 (the minimum-norm step onto the linearized contour, i.e. the foot of
     the perpendicular; ``newton_steps`` of them, each limited to ``max_step_m``). Points whose gradient is below
     ``min_gradient_mgal_km`` stay where they are (their contour is undefined).
  3. The rigid transform that best aligns q_j to the contour points x_j in weighted least squares (``weighting``:
     "none" = classical equal weights; "gradient" (default) = weights |grad f|^2 / sigma_j^2, the weighted ICCP
     that keeps points of weak gradient, whose contour points are pushed far by noise, from dominating) (2-D Kabsch/Procrustes:
     rotation about the centroid + translation), or the translation only (``rotation=False``: the mean of x_j - q_j).
     Translation only is adequate for short windows of a damped INS (heading error of the platform azimuth is small
     over a window); ``rotation=True`` estimates the track's rotation as well.
  4. Repeat 2-3 until the transform changes by less than ``tol_m`` (translation, and rotation x window radius)
     or ``max_iterations``.
With ``estimate_bias`` an unknown constant (gravimeter bias, slowly varying linear terms) is subtracted from the
contour values (classical ICCP has no bias; at sea the gravimeter bias makes it necessary). It is solved jointly with
the translation in step 3 (the contour points move by -u_j db, u_j = grad f / |grad f|^2, for a bias change db): a
3-unknown linear least squares; alternating plain-mean bias updates and alignments was found to diverge when the
window's gradients are alike. ICCP converges linearly, slowly along weakly observed directions: ``converged`` uses
the extrapolated distance to the fixed point (change * r / (1 - r), r the ratio of successive changes) and is often
False after max_iterations although the estimate is good; the rotation option is less robust in the tests.

The window's error is e at the window's INS centroid (= -t); epochs get it interpolated between window centres, plus
nothing else (the reference is included in the start only). pos_cov is the local Fisher covariance of the
translation at the converged alignment, (sum_j g'_j g'_j^T / sigma_j^2)^-1 with g'_j the map gradient (de-meaned
over the window when the bias is estimated, since a common offset in value is then not information), each
principal variance capped at the open-loop (prior) variance of the window. It ignores multimodality: ICCP is a local
method with a capture region of about a correlation length around its start.

Assumptions: the error is a rigid motion of the track over the window; ICCP starts within the capture region of the
true alignment (combine with TERCOM for a coarse start: ``initial_offset``); the map gradient does not vanish along
most of the window.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, FusionSolution
from rapins_grav.estimation.baselines.common import (
    cap_cov_from_information,
    horizontal_solution,
    interp_windows,
    need_measurements,
    open_loop_cov,
    other_linear,
    positive,
    reference,
    residuals,
    windows,
)

WEIGHTINGS = ("gradient", "none")


def iccp(problem: FusionProblem, *, window_s: float = 1800.0, step_s: float | None = None, rotation: bool = False,
         estimate_bias: bool = True, weighting: str = "gradient", max_iterations: int = 500, tol_m: float = 0.5, newton_steps: int = 3,
         max_step_m: float = 1000.0, min_gradient_mgal_km: float = 0.05,
         initial_offset=None) -> FusionSolution:
    """ICCP alignment of sliding windows of gravity measurements to the map's contours (module docstring).

    Parameters
    ----------
    problem : FusionProblem
        The linearized fusion problem (its gravity measurements, mGal, and error-state model).
    window_s, step_s : float
        The window length and the spacing of window starts, s (``step_s`` default ``window_s / 2``).
    rotation : bool
        A rigid transform (rotation and translation) instead of a translation only.
    estimate_bias : bool
        Remove the mean misfit from the contour values at each iteration.
    weighting : {"gradient", "none"}
        Weight of a point in the alignment: its squared gradient over its variance, or one.
    max_iterations : int
        The largest number of outer ICCP iterations.
    tol_m : float
        The convergence threshold of the outer loop, m.
    newton_steps : int
        Newton steps of the closest-contour-point search.
    max_step_m : float
        The largest Newton step, m.
    min_gradient_mgal_km : float
        Points with a weaker map gradient (mGal/km) keep their position.
    initial_offset : array_like of 2 floats or None
        (north_m, east_m): the start of every window's horizontal error instead of the reference.

    Returns
    -------
    FusionSolution
        Horizontal states only (other states mean 0, var NaN); ``iterations`` = the largest number of ICCP
        iterations of any window; ``converged`` False if some window did not converge.
    """
    t_start = time.perf_counter()
    p = problem
    window_s, step_s, tol_m, max_step_m, initial_offset = _checked_options(
        p, window_s, step_s, tol_m, max_step_m, max_iterations, newton_steps, min_gradient_mgal_km, weighting,
        initial_offset)
    g_min = max(min_gradient_mgal_km * 1e-3, 1e-9)

    x_ref = reference(p)
    lin_o = other_linear(p, x_ref)
    ref_h = x_ref[:, [p.i_north, p.i_east]]
    ih = [p.i_north, p.i_east]
    P_ol = open_loop_cov(p)[:, ih][:, :, ih]
    wins = windows(p, window_s, step_s)
    if not wins:
        raise InputError(f"no window of {window_s} s holds 3 or more gravity measurements.", key="window_s")
    idx, valid, centres, nv, q, rad = _window_arrays(p, wins)
    W = len(wins)
    if initial_offset is None:
        e0 = np.sum(ref_h[p.meas_epoch[idx]] * valid[..., None], axis=1) / nv[:, None]
    else:
        e0 = np.broadcast_to(initial_offset, (W, 2)).copy()
    sig = p.meas_sigma_mgal[idx]
    ev = _Evaluator(p, idx, q, valid, lin_o, p.meas_linear[idx][..., ih])
    R, t, n_iter, converged = _iterate(ev, q, e0, sig, rad, rotation, estimate_bias, weighting, max_iterations, tol_m,
                                       newton_steps, max_step_m, g_min)
    covs, out = _window_covariances(p, ev, R, t, q, sig, idx, valid, nv, P_ol, estimate_bias)
    keep = ~out
    if not keep.any():
        raise InputError("ICCP: every window left the map.", key="map_sample")
    n_fail = int(np.sum(~converged & keep))
    n_out = int(np.sum(out))
    err_h = interp_windows(p, centres[keep], -t[keep])
    pos_cov = interp_windows(p, centres[keep], covs[keep])
    return horizontal_solution(p, x_ref, err_h, pos_cov, int(n_iter.max()), n_fail == 0 and n_out == 0,
                               _message(n_fail, int(keep.sum()), max_iterations, centres[np.argmax(~converged & keep)],
                                        n_out), time.perf_counter() - t_start)


def _message(n_fail: int, n_kept: int, max_iterations: int, t_first_fail_s: float, n_out: int) -> str:
    """The solution's message: the windows that did not converge (and the centre time of the first, s) and those
    that left the map; "" when there are none."""
    unconverged = (f"{n_fail} of {n_kept} window(s) did not converge within {max_iterations} iterations "
                   f"(first centred at t = {t_first_fail_s:.0f} s)") if n_fail else ""
    off_map = f"{n_out} window(s) left the map and were skipped" if n_out else ""
    return "; ".join(note for note in (unconverged, off_map) if note)


def _checked_options(p, window_s, step_s, tol_m, max_step_m, max_iterations, newton_steps, min_gradient_mgal_km,
                     weighting, initial_offset):
    """The alignment's options checked (InputError naming the option otherwise): (window_s, step_s, tol_m,
    max_step_m, the initial offset as a (2,) array in m or None)."""
    window_s = positive("window_s", window_s)
    step_s = positive("step_s", step_s if step_s is not None else 0.5 * window_s)
    tol_m = positive("tol_m", tol_m)
    max_step_m = positive("max_step_m", max_step_m)
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 1):
        raise InputError(f"max_iterations must be a positive integer, got {max_iterations!r}.", key="max_iterations")
    if not (isinstance(newton_steps, (int, np.integer)) and newton_steps >= 1):
        raise InputError(f"newton_steps must be a positive integer, got {newton_steps!r}.", key="newton_steps")
    if not (np.isfinite(min_gradient_mgal_km) and min_gradient_mgal_km >= 0):
        raise InputError(f"min_gradient_mgal_km must be >= 0, got {min_gradient_mgal_km}.",
                         key="min_gradient_mgal_km")
    if weighting not in WEIGHTINGS:
        raise InputError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}.", key="weighting")
    if initial_offset is not None:
        initial_offset = np.asarray(initial_offset, float)
        if initial_offset.shape != (2,) or not np.all(np.isfinite(initial_offset)):
            raise InputError("initial_offset must be two finite numbers (north_m, east_m).", key="initial_offset")
    need_measurements(p, "ICCP")
    return window_s, step_s, tol_m, max_step_m, initial_offset


def _window_arrays(p, wins):
    """All windows at once: (W, m) measurement indices padded with a repeated index, their mask, the window centres
    (W,) s, the counts (W,), the INS points' local metric coordinates about their centroid (W, m, 2) m and their rms
    radius (W,) m."""
    W = len(wins)
    m_max = max(sel.size for sel, _ in wins)
    idx = np.empty((W, m_max), dtype=np.int64)
    valid = np.zeros((W, m_max), dtype=bool)
    for w, (sel, _) in enumerate(wins):
        idx[w, :sel.size] = sel
        idx[w, sel.size:] = sel[-1]
        valid[w, :sel.size] = True
    centres = np.array([tc for _, tc in wins])
    lat_i, lon_i = p.meas_lat_ins_rad[idx], p.meas_lon_ins_rad[idx]
    nv = valid.sum(axis=1)
    lat0 = np.sum(lat_i * valid, axis=1) / nv
    lon0 = np.sum(lon_i * valid, axis=1) / nv
    r_m, r_n = radii(lat0)
    # local metric coordinates of the INS points about their centroid, (W, m, 2)
    q = np.stack([(lat_i - lat0[:, None]) * r_m[:, None],
                  (lon_i - lon0[:, None]) * (r_n * np.cos(lat0))[:, None]], axis=-1)
    q = np.where(valid[..., None], q, 0.0)
    rad = np.sqrt(np.sum(np.sum(q * q, axis=-1) * valid, axis=1) / nv)
    return idx, valid, centres, nv, q, rad


@dataclass(frozen=True)
class _Evaluator:
    """The windows' residuals at candidate true points: problem, indices and mask (W, m), INS points (W, m, 2) m, the
    other states' linear terms and the linear horizontal terms c_h (W, m, 2) mGal/m."""

    p: FusionProblem
    idx: np.ndarray
    q: np.ndarray
    valid: np.ndarray
    lin_o: np.ndarray
    c_h: np.ndarray

    def __call__(self, y):
        """Residuals (W, m) mGal, effective gradients (map gradient minus c_h, (W, m, 2) mGal/m) and the inside
        mask at the true points y (W, m, 2) m."""
        e = self.q - y
        d, gn, ge, inside = residuals(self.p, self.idx, e[..., 0], e[..., 1], self.lin_o, with_gradient=True)
        inside = inside & self.valid
        geff = np.stack([np.where(inside, gn, 0.0), np.where(inside, ge, 0.0)], axis=-1) - self.c_h
        return np.where(inside, d, 0.0), geff, inside


def _iterate(ev, q, e0, sig, rad, rotation, estimate_bias, weighting, max_iterations, tol_m, newton_steps,
             max_step_m, g_min):
    """The outer ICCP loop over all windows from the horizontal errors e0 (W, 2) m: closest contour points, the
    joint bias step, the alignment and the convergence test. Returns R (W, 2, 2), t (W, 2) m (error at the
    centroid = -t), the iterations (W,) and the converged mask (W,)."""
    W = q.shape[0]
    R = np.broadcast_to(np.eye(2), (W, 2, 2)).copy()
    t = -e0                                   # y = R q + t, error at the centroid = -t
    active = np.ones(W, dtype=bool)           # still iterating
    converged = np.zeros(W, dtype=bool)
    n_iter = np.zeros(W, dtype=np.int64)
    prev_change = np.full(W, np.inf)
    for it in range(1, max_iterations + 1):
        y = np.einsum("wij,wmj->wmi", R, q) + t[:, None, :]
        d, geff, inside = ev(y)
        g2 = np.sum(geff * geff, axis=-1)
        ok = inside & (g2 > g_min**2)
        g2c = np.maximum(g2, g_min**2)
        w_pt = np.where(ok, g2c / sig**2 if weighting == "gradient" else 1.0, 0.0)
        if estimate_bias and it == 1:
            # start: the bias minimising the alignment's own objective sum w_j ((d_j - b) / |g_j|)^2
            wb = w_pt / g2c
            bias = np.sum(wb * d, axis=1) / np.maximum(np.sum(wb, axis=1), 1e-300)
        elif not estimate_bias:
            bias = np.zeros(W)
        x, ok, geff, g2 = _contour_points(ev, y, d, geff, g2, ok, bias, newton_steps, max_step_m, g_min)
        w_use = np.where(ok, w_pt, 0.0)
        enough = np.sum(ok, axis=1) >= 3
        if estimate_bias:
            x, bias = _joint_bias_step(x, R, q, geff, g2, ok, w_use, enough, active, bias, g_min)
        R_new, t_new = _align(q, x, rotation, w_use, enough)
        change = np.linalg.norm(t_new - t, axis=1) + rad * np.linalg.norm(R_new - R, axis=(1, 2)) / np.sqrt(2.0)
        upd = active & enough
        R[upd], t[upd] = R_new[upd], t_new[upd]
        n_iter[active] = it
        # Linear convergence: the distance still to go is about change * r / (1 - r), r = change / previous.
        r = np.clip(change / np.maximum(prev_change, 1e-300), 0.0, 0.999)
        togo = change * np.maximum(1.0, r / (1.0 - r))
        done = active & ((togo < tol_m) | ~enough)
        converged |= done & enough
        active &= ~done
        prev_change = change
        if not active.any():
            break
    return R, t, n_iter, converged


def _contour_points(ev, y, d, geff, g2, ok, bias, newton_steps, max_step_m, g_min):
    """Newton steps from the points y (W, m, 2) m toward the contour h = z - bias: moving the true point by dy
    changes h by geff . dy (geff = map gradient minus the linear horizontal terms c_N, c_E, ~1e-3 mGal/m
    normal-gravity error). Returns the contour points (W, m, 2) m, the mask of points used, and the last gradients
    (W, m, 2) mGal/m and their squared norms."""
    x = y
    for s in range(newton_steps):
        if s:
            d, geff, inside_s = ev(x)
            g2 = np.sum(geff * geff, axis=-1)
            ok = ok & inside_s & (g2 > g_min**2)
        mis = np.where(ok, d - bias[:, None], 0.0)
        step = mis[..., None] * geff / np.maximum(g2, g_min**2)[..., None]
        norm = np.linalg.norm(step, axis=-1)
        step = step * np.minimum(1.0, max_step_m / np.maximum(norm, 1e-300))[..., None]
        x = x + np.where(ok[..., None], step, 0.0)
    return x, ok, geff, g2


def _joint_bias_step(x, R, q, geff, g2, ok, w_use, enough, active, bias, g_min):
    """The translation and the bias change solved jointly (3 unknowns, linear least squares): the contour points
    move with the bias, dx_j/db = -u_j, u_j = geff_j / |geff_j|^2 (one Newton step). This converges where
    alternating bias/alignment updates stall or diverge (they trade off when the window's gradients are alike).
    Returns the contour points moved by the bias change (W, m, 2) m and the bias (W,) mGal."""
    u = np.where(ok[..., None], geff / np.maximum(g2, g_min**2)[..., None], 0.0)
    y_rot = np.einsum("wij,wmj->wmi", R, q)
    a = np.concatenate([np.broadcast_to(np.eye(2), u.shape[:2] + (2, 2)), u[..., None]], axis=-1)  # (W,m,2,3)
    rhs = x - y_rot                                   # want y_rot + t + db u = x
    nmat = np.einsum("wm,wmki,wmkj->wij", w_use, a, a) + 1e-12 * np.eye(3)
    nrhs = np.einsum("wm,wmki,wmk->wi", w_use, a, rhs)
    sol = np.linalg.solve(nmat, nrhs[..., None])[..., 0]
    db = np.where(enough, sol[:, 2], 0.0)
    bias = bias + np.where(active, db, 0.0)
    return x - db[:, None, None] * u, bias


def _window_covariances(p, ev, R, t, q, sig, idx, valid, nv, P_ol, estimate_bias):
    """Each window's horizontal covariance (W, 2, 2) m^2 from the gradients' information at the aligned points
    (demeaned when the bias is estimated), capped by the open-loop covariance P_ol at the window's epoch, and the
    mask (W,) of windows entirely off the map."""
    W = q.shape[0]
    y = np.einsum("wij,wmj->wmi", R, q) + t[:, None, :]
    _, geff, inside = ev(y)
    out = ~np.any(inside, axis=1)
    w = np.where(inside, 1.0 / sig**2, 0.0)
    g = geff
    if estimate_bias:
        g = g - (np.einsum("wm,wmi->wi", w, g) / np.maximum(w.sum(axis=1), 1e-300)[:, None])[:, None, :]
    info = np.einsum("wm,wmi,wmj->wij", w, g, g)
    kc = np.clip(np.round(np.sum(p.meas_epoch[idx] * valid, axis=1) / nv).astype(int), 0, p.n_epochs - 1)
    covs = np.array([cap_cov_from_information(info[w_], float(np.linalg.eigvalsh(P_ol[kc[w_]])[-1]))
                     for w_ in range(W)])
    return covs, out


def _align(q: np.ndarray, x: np.ndarray, rotation: bool, w: np.ndarray, ok: np.ndarray):
    """Per window, the weighted least-squares rigid transform x ~ R q + t minimising sum w_j |R q_j + t - x_j|^2
    (2-D Kabsch with a proper rotation), or the translation only. q, x (W, m, 2); w (W, m); windows with ok False
    get the identity. Returns R (W, 2, 2), t (W, 2)."""
    W = q.shape[0]
    ws = np.where(ok, w.sum(axis=1), 1.0)
    wn = np.where(ok[:, None], w / ws[:, None], 0.0)
    R = np.broadcast_to(np.eye(2), (W, 2, 2)).copy()
    if not rotation:
        return R, np.einsum("wm,wmi->wi", wn, x - q)
    qm = np.einsum("wm,wmi->wi", wn, q)
    xm = np.einsum("wm,wmi->wi", wn, x)
    h = np.einsum("wm,wmi,wmj->wij", wn, q - qm[:, None], x - xm[:, None])
    u, _, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, 1, 2)
    sgn = np.sign(np.linalg.det(v @ np.swapaxes(u, 1, 2)))
    sgn = np.where(sgn == 0, 1.0, sgn)
    dfix = np.zeros((W, 2, 2))
    dfix[:, 0, 0] = 1.0
    dfix[:, 1, 1] = sgn
    Rk = v @ dfix @ np.swapaxes(u, 1, 2)
    R[ok] = Rk[ok]
    t = xm - np.einsum("wij,wj->wi", R, qm)
    return R, t
