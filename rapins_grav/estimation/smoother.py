"""GTSAM error-state smoothers on the generic FusionProblem: a post-mission batch smoother and an online
fixed-lag smoother.

Both solve the same graph: a prior factor on x_0, one linear process factor [Phi_k, -I] per epoch (whitened by
Q_k), and one robust scalar gravity factor per measurement.

Why the batch smoother runs its own Gauss-Newton loop: with gtsam 4.3.0 from Python, GTSAM's C++ optimizers hand
every Python ``CustomFactor`` callback a *copy* of the whole ``Values`` (see shared/DESIGN.md), so the cost of each
callback grows with the graph. Here each iteration makes ONE vectorized map call for all M measurements, builds a
``GaussianFactorGraph`` of ``JacobianFactor`` s (the prior and process factors are linear, built once in absolute
form; only the gravity rows are rebuilt), applies the robust kernel as IRLS weights on the whitened residuals, and
solves with GTSAM's sparse elimination. The marginal covariances come from the Bayes tree of the final linear system
(``eliminateMultifrontal`` + ``marginalCovariance``, about 0.04 s for 1440 epochs of 13 states).

Inside both solvers the unknowns are normalized, y = x / s with s the prior standard deviation of each state, so
that rad, m, m/s and mGal states have comparable magnitudes in the factorization; results are converted back.

The fixed-lag smoother uses ``gtsam.IncrementalFixedLagSmoother`` with the gravity factors as ``CustomFactor`` s
under ``noiseModel.Robust`` and the process/prior factors as ``LinearContainerFactor`` s; its graph holds only the
lag window, so the Values copies stay small.
"""

from __future__ import annotations

import time
from typing import Callable

import gtsam
import numpy as np

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import (
    FusionProblem,
    FusionSolution,
    jacobian_scales,
    predict_measurements,
    propagate_mean,
    robust_loss,
    robust_weight,
    sample_map_safe,
    state_scale,
    true_position,
    whitening,
)


class _Normalized:
    """The problem in normalized unknowns y = x / s: whitened linear factors and per-epoch measurement slices."""

    def __init__(self, p: FusionProblem):
        self.p = p
        self.s = state_scale(p)
        s = self.s
        n, K = p.n_states, p.n_epochs
        self.phi = p.transition * s[None, None, :] / s[None, :, None]        # S^-1 Phi S
        q = p.process_cov / (s[None, :, None] * s[None, None, :])
        self.wq = whitening(q) if K > 1 else np.zeros((0, n, n))              # W^T W = Q^-1
        self.wp = whitening(p.prior_cov / np.outer(s, s))
        self.y0 = p.prior_mean / s
        self.bounds = np.searchsorted(p.meas_epoch, np.arange(K + 1))        # measurements of epoch k: b[k]:b[k+1]
        self.ordering = gtsam.Ordering()
        for k in range(K):
            self.ordering.push_back(k)

    def base_graph(self) -> gtsam.GaussianFactorGraph:
        """Prior and process factors in absolute form (they are linear: built once)."""
        n = self.p.n_states
        unit = gtsam.noiseModel.Unit.Create(n)
        g = gtsam.GaussianFactorGraph()
        g.add(gtsam.JacobianFactor(0, self.wp, self.wp @ self.y0, unit))
        a1 = -np.einsum("kij,kjl->kil", self.wq, self.phi)
        zero = np.zeros(n)
        for k in range(self.p.n_epochs - 1):
            g.add(gtsam.JacobianFactor(k, a1[k], k + 1, self.wq[k], zero, unit))
        return g

    def linear_cost(self, y: np.ndarray) -> float:
        """0.5 * squared whitened residuals of prior and process factors."""
        r0 = self.wp @ (y[0] - self.y0)
        c = 0.5 * float(r0 @ r0)
        if len(y) > 1:
            d = y[1:] - np.einsum("kij,kj->ki", self.phi, y[:-1])
            r = np.einsum("kij,kj->ki", self.wq, d)
            c += 0.5 * float(np.sum(r * r))
        return c


