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
    """An option that must be a finite number > 0.

    Parameters
    ----------
    name : str
        The option's name (the key an error names).
    value : float or None
        Its value.
    allow_none : bool
        Whether None is accepted (and returned).

    Returns
    -------
    float or None

    Raises
    ------
    InputError
        Otherwise.
    """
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
    """Refuse a problem without gravity measurements.

    Parameters
    ----------
    p : FusionProblem
        The problem.
    who : str
        The estimator, named in the error.

    Raises
    ------
    InputError
        When the problem has no measurement.
    """
    if p.n_meas < 1:
        raise InputError(f"{who} needs gravity measurements; the problem has none.", key="meas_value_mgal")


def reference(p: FusionProblem) -> np.ndarray:
    """The noise-free propagation of the prior mean.

    The INS error the baselines assume for the states they do not estimate, and the reference horizontal error (a known
    deterministic drift) their offsets are relative to.

    Parameters
    ----------
    p : FusionProblem
        The problem (its prior mean and transitions).

    Returns
    -------
    numpy.ndarray
        (K, n) error states, in the problem's units (m for the horizontal position).
    """
    return propagate_mean(p, p.prior_mean)


def open_loop_cov(p: FusionProblem) -> np.ndarray:
    """The covariance of the error state with no measurements, P_{k+1} = Phi P Phi^T + Q.

    Parameters
    ----------
    p : FusionProblem
        The problem (its prior covariance, transitions and process noise).

    Returns
    -------
    numpy.ndarray
        (K, n, n), in the problem's units (m^2 for the horizontal position).
    """
    out = np.empty((p.n_epochs, p.n_states, p.n_states))
    out[0] = p.prior_cov
    for k in range(p.n_epochs - 1):
        P = p.transition[k] @ out[k] @ p.transition[k].T + p.process_cov[k]
        out[k + 1] = 0.5 * (P + P.T)
    return out


def other_linear(p: FusionProblem, x_ref: np.ndarray) -> np.ndarray:
    """The linear part of the non-horizontal states at the reference, c_j[other] . x_ref[other](k_j).

    Parameters
    ----------
    p : FusionProblem
        The problem.
    x_ref : numpy.ndarray
        (K, n) the reference error states (`reference`).

    Returns
    -------
    numpy.ndarray
        (M,) mGal, one value per measurement.
    """
    c = p.meas_linear.copy()
    c[:, [p.i_north, p.i_east]] = 0.0
    return np.einsum("mi,mi->m", c, x_ref[p.meas_epoch])


def residuals(p: FusionProblem, sel: np.ndarray, err_n: np.ndarray, err_e: np.ndarray, lin_other: np.ndarray,
              *, with_gradient: bool = False):
    """The residuals d_j = z_j - h_j(e) of measurements for hypothesised horizontal errors.

    Parameters
    ----------
    p : FusionProblem
        The problem.
    sel : numpy.ndarray
        The measurement indices.
    err_n, err_e : numpy.ndarray
        The horizontal errors (north, east), m, broadcastable to (..., len(sel)).
    lin_other : numpy.ndarray
        (M,) the other states' linear part, mGal (`other_linear`).
    with_gradient : bool
        Also return the map gradient.

    Returns
    -------
    (d, inside) or (d, d_dnorth, d_deast, inside)
        The residuals, mGal (NaN where the sample point is outside the map), with the map gradient (mGal/m per metre
        north/east at the sample point), and the mask of points on the map.
    """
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
    """Sliding windows over the measurement times.

    [t0, t0 + window_s) with t0 = t_first + i * step_s, the last window ending at the last measurement.

    Parameters
    ----------
    p : FusionProblem
        The problem.
    window_s, step_s : float
        The window length and the spacing of window starts, s.
    min_meas : int
        Windows with fewer measurements are skipped.

    Returns
    -------
    list of (numpy.ndarray, float)
        Each window's measurement indices and its centre time, s.
    """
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
    """Per-epoch values from per-window values at the window centre times.

    Linear interpolation between centres, held constant before the first and after the last.

    Parameters
    ----------
    p : FusionProblem
        The problem (its epoch times).
    t_centre : numpy.ndarray
        (W,) the window centres, s.
    values : numpy.ndarray
        (W, ...) per-window values.

    Returns
    -------
    numpy.ndarray
        (K, ...) per-epoch values.
    """
    t_centre = np.asarray(t_centre, float)
    values = np.asarray(values, float)
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((p.n_epochs, flat.shape[1]))
    for i in range(flat.shape[1]):
        out[:, i] = np.interp(p.epoch_time_s, t_centre, flat[:, i])
    return out.reshape((p.n_epochs,) + values.shape[1:])


def horizontal_solution(p: FusionProblem, x_ref: np.ndarray, err_h: np.ndarray, pos_cov: np.ndarray,
                        iterations: int, converged: bool, message: str, timing_s: float) -> FusionSolution:
    """The FusionSolution of a horizontal-only estimator.

    mean[:, i_north/i_east] = err_h, the other states 0 with variance NaN (not estimated).

    Parameters
    ----------
    p : FusionProblem
        The problem.
    x_ref : numpy.ndarray
        (K, n) the reference error states.
    err_h : numpy.ndarray
        (K, 2) the estimated horizontal error (north, east), m.
    pos_cov : numpy.ndarray
        (K, 2, 2) its covariance, m^2.
    iterations : int
        The estimator's effort (its own count).
    converged : bool
        Whether it converged everywhere.
    message : str
        "" or what went wrong.
    timing_s : float
        The wall time, s.

    Returns
    -------
    FusionSolution
    """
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
    """A horizontal covariance from a 2x2 information matrix, each principal variance capped.

    A flat map (zero information) reports the cap rather than infinity.

    Parameters
    ----------
    info : numpy.ndarray
        (2, 2) information, 1/m^2.
    max_var : float
        The cap, m^2.

    Returns
    -------
    numpy.ndarray
        (2, 2) covariance, m^2.
    """
    lam, vec = np.linalg.eigh(0.5 * (info + info.T))
    var = 1.0 / np.maximum(lam, 1.0 / max_var)
    return (vec * var) @ vec.T
