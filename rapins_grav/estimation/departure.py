"""Solution separation against the INS alone: is the solution's departure from the INS what the data say?

Where the field is weak the window posterior is the INS prior itself (a single hour carries less information than
the INS), and a wrong solution sits close to the INS with a covariance that shrank anyway: the linear terms of the
measurement (the Eotvos effect of the velocity error, the normal gravity of the north error) share their band with
the map error and give information that rests on the map error having exactly its budgeted statistics
(docs/false_fix.md): there the window check (estimation.integrity) has the INS prior to go by. The second check,
`verify_departure`, is solution separation against the INS alone as the hypothesis "the map fixed nothing": the
departure of the solution from the INS is verified when the data prefer the solution's track to the INS track by a
log posterior ratio Lambda = J(INS) - J(solution) > -ln(alpha), with J
the fusion cost (gravity, prior and dynamics) profiled over every other state (`gravity_cost_along`). The prior
and dynamics share matters: a departure the gravity cost alone prefers (a track fitted to the map's error) must also
pay for the INS error it claims. Where it is not verified the covariance becomes the INS hypothesis's,
P_INS + d d^T (d the departure), and a departure beyond the protection level of that difference falls back to the
INS. That is an alert too. `estimation.integrity.check_integrity` runs it after the window check. It reads no
truth. Units: m, mGal, s, rad.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, FusionSolution, sample_map_safe, true_position


def ins_position_covariance(p: FusionProblem) -> np.ndarray:
    """Covariance of the horizontal error of the INS alone: the problem's prior propagated through its transitions
    and process noise, with no measurement (P_k+1 = Phi_k P_k Phi_k^T + Q_k).

    Parameters
    ----------
    p : FusionProblem

    Returns
    -------
    np.ndarray (K, 2, 2)
        The (north, east) block at each epoch, m^2.
    """
    P = p.prior_cov.copy()
    out = np.empty((p.n_epochs, 2, 2))
    ij = np.array([p.i_north, p.i_east])
    out[0] = P[np.ix_(ij, ij)]
    for k in range(p.n_epochs - 1):
        F = p.transition[k]
        P = F @ P @ F.T + p.process_cov[k]
        out[k + 1] = P[np.ix_(ij, ij)]
    return 0.5 * (out + np.swapaxes(out, 1, 2))


def gravity_cost_along(p: FusionProblem, err_epoch_m: np.ndarray, *, pin_sigma_m=1.0):
    """The fusion cost along a pinned horizontal error track: per gravity measurement and per epoch (the pins).

    A Kalman filter over the problem's linear model, with the horizontal error as a measurement of sigma
    ``pin_sigma_m`` at every epoch and the gravity rows z_j - map(true position at e_j) = c_j . x + v_j: the minimum
    over all other states of a linear least-squares cost is half the sum of its normalized innovations squared; the
    j-th gravity innovation's share (0 off the map) and each epoch's pin share are returned. Sums over any time span are that span's cost
    given the data before it. Needs the map error as a state in time (a temporal problem: no map-error nodes).

    Parameters
    ----------
    p : FusionProblem
        A problem without map-error nodes.
    err_epoch_m : (K, 2) array
        The horizontal error track (north, east), m, INS - true.
    pin_sigma_m : float or (K,) array
        Sigma of the pins, m: 1 m holds a smooth track (a smoother's); a filter's track, which jumps at every update,
        is held loosely at its own sigma, or its jumps would read as velocity errors through the Eotvos term.

    Returns
    -------
    (gravity (M,) 0.5 nu_j^2 / s_j, pins (K,) the pins' share per epoch: the prior and dynamics cost of the track,
    inside (M,) the on-map mask); costs dimensionless.
    """
    if p.map_field is not None:
        raise InputError("the profiled gravity cost needs the map error as a state in time", key="map_field")
    e = np.asarray(err_epoch_m, float)
    ij = [p.i_north, p.i_east]
    x = p.prior_mean.copy()
    P = p.prior_cov.copy()
    cost = np.zeros(p.n_meas)
    c_dyn = np.zeros(p.n_epochs)
    em = e[p.meas_epoch]
    lat, lon = true_position(p.meas_lat_ins_rad, p.meas_lon_ins_rad, em[:, 0], em[:, 1])
    v, _, _, inside = sample_map_safe(p.map_sample, lat, lon)
    resid = np.where(inside, p.meas_value_mgal - v, 0.0)
    bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1))
    pins = np.broadcast_to(np.asarray(pin_sigma_m, float), (p.n_epochs,))
    for k in range(p.n_epochs):
        R = pins[k] ** 2 * np.eye(2)
        if k:
            x = p.transition[k - 1] @ x
            P = p.transition[k - 1] @ P @ p.transition[k - 1].T + p.process_cov[k - 1]
        nu = e[k] - x[ij]
        S = P[np.ix_(ij, ij)] + R
        G = np.linalg.solve(S, P[ij, :]).T
        c_dyn[k] = 0.5 * float(nu @ np.linalg.solve(S, nu))
        x = x + G @ nu
        P = P - G @ S @ G.T
        for jj in range(bounds[k], bounds[k + 1]):
            if not inside[jj]:
                continue
            c = p.meas_linear[jj]
            Pc = P @ c
            sj = float(c @ Pc) + p.meas_sigma_mgal[jj] ** 2
            nu_j = resid[jj] - c @ x
            cost[jj] = 0.5 * nu_j * nu_j / sj
            x = x + Pc * (nu_j / sj)
            P = P - np.outer(Pc, Pc) / sj
        P = 0.5 * (P + P.T)
    return cost, c_dyn, inside


def verify_departure(p_temporal: FusionProblem, sol: FusionSolution, *, window_s: float, alpha: float,
                     protection_k: float, causal: bool, ins_cost: np.ndarray | None = None,
                     ins_cov: np.ndarray | None = None):
    """Solution separation against the INS alone (module docstring).

    Parameters
    ----------
    p_temporal : FusionProblem
        The problem with the map error as a state in time (the same measurements as the solution's problem).
    sol : FusionSolution
    window_s : float
        Span of the likelihood ratio, s: centred windows (half-overlapping) for a smoother, the trailing span for a
        causal solution; the whole mission when it is shorter.
    alpha : float
        The test's level: verified when Lambda > -ln(alpha).
    protection_k : float
        A departure beyond protection_k sigma of (P_INS - P_sol) that is not verified falls back to the INS.
    causal : bool
    ins_cost : tuple or None
        `gravity_cost_along` of the INS track (zero correction), if already computed (it
        is the same for every smoother solution of the problem).
    ins_cov : (K, 2, 2) array or None
        The INS-alone horizontal covariance, m^2.

    Returns
    -------
    (solution, unverified (K,) bool, Lambda (K,) per epoch, fallback (K,) bool, ins_cost)
    """
    p = p_temporal
    K = p.n_epochs
    ij = [p.i_north, p.i_east]
    e_sol = sol.mean[:, ij]
    # a smoother's track is held tightly; a causal solution's at its own sigma, and the INS hypothesis alike
    pin = np.sqrt(0.5 * (sol.pos_cov[:, 0, 0] + sol.pos_cov[:, 1, 1])) if causal else 1.0
    if ins_cost is None or causal:
        ins_cost = gravity_cost_along(p, np.zeros((K, 2)), pin_sigma_m=pin)
    g_sol, d_sol, _ = gravity_cost_along(p, e_sol, pin_sigma_m=pin)
    # the log posterior ratio of the two tracks: gravity and prior/dynamics shares, J(INS) - J(solution)
    cum_g = np.concatenate([[0.0], np.cumsum(ins_cost[0] - g_sol)])
    cum_d = np.concatenate([[0.0], np.cumsum(ins_cost[1] - d_sol)])
    t, tm = p.epoch_time_s, p.meas_time_s
    W = min(window_s, float(t[-1] - t[0]))
    if causal:
        lo, hi = np.maximum(t - W, t[0]), t
    else:
        a = np.clip(t - 0.5 * W, t[0], t[-1] - W)
        lo, hi = a, a + W
    lam = (cum_g[np.searchsorted(tm, hi, side="right")] - cum_g[np.searchsorted(tm, lo, side="left")]
           + cum_d[np.searchsorted(t, hi, side="right")] - cum_d[np.searchsorted(t, lo, side="left")])
    unverified = lam <= -math.log(alpha)
    P_ins = ins_position_covariance(p) if ins_cov is None else ins_cov
    mean, pos_cov = sol.mean.copy(), sol.pos_cov.copy()
    fallback = np.zeros(K, bool)
    for k in np.flatnonzero(unverified):
        d = e_sol[k]
        target = P_ins[k] + np.outer(d, d)
        diff = target - sol.pos_cov[k]
        w, V = np.linalg.eigh(0.5 * (diff + diff.T))
        pos_cov[k] = sol.pos_cov[k] + (V * np.maximum(w, 0.0)) @ V.T
        Dd = P_ins[k] - sol.pos_cov[k]
        wd, Vd = np.linalg.eigh(0.5 * (Dd + Dd.T))
        Dd = (Vd * np.maximum(wd, 1e-6 * max(wd.max(), 1e-12))) @ Vd.T
        if d @ np.linalg.solve(Dd, d) > protection_k ** 2:      # an unsupported departure: back to the INS
            fallback[k] = True
            mean[k, ij] = 0.0
            pos_cov[k] = P_ins[k]
    var = sol.var.copy()
    var[:, p.i_north], var[:, p.i_east] = pos_cov[:, 0, 0], pos_cov[:, 1, 1]
    return replace(sol, mean=mean, pos_cov=pos_cov, var=var), unverified, lam, fallback, ins_cost