def _gravity_eval(nz: _Normalized, y: np.ndarray):
    """Whitened residuals r = (h - z)/sigma, normalized Jacobian rows J*s/sigma, inside mask (one map call)."""
    p = nz.p
    x_meas = y[p.meas_epoch] * nz.s
    h, jac, inside = predict_measurements(p, x_meas)
    r = (h - p.meas_value_mgal) / p.meas_sigma_mgal
    a = jac * nz.s[None, :] / p.meas_sigma_mgal[:, None]
    return r, a, inside


def _robust_cost(p: FusionProblem, r: np.ndarray, inside: np.ndarray) -> float:
    return float(np.sum(robust_loss(r[inside], p.robust, p.robust_k)))


def _gravity_factors(nz: _Normalized, y, r, a, inside, graph: gtsam.GaussianFactorGraph):
    """Add the gravity rows linearized at y, IRLS-weighted, one JacobianFactor per epoch, absolute form:
    sqrt(w) (r + A (y' - y)) -> A' = sqrt(w) A, b' = sqrt(w) (A y - r)."""
    p = nz.p
    sw = np.sqrt(robust_weight(np.where(inside, r, 0.0), p.robust, p.robust_k)) * inside
    aw = a * sw[:, None]
    bw = sw * (np.einsum("mi,mi->m", a, y[p.meas_epoch]) - np.where(inside, r, 0.0))
    b = nz.bounds
    for k in np.flatnonzero(np.diff(b)):
        lo, hi = b[k], b[k + 1]
        graph.add(gtsam.JacobianFactor(int(k), aw[lo:hi], bw[lo:hi], gtsam.noiseModel.Unit.Create(int(hi - lo))))


def _outside_note(p: FusionProblem, inside: np.ndarray) -> str:
    if np.all(inside):
        return ""
    j = int(np.argmin(inside))
    return (f"{int(np.sum(~inside))} gravity measurement(s) fell outside the map and were not used (first at epoch "
            f"{int(p.meas_epoch[j])}, t = {p.meas_time_s[j]:.0f} s)")


def _initial_trajectory(p: FusionProblem, init: str, initial_offset, basin_kwargs) -> tuple[np.ndarray, str]:
    """Starting error trajectory (K, n): the prior mean propagated, plus a horizontal offset at epoch 0 propagated
    through the transition (an offset is an initial-position error, it moves with the error dynamics)."""
    note = ""
    if initial_offset is None and init == "basin":
        from rapins_grav.estimation.ambiguity import basin_search

        kw = dict(basin_kwargs or {})
        pn = float(np.sqrt(0.5 * (p.prior_cov[p.i_north, p.i_north] + p.prior_cov[p.i_east, p.i_east])))
        kw.setdefault("prior_sigma_m", pn)
        kw.setdefault("search_sigma_m", kw["prior_sigma_m"])
        kw.setdefault("window_s", 1800.0)
        kw.setdefault("grid_step_m", kw["search_sigma_m"] / 20.0)
        res = basin_search(p, **kw)
        initial_offset = (res.offset_north_m, res.offset_east_m)
        if res.ambiguous:
            note = (f"basin search was ambiguous (figure of merit {res.figure_of_merit:.2f}); started from its best "
                    f"offset ({res.offset_north_m:.0f} m N, {res.offset_east_m:.0f} m E) anyway")
    elif init not in ("prior", "basin"):
        raise InputError(f"init must be 'prior' or 'basin', got {init!r}.", key="init")
    x0 = p.prior_mean.copy()
    if initial_offset is not None:
        off = np.asarray(initial_offset, dtype=float)
        if off.shape != (2,) or not np.all(np.isfinite(off)):
            raise InputError("initial_offset must be two finite numbers (north_m, east_m).", key="initial_offset")
        x0[p.i_north] += off[0]
        x0[p.i_east] += off[1]
    return propagate_mean(p, x0), note


