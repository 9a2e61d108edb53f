"""Helpers shared by the classical map-matching baselines (TERCOM, ICCP, PMF, EKF).

Every baseline works on the same ``rapins_grav.estimation.problem.FusionProblem`` as the GTSAM smoother and returns the
same ``FusionSolution``. The horizontal-only baselines (TERCOM, ICCP, PMF) estimate the horizontal position error
(x[i_north], x[i_east], m, error = INS - true) and treat every other state through the problem's *reference*: the
prior mean propagated without noise (``propagate_mean``); in their solutions the other states' mean is 0 and their
variance NaN (not estimated).

Measurement model used by all of them (the problem's own, with the non-horizontal states at the reference):

    z_j = map(true_position(ins_j, e_j)) + c_j[iN] e_N + c_j[iE] e_E + c_j[other] . x_ref[other](k_j) + v_j

for a hypothesised horizontal error e_j = (e_N, e_E). ``residuals`` evaluates z_j minus everything but v_j for many
hypotheses at once, with one vectorized map call.
"""

from __future__ import annotations

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, FusionSolution, propagate_mean, sample_map_safe, true_position


def positive(name: str, value, *, allow_none: bool = False) -> float | None:
    """A finite number > 0 (or None when allowed), else InputError naming the key."""
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a positive number, got {value!r}.", key=name) from None
    if not (np.isfinite(v) and v > 0):
        raise InputError(f"{name} must be a positive number, got {value!r}.", key=name)
    return v


def need_measurements(p: FusionProblem, who: str) -> None:
    if p.n_meas < 1:
        raise InputError(f"{who} needs gravity measurements; the problem has none.", key="meas_value_mgal")


def reference(p: FusionProblem) -> np.ndarray:
    """Noise-free propagation of the prior mean, (K, n): the INS error the baselines assume for the states they do
    not estimate, and the reference horizontal error (a known deterministic drift) their offsets are relative to."""
    return propagate_mean(p, p.prior_mean)


def open_loop_cov(p: FusionProblem) -> np.ndarray:
    """Covariance of the error state with no measurements, P_{k+1} = Phi P Phi^T + Q, (K, n, n)."""
    out = np.empty((p.n_epochs, p.n_states, p.n_states))
    out[0] = p.prior_cov
    for k in range(p.n_epochs - 1):
        P = p.transition[k] @ out[k] @ p.transition[k].T + p.process_cov[k]
        out[k + 1] = 0.5 * (P + P.T)
    return out


def other_linear(p: FusionProblem, x_ref: np.ndarray) -> np.ndarray:
    """c_j[other] . x_ref[other](k_j), mGal, (M,): the linear part of the non-horizontal states at the reference."""
    c = p.meas_linear.copy()
    c[:, [p.i_north, p.i_east]] = 0.0
    return np.einsum("mi,mi->m", c, x_ref[p.meas_epoch])


def residuals(p: FusionProblem, sel: np.ndarray, err_n: np.ndarray, err_e: np.ndarray, lin_other: np.ndarray,
              *, with_gradient: bool = False):
    """d_j = z_j - h_j(e) for measurements ``sel`` and hypothesised horizontal errors (err_n, err_e) in m, arrays
    broadcastable to (..., len(sel)). Returns (d, inside) or (d, d_dnorth, d_deast, inside) with the map gradient
    (mGal/m per metre north/east at the sample point). NaN where the sample point is outside the map."""
    lat_i = p.meas_lat_ins_rad[sel]
    lon_i = p.meas_lon_ins_rad[sel]
    err_n, err_e = np.broadcast_arrays(np.asarray(err_n, float), np.asarray(err_e, float))
    lat, lon = true_position(lat_i, lon_i, err_n, err_e)
    v, dn, de, inside = sample_map_safe(p.map_sample, lat, lon)
    c = p.meas_linear[sel]
    d = p.meas_value_mgal[sel] - v - c[..., p.i_north] * err_n - c[..., p.i_east] * err_e - lin_other[sel]
    if with_gradient:
        return d, dn, de, inside
    return d, inside


def windows(p: FusionProblem, window_s: float, step_s: float, min_meas: int = 3):
    """Sliding windows over the measurement times: [t0, t0 + window_s) with t0 = t_first + i * step_s, the last
    window ending at the last measurement. Returns a list of (index array, centre time s); windows with fewer than
    ``min_meas`` measurements are skipped."""
    t = p.meas_time_s
    t_first, t_last = float(t[0]), float(t[-1])
    span = t_last - t_first
    if span <= window_s:
        starts = np.array([t_first])
    else:
        n_w = int(np.ceil((span - window_s) / step_s)) + 1
        starts = t_first + np.arange(n_w) * step_s
        starts[-1] = min(starts[-1], t_last - window_s)
        starts = np.unique(starts)
    out = []
    for t0 in starts:
        lo = int(np.searchsorted(t, t0, side="left"))
        hi = int(np.searchsorted(t, t0 + window_s, side="left"))
        if t0 + window_s >= t_last:
            hi = t.size
        if hi - lo >= min_meas:
            sel = np.arange(lo, hi)
            out.append((sel, float(0.5 * (t[lo] + t[hi - 1]))))
    return out


def interp_windows(p: FusionProblem, t_centre: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Per-epoch values from per-window values at the window centre times: linear interpolation between centres,
    held constant before the first and after the last. values (W, ...) -> (K, ...)."""
    t_centre = np.asarray(t_centre, float)
    values = np.asarray(values, float)
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((p.n_epochs, flat.shape[1]))
    for i in range(flat.shape[1]):
        out[:, i] = np.interp(p.epoch_time_s, t_centre, flat[:, i])
    return out.reshape((p.n_epochs,) + values.shape[1:])


def horizontal_solution(p: FusionProblem, x_ref: np.ndarray, err_h: np.ndarray, pos_cov: np.ndarray,
                        iterations: int, converged: bool, message: str, timing_s: float) -> FusionSolution:
    """FusionSolution for a horizontal-only estimator: mean[:, iN/iE] = err_h, other states 0; var of the other
    states NaN (not estimated). err_h (K, 2) m, pos_cov (K, 2, 2) m^2."""
    K, n = p.n_epochs, p.n_states
    mean = np.zeros((K, n))
    mean[:, p.i_north] = err_h[:, 0]
    mean[:, p.i_east] = err_h[:, 1]
    var = np.full((K, n), np.nan)
    var[:, p.i_north] = pos_cov[:, 0, 0]
    var[:, p.i_east] = pos_cov[:, 1, 1]
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=mean, pos_cov=np.asarray(pos_cov, float),
                          var=var, iterations=int(iterations), converged=bool(converged), message=message,
                          timing_s=float(timing_s))


def cap_cov_from_information(info: np.ndarray, max_var: float) -> np.ndarray:
    """Covariance (2, 2) from a 2x2 information matrix, each principal variance capped at ``max_var`` (so a flat
    map, zero information, reports the cap rather than infinity)."""
    lam, vec = np.linalg.eigh(0.5 * (info + info.T))
    var = 1.0 / np.maximum(lam, 1.0 / max_var)
    return (vec * var) @ vec.T
