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
    return gravity_costs_along(p, [err_epoch_m], pin_sigma_m=pin_sigma_m)[0]


def gravity_costs_along(p: FusionProblem, tracks, *, pin_sigma_m=1.0) -> list:
    """`gravity_cost_along` of several tracks under the same pins: the filter's covariance, gains and innovation
    variances do not depend on the track, only on the pins and on which measurements are on the map, so tracks
    with the same on-map mask share one covariance pass and each pays only for its mean.

    Parameters
    ----------
    p : FusionProblem
        A problem without map-error nodes.
    tracks : sequence of (K, 2) arrays
        Horizontal error tracks (north, east), m, INS - true.
    pin_sigma_m : float or (K,) array
        Sigma of the pins, m (as in `gravity_cost_along`).

    Returns
    -------
    list of (gravity (M,), pins (K,), inside (M,)) per track, as `gravity_cost_along` returns them.
    """
    if p.map_field is not None:
        raise InputError("the profiled gravity cost needs the map error as a state in time", key="map_field")
    pins = np.broadcast_to(np.asarray(pin_sigma_m, float), (p.n_epochs,))
    passes, out = {}, []
    for err in tracks:
        e = np.asarray(err, float)
        em = e[p.meas_epoch]
        lat, lon = true_position(p.meas_lat_ins_rad, p.meas_lon_ins_rad, em[:, 0], em[:, 1])
        v, _, _, inside = sample_map_safe(p.map_sample, lat, lon)
        resid = np.where(inside, p.meas_value_mgal - v, 0.0)
        key = inside.tobytes()
        if key not in passes:
            passes[key] = _covariance_pass(p, pins, inside)
        out.append((*_mean_pass(p, passes[key], e, resid, inside), inside))
    return out


def _covariance_pass(p: FusionProblem, pins: np.ndarray, inside: np.ndarray):
    """The track-independent half of the pinned filter: per epoch the pins' innovation covariance S (K, 2, 2), m^2,
    and gain factor S^-1 P[ij, :] (K, 2, n); per on-map measurement P c (M, n) and its innovation variance (M,),
    mGal^2."""
    ij = [p.i_north, p.i_east]
    P = p.prior_cov.copy()
    K, n = p.n_epochs, p.n_states
    S_all, Y_all = np.empty((K, 2, 2)), np.empty((K, 2, n))
    Pc_all, s_all = np.zeros((p.n_meas, n)), np.ones(p.n_meas)
    bounds = np.searchsorted(p.meas_epoch, np.arange(K + 1))
    for k in range(K):
        R = pins[k] ** 2 * np.eye(2)
        if k:
            P = p.transition[k - 1] @ P @ p.transition[k - 1].T + p.process_cov[k - 1]
        S = P[np.ix_(ij, ij)] + R
        Y_all[k] = np.linalg.solve(S, P[ij, :])
        S_all[k] = S
        G = Y_all[k].T
        P = P - G @ S @ G.T
        for jj in range(bounds[k], bounds[k + 1]):
            if not inside[jj]:
                continue
            c = p.meas_linear[jj]
            Pc = P @ c
            sj = float(c @ Pc) + p.meas_sigma_mgal[jj] ** 2
            Pc_all[jj], s_all[jj] = Pc, sj
            P = P - np.outer(Pc, Pc) / sj
        P = 0.5 * (P + P.T)
    return S_all, Y_all, Pc_all, s_all, bounds


def _mean_pass(p: FusionProblem, cov_pass, e: np.ndarray, resid: np.ndarray, inside: np.ndarray):
    """The track's half of the pinned filter: its mean through the gains of `_covariance_pass`, and the costs
    (gravity (M,), pins (K,)) of `gravity_cost_along`."""
    S_all, Y_all, Pc_all, s_all, bounds = cov_pass
    ij = [p.i_north, p.i_east]
    x = p.prior_mean.copy()
    cost = np.zeros(p.n_meas)
    c_dyn = np.zeros(p.n_epochs)
    for k in range(p.n_epochs):
        if k:
            x = p.transition[k - 1] @ x
        nu = e[k] - x[ij]
        c_dyn[k] = 0.5 * float(nu @ np.linalg.solve(S_all[k], nu))
        x = x + Y_all[k].T @ nu
        for jj in range(bounds[k], bounds[k + 1]):
            if not inside[jj]:
                continue
            sj = s_all[jj]
            nu_j = resid[jj] - p.meas_linear[jj] @ x
            cost[jj] = 0.5 * nu_j * nu_j / sj
            x = x + Pc_all[jj] * (nu_j / sj)
    return cost, c_dyn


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
    if ins_cost is None or causal:     # the two tracks share the filter's covariance pass
        ins_cost, (g_sol, d_sol, _) = gravity_costs_along(p, [np.zeros((K, 2)), e_sol], pin_sigma_m=pin)
    else:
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