def smooth_batch(problem: FusionProblem, *, max_iterations: int = 20, tol: float = 1e-4, init: str = "prior",
                 initial_offset=None, basin_kwargs: dict | None = None,
                 progress: Callable | None = None, cost_rtol: float | None = None) -> FusionSolution:
    """Post-mission MAP smoother over the whole mission: robust Gauss-Newton (IRLS) with GTSAM sparse elimination.

    init: "prior" starts from the propagated prior mean; "basin" first runs ``ambiguity.basin_search`` (with
    ``basin_kwargs``; defaults: prior and search sigma from prior_cov, 1800 s window, step = sigma/20) and starts
    from its best offset. ``initial_offset=(north_m, east_m)`` adds a given offset at epoch 0 instead.
    Convergence: the largest step of any normalized state (state / prior sigma) is below ``tol``. A step that
    raises the robust cost is halved (up to 6 times). ``progress(iteration, cost)`` is called after each iteration.
    ``cost_rtol``: also converged when an iteration lowers the cost by less than this fraction (IRLS with Huber
    weights converges linearly: on the 72 h transit the cost is flat to 1e-9 after 15 iterations while the largest
    normalized step, in units of a 10 m prior sigma, still exceeds 1e-4 until iteration 30).
    A solver that fails returns its current estimate with ``converged=False`` and a message.
    """
    t_start = time.perf_counter()
    p = problem
    nz = _Normalized(p)
    K, n = p.n_epochs, p.n_states
    x_init, note = _initial_trajectory(p, init, initial_offset, basin_kwargs)
    y = x_init / nz.s
    base = nz.base_graph()
    r, a, inside = _gravity_eval(nz, y)
    cost = nz.linear_cost(y) + _robust_cost(p, r, inside)
    converged = False
    it = 0
    messages = [note] if note else []
    try:
        for it in range(1, max_iterations + 1):
            g = gtsam.GaussianFactorGraph()
            g.push_back(base)
            _gravity_factors(nz, y, r, a, inside, g)
            y_gn = g.optimize(nz.ordering, gtsam.EliminateQR).vector().reshape(K, n)
            step = y_gn - y
            alpha = 1.0
            for _ in range(7):
                y_c = y + alpha * step
                r_c, a_c, in_c = _gravity_eval(nz, y_c)
                cost_c = nz.linear_cost(y_c) + _robust_cost(p, r_c, in_c)
                if np.sum(~in_c) <= np.sum(~inside) and cost_c <= cost * (1 + 1e-12) + 1e-12:
                    break
                alpha *= 0.5
            else:
                # No decrease along the Gauss-Newton direction: at the minimum to numerical precision if the step is
                # tiny, else a genuine failure.
                converged = bool(np.max(np.abs(step)) < 10 * tol)
                if not converged:
                    messages.append(f"Gauss-Newton step did not reduce the cost at iteration {it}")
                break
            dmax = float(np.max(np.abs(y_c - y)))
            small_gain = cost_rtol is not None and (cost - cost_c) <= cost_rtol * abs(cost)
            y, r, a, inside, cost = y_c, r_c, a_c, in_c, cost_c
            if progress is not None:
                progress(it, cost)
            if dmax < tol or small_gain:
                converged = True
                break
        else:
            messages.append(f"not converged after {max_iterations} iterations")
        # Marginals of the final (IRLS-weighted) linear system.
        g = gtsam.GaussianFactorGraph()
        g.push_back(base)
        _gravity_factors(nz, y, r, a, inside, g)
        bt = g.eliminateMultifrontal(nz.ordering, gtsam.EliminateQR)
        cov_y = np.array([bt.marginalCovariance(k) for k in range(K)])
    except RuntimeError as exc:  # GTSAM indeterminant system etc.
        messages.append(f"GTSAM failed at iteration {it}: {exc}")
        cov_y = np.full((K, n, n), np.nan)
    out_note = _outside_note(p, inside)
    if out_note:
        messages.append(out_note)
    return _solution(p, nz.s, y, cov_y, it, converged, "; ".join(messages), time.perf_counter() - t_start)


def _solution(p, s, y, cov_y, iterations, converged, message, timing, update_time=None) -> FusionSolution:
    mean = y * s
    var = np.einsum("kii->ki", cov_y) * s**2
    ij = [p.i_north, p.i_east]
    pos_cov = cov_y[:, ij][:, :, ij] * np.outer(s[ij], s[ij])
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=mean, pos_cov=pos_cov, var=var,
                          iterations=int(iterations), converged=bool(converged), message=message,
                          timing_s=float(timing), update_time_s=update_time)


# ----------------------------------------------------------------------------------------------------------------
# Fixed-lag (online) smoother


def _gravity_custom_factor(p: FusionProblem, s: np.ndarray, j: int, counters: dict) -> gtsam.CustomFactor:
    """Scalar gravity factor on the epoch key of measurement j, error = h(x) - z in mGal, robust noise."""
    k = int(p.meas_epoch[j])
    lat_i = float(p.meas_lat_ins_rad[j])
    lon_i = float(p.meas_lon_ins_rad[j])
    r_m, r_n = radii(lat_i)
    r_m, r_n, cos_i = float(r_m), float(r_n), float(np.cos(lat_i))
    c_s = p.meas_linear[j] * s                       # linear part per normalized unit
    z = float(p.meas_value_mgal[j])
    i_n, i_e = p.i_north, p.i_east
    s_n, s_e = float(s[i_n]), float(s[i_e])
    sampler = p.map_sample
    base = gtsam.noiseModel.Isotropic.Sigma(1, float(p.meas_sigma_mgal[j]))
    if p.robust == "huber":
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(p.robust_k), base)
    elif p.robust == "cauchy":
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(p.robust_k), base)
    else:
        noise = base

    def error(this, values, jacobians):
        yk = values.atVector(k)
        lat = lat_i - yk[i_n] * s_n / r_m
        lon = lon_i - yk[i_e] * s_e / (r_n * cos_i)
        try:
            v, dn, de = sampler(np.array([lat]), np.array([lon]))
            v, dn, de = float(np.ravel(v)[0]), float(np.ravel(dn)[0]), float(np.ravel(de)[0])
            ok = np.isfinite(v) and np.isfinite(dn) and np.isfinite(de)
        except InputError:
            ok = False
        if not ok:  # outside the map: the factor goes inactive (zero residual, zero Jacobian)
            counters["outside_calls"] += 1
            counters.setdefault("first_outside_epoch", k)
            if jacobians is not None:
                jacobians[0] = np.zeros((1, len(c_s)))
            return np.zeros(1)
        sn, se = jacobian_scales(lat_i, lat)
        if jacobians is not None:
            row = c_s.copy()
            row[i_n] -= dn * sn * s_n
            row[i_e] -= de * se * s_e
            jacobians[0] = row[None, :]
        return np.array([v + float(c_s @ yk) - z])

    return gtsam.CustomFactor(noise, [k], error)


def smooth_fixed_lag(problem: FusionProblem, *, lag_s: float, progress: Callable | None = None,
                     relinearize_threshold: float = 0.05, extra_updates: int = 0) -> FusionSolution:
    """Online solution with ``gtsam.IncrementalFixedLagSmoother``: one update per epoch with the new process factor
    (``LinearContainerFactor``), the epoch's gravity factors (``CustomFactor`` with robust noise) and the predicted
    new state. Returned mean/pos_cov/var at epoch k are the *filtered* values: the estimate when k was the newest
    key (``calculateEstimate`` and the smoother's marginal covariance of the newest key).

    lag_s: smoother lag, s (keys older than newest - lag are marginalized). relinearize_threshold: in normalized
    units (state / prior sigma). extra_updates: additional empty updates (Gauss-Newton iterations) per epoch.
    ``update_time_s`` of the solution holds the wall time of each epoch's work; ``progress(k, K)`` after each epoch.
    """
    if not (np.isfinite(lag_s) and lag_s > 0):
        raise InputError(f"lag_s must be a positive number of seconds, got {lag_s}.", key="lag_s")
    t_start = time.perf_counter()
    p = problem
    nz = _Normalized(p)
    K, n = p.n_epochs, p.n_states
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(relinearize_threshold)
    params.relinearizeSkip = 1
    params.setFactorization("QR")     # the chained position/velocity links are too stiff for Cholesky's pivots
    smoother = gtsam.IncrementalFixedLagSmoother(float(lag_s), params)
    unit = gtsam.noiseModel.Unit.Create(n)
    zero_n = np.zeros(n)
    counters = {"outside_calls": 0}
    y_out = np.full((K, n), np.nan)
    cov_out = np.full((K, n, n), np.nan)
    upd_t = np.full(K, np.nan)
    messages = []
    skipped = 0
    y_prev = None
    k = -1
    try:
        for k in range(K):
            t0 = time.perf_counter()
            graph = gtsam.NonlinearFactorGraph()
            lin = gtsam.Values()
            if k == 0:
                y_pred = nz.y0.copy()
                lin.insert(0, zero_n)
                graph.add(gtsam.LinearContainerFactor(
                    gtsam.JacobianFactor(0, nz.wp, nz.wp @ nz.y0, unit), lin))
            else:
                y_pred = nz.phi[k - 1] @ y_prev
                lin.insert(k - 1, zero_n)
                lin.insert(k, zero_n)
                graph.add(gtsam.LinearContainerFactor(
                    gtsam.JacobianFactor(k - 1, -nz.wq[k - 1] @ nz.phi[k - 1], k, nz.wq[k - 1], zero_n, unit), lin))
            lo, hi = nz.bounds[k], nz.bounds[k + 1]
            if hi > lo:
                # Drop measurements whose predicted point is already outside the map (one vectorized check).
                inside = _inside_at(p, lo, hi, y_pred * nz.s)
                for j in range(lo, hi):
                    if inside[j - lo]:
                        graph.add(_gravity_custom_factor(p, nz.s, j, counters))
                    else:
                        skipped += 1
                        if skipped == 1:
                            messages.append(f"measurement {j} (epoch {k}, t = {p.meas_time_s[j]:.0f} s) was "
                                            f"outside the map at prediction and not used")
            theta = gtsam.Values()
            theta.insert(k, y_pred)
            smoother.update(graph, theta, {k: float(p.epoch_time_s[k])})
            for _ in range(extra_updates):
                smoother.update()
            est = smoother.calculateEstimate()
            y_prev = est.atVector(k)
            y_out[k] = y_prev
            cov_out[k] = smoother.marginalCovariance(k)
            upd_t[k] = time.perf_counter() - t0
            if progress is not None:
                progress(k, K)
        converged = True
    except RuntimeError as exc:
        messages.append(f"fixed-lag smoother failed at epoch {k} (t = {p.epoch_time_s[k]:.0f} s): {exc}")
        converged = False
    if skipped > 1:
        messages.append(f"{skipped} measurements in all were outside the map at prediction")
    if counters["outside_calls"]:
        messages.append(f"a gravity factor was evaluated outside the map {counters['outside_calls']} time(s) and "
                        f"went inactive (first at epoch {counters['first_outside_epoch']})")
    return _solution(p, nz.s, y_out, cov_out, K, converged, "; ".join(messages), time.perf_counter() - t_start,
                     upd_t)


def _inside_at(p: FusionProblem, lo: int, hi: int, x: np.ndarray) -> np.ndarray:
    """Whether measurements lo:hi sample inside the map for error state x (one vectorized call)."""
    lat, lon = true_position(p.meas_lat_ins_rad[lo:hi], p.meas_lon_ins_rad[lo:hi], x[p.i_north], x[p.i_east])
    return sample_map_safe(p.map_sample, lat, lon)[3]
