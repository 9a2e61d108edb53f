"""The online solution: GTSAM's IncrementalFixedLagSmoother on a FusionProblem, one update per fusion epoch.

What each update adds (all linear factors, `LinearContainerFactor` s in absolute form at a zero linearization
point, so ISAM2 never relinearizes on its own):
  * the epoch's process factor [Phi_k, -I] (whitened by Q_k);
  * its gravity rows, linearized here in numpy at the prediction, with the robust kernel applied as an IRLS weight
    on the predicted whitened residual;
  * (spatial model) the map-error nodes the track reaches now, each with its Vecchia factor on the nodes present.

Relinearization is ours. Every `relinearize_every` epochs the gravity rows of the last `relinearize_window` epochs
are evaluated at the current estimate in one vectorized map call; a row whose value or position gradient there
differs from its linearization by more than the tolerances is replaced by the row linearized there
(`factorsToRemove`). A fixed-lag smoother that never
relinearizes is a Kalman filter (on the 24 h survey: 427 m RMS against 404 m with relinearization); relinearizing
only where the map's curvature makes the old row wrong keeps the lag's benefit at a cost paid only there. ISAM2's
own rule (a normalized state change) relinearizes ~25 variables and re-eliminates the whole window every update
(1.3-3.6 ms per update against 0.2 ms without, measured).

Map-error nodes (spatial model): a node's timestamp is refreshed each time a measurement touches it, so a node stays
while the track is near it and is marginalized with the epochs once untouched for the lag. Its marginal (mean,
sigma) is kept; when the track comes back, the node re-enters as a new variable with that marginal as its prior, so
a revisit after the lag sees what the earlier pass learned (its correlation with the rest of the graph at the time
it left is not kept: an approximation, docs/fusion.md). Timestamps are quantized to `block_s`, so the window's
oldest epochs are marginalized together once per block instead of one per update: marginalizing an epoch that
shares cliques with nodes makes GTSAM re-eliminate those cliques (measured 2.5-14 ms per update one epoch at a
time, 0.4-0.8 ms in 30 min blocks).

The returned mean, pos_cov and var at epoch k are the *filtered* values: the estimate when k was the newest key.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import gtsam
import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.graph import Normalized, linear_factors
from rapins_grav.estimation.problem import (
    FusionProblem,
    FusionSolution,
    predict_measurements,
    predict_spatial,
    robust_weight,
    true_position,
)


class _NodeState:
    """The map-error nodes in the online smoother: current keys, estimates, carried marginals (normalized units)."""

    def __init__(self, nz: Normalized, first_key: int):
        self.nz = nz
        self.f = nz.p.map_field
        self.key = -np.ones(self.f.n_nodes, dtype=np.int64)   # current GTSAM key, -1: not in the smoother
        self.entered = np.zeros(self.f.n_nodes, dtype=bool)
        self.value = np.zeros(self.f.n_nodes)                 # last estimate
        self.sd = np.ones(self.f.n_nodes)                     # marginal sigma when it left (or the prior's)
        self.stamp = np.full(self.f.n_nodes, -np.inf)         # last timestamp given to its key
        self.next_key = first_key
        self.reentries = 0
        self.order = np.argsort(self.f.first_index, kind="stable")
        self.n_entered = 0                                     # nodes of self.order entered so far

    def _new_key(self, i: int, theta, stamps: dict, t_now: float) -> int:
        key = self.next_key
        self.next_key += 1
        self.key[i] = key
        self.entered[i] = True
        theta.insert(key, np.array([self.value[i]]))
        stamps[key] = t_now
        self.stamp[i] = t_now
        return key

    def enter_new(self, j_last: int, graph, theta, stamps: dict, t_now: float):
        """Nodes the corridor reaches by measurement j_last enter with their Vecchia factor on the nodes present
        (recomputed on the present parents when some have left)."""
        f, s = self.f, self.nz.s_node
        while self.n_entered < self.order.size and f.first_index[self.order[self.n_entered]] <= j_last:
            i = int(self.order[self.n_entered])
            self.n_entered += 1
            mask = f.parents[i] >= 0
            par, coef, sd = f.parents[i][mask], f.coef[i][mask], f.cond_sd_mgal[i]
            if par.size and not np.all(self.key[par] >= 0):
                par = par[self.key[par] >= 0]
                coef, sd = _conditional(f, i, par)
            self.value[i] = float(coef @ self.value[par]) if par.size else 0.0
            self.sd[i] = sd / s
            keys = [self._new_key(i, theta, stamps, t_now)] + [int(self.key[q]) for q in par]
            w = s / sd
            blocks = [np.array([[w]])] + [np.array([[-c * w]]) for c in coef]
            dims = {kk: 1 for kk in keys}
            graph.add(_lcf(linear_factors([(keys, blocks, np.zeros(1))], _zeros(dims)).at(0), dims))

    def ensure(self, ids: np.ndarray, graph, theta, stamps: dict, t_now: float):
        """Nodes `ids` that left the smoother re-enter with their carried marginal as prior."""
        for i in np.unique(ids):
            i = int(i)
            if self.key[i] >= 0 or not self.entered[i]:
                continue
            key = self._new_key(i, theta, stamps, t_now)
            self.reentries += 1
            graph.add(_lcf(gtsam.JacobianFactor(key, np.array([[1.0 / self.sd[i]]]),
                                                np.array([self.value[i] / self.sd[i]]),
                                                gtsam.noiseModel.Unit.Create(1)), {key: 1}))

    def touch(self, ids: np.ndarray, stamps: dict, t_now: float):
        for i in np.unique(ids):
            if self.stamp[i] < t_now:
                stamps[int(self.key[i])] = t_now
                self.stamp[i] = t_now

    def leaving(self, smoother, t_now: float, lag_s: float):
        """Before an update at time t_now: keep the marginal of the nodes it will marginalize."""
        for i in np.flatnonzero((self.key >= 0) & (self.stamp < t_now - lag_s)):
            key = int(self.key[i])
            self.value[i] = float(smoother.calculateEstimateVector(key)[0])
            self.sd[i] = float(np.sqrt(smoother.marginalCovariance(key)[0, 0]))
            self.key[i] = -1

    def read(self, smoother):
        for i in np.flatnonzero(self.key >= 0):
            self.value[i] = float(smoother.calculateEstimateVector(int(self.key[i]))[0])


def _conditional(f, i: int, par: np.ndarray):
    """Vecchia conditional of node i given the subset `par` of earlier nodes: (coef, sigma in mGal)."""
    ne, cov = f.node_ne_m, f.prior_cov
    c0 = float(cov(0.0))
    d_pp = np.hypot(*(ne[par][:, None, :] - ne[par][None, :, :]).transpose(2, 0, 1))
    c_pk = cov(np.hypot(*(ne[par] - ne[i]).T))
    b = np.linalg.solve(cov(d_pp) + 1e-10 * c0 * np.eye(par.size), c_pk)
    return b, math.sqrt(max(c0 - float(c_pk @ b), 1e-12 * c0))


class _Rows:
    """Gravity rows evaluated at given states, vectorized: whitened residual r, normalized rows a (epoch state) and
    an (stencil nodes `ids`), the predicted value h, validity."""

    def __init__(self, nz: Normalized, js: np.ndarray, y_rows: np.ndarray, nodes: _NodeState | None):
        p = nz.p
        self.js = js
        x = y_rows * nz.s
        sub = _Subset(p, js)
        if nodes is None:
            h, jac, inside = predict_measurements(sub, x)
            self.ids = self.an = None
            self.node_val = None
        else:
            h, jac, ids, jn, inside = predict_spatial(sub, x, nodes.value * nz.s_node)
            inside = inside & np.all(nodes.key[ids] >= 0, axis=1)
            self.ids, self.node_val = ids, nodes.value[ids]
            self.an = jn * nz.s_node / p.meas_sigma_mgal[js][:, None]
        sig = p.meas_sigma_mgal[js]
        self.h = h
        self.r = (h - p.meas_value_mgal[js]) / sig
        self.a = jac * nz.s[None, :] / sig[:, None]
        self.inside = inside
        self.y = y_rows

    def factors(self, nz: Normalized, ks: np.ndarray, nodes: _NodeState | None) -> list:
        """IRLS-weighted rows in absolute form sqrt(w) (A u - r) as LinearContainerFactors, for the inside rows."""
        p = nz.p
        rr = np.where(self.inside, self.r, 0.0)
        sw = np.sqrt(robust_weight(rr, p.robust, p.robust_k)) * self.inside
        bw = sw * (np.einsum("mi,mi->m", self.a, self.y) - rr)
        out = []
        n = p.n_states
        for m in np.flatnonzero(self.inside):
            k = int(ks[m])
            if nodes is None:
                f = gtsam.JacobianFactor(k, (self.a[m] * sw[m])[None, :], bw[m:m + 1],
                                         gtsam.noiseModel.Unit.Create(1))
                out.append(_lcf(f, {k: n}))
                continue
            an = self.an[m] * sw[m]
            keys = [k] + [int(nodes.key[i]) for i in self.ids[m]]
            blocks = [(self.a[m] * sw[m])[None, :]] + [np.array([[v]]) for v in an]
            dims = {kk: (n if kk == k else 1) for kk in keys}
            b = bw[m:m + 1] + an @ self.node_val[m]
            out.append(_lcf(linear_factors([(keys, blocks, b)], _zeros(dims)).at(0), dims))
        return out


class _Subset:
    """Measurements `js` of a problem with the fields `predict_*` read (no validation, no copy of the model)."""

    def __init__(self, p: FusionProblem, js: np.ndarray):
        self.meas_lat_ins_rad = p.meas_lat_ins_rad[js]
        self.meas_lon_ins_rad = p.meas_lon_ins_rad[js]
        self.meas_linear = p.meas_linear[js]
        self.map_sample, self.map_field, self.i_north, self.i_east = p.map_sample, p.map_field, p.i_north, p.i_east


def smooth_fixed_lag(problem: FusionProblem, *, lag_s: float, progress: Callable | None = None,
                     relinearize_tol: float = 0.05, relinearize_grad_tol: float = 0.02, relinearize_every: int = 4,
                     relinearize_window: int = 12, block_s: float | None = None,
                     factorization: str = "QR") -> FusionSolution:
    """Online solution of `problem` with `gtsam.IncrementalFixedLagSmoother` (see the module docstring).

    lag_s: smoother lag, s (keys older than newest - lag are marginalized). A row of the last `relinearize_window`
    epochs is relinearized when its value at the current estimate differs from its linearization by more than
    `relinearize_tol` sigma or its position gradient by more than `relinearize_grad_tol` (relative); the check runs
    every `relinearize_every` epochs (0: never). On the 24 h survey (temporal model) these defaults give 407 m RMS
    and NEES 1.16 at 0.9 ms per epoch, against 402 m / 1.14 at 6.9 ms for ISAM2's own relinearization and 427 m /
    1.27 without any (recent rows move most as data arrive; relinearizing the whole window cost 1.6 ms per epoch for
    406 m). block_s: timestamp quantization, s (default lag_s / 2 with map-error nodes, none without);
    factorization: ISAM2's, "QR" (Cholesky fails on the nearly singular process noise of constant states).
    ``update_time_s`` holds each epoch's wall time; ``progress(k, K)`` is called after each epoch.
    """
    if not (np.isfinite(lag_s) and lag_s > 0):
        raise InputError(f"lag_s must be a positive number of seconds, got {lag_s}.", key="lag_s")
    if not (np.isfinite(relinearize_tol) and relinearize_tol > 0):
        raise InputError(f"relinearize_tol must be a positive number, got {relinearize_tol}.", key="relinearize_tol")
    t_start = time.perf_counter()
    p = problem
    nz = Normalized(p)
    K, n = p.n_epochs, p.n_states
    spatial = p.map_field is not None
    block = (0.5 * lag_s if spatial else 0.0) if block_s is None else float(block_s)
    params = gtsam.ISAM2Params()
    params.enableRelinearization = False
    params.findUnusedFactorSlots = True
    params.setFactorization(factorization)
    smoother = gtsam.IncrementalFixedLagSmoother(float(lag_s), params)
    unit = gtsam.noiseModel.Unit.Create(n)
    zero_n = np.zeros(n)
    stamp = (lambda t: math.floor(t / block) * block) if block > 0 else (lambda t: float(t))
    y_out = np.full((K, n), np.nan)
    cov_out = np.full((K, n, n), np.nan)
    upd_t = np.full(K, np.nan)
    messages, skipped = [], 0
    window = _Window()
    nodes = _NodeState(nz, first_key=K) if spatial else None
    y_prev = None
    k = -1
    try:
        for k in range(K):
            t0 = time.perf_counter()
            t_now = stamp(p.epoch_time_s[k])
            graph = gtsam.NonlinearFactorGraph()
            theta = gtsam.Values()
            stamps = {k: t_now}
            if k == 0:
                y_pred = nz.y0.copy()
                graph.add(_lcf(gtsam.JacobianFactor(0, nz.wp, nz.wp @ nz.y0, unit), {0: n}))
            else:
                y_pred = nz.phi[k - 1] @ y_prev
                graph.add(_lcf(gtsam.JacobianFactor(k - 1, -nz.wq[k - 1] @ nz.phi[k - 1], k, nz.wq[k - 1], zero_n,
                                                    unit), {k - 1: n, k: n}))
            theta.insert(k, y_pred)
            js = np.arange(nz.bounds[k], nz.bounds[k + 1])
            if spatial:
                nodes.leaving(smoother, t_now, lag_s)
            rows = None
            if js.size:
                y_rows = np.repeat(y_pred[None, :], js.size, axis=0)
                if spatial:
                    nodes.enter_new(int(js[-1]), graph, theta, stamps, t_now)
                    lat, lon = true_position(p.meas_lat_ins_rad[js], p.meas_lon_ins_rad[js],
                                             y_rows[:, p.i_north] * nz.s[p.i_north],
                                             y_rows[:, p.i_east] * nz.s[p.i_east])
                    nodes.ensure(p.map_field.interpolate(lat, lon)[0].ravel(), graph, theta, stamps, t_now)
                rows = _Rows(nz, js, y_rows, nodes)
                if not np.all(rows.inside):
                    skipped += int(np.sum(~rows.inside))
                    if skipped == int(np.sum(~rows.inside)):
                        j = int(js[np.argmin(rows.inside)])
                        messages.append(f"measurement {j} (epoch {k}, t = {p.meas_time_s[j]:.0f} s) was outside the "
                                        "map at prediction and not used")
                for f in rows.factors(nz, np.full(js.size, k), nodes):
                    graph.add(f)
                if spatial:
                    nodes.touch(rows.ids[rows.inside].ravel(), stamps, t_now)
            smoother.update(graph, theta, stamps)
            if rows is not None:
                window.add(smoother, rows, np.full(js.size, k))
            if relinearize_every and k % relinearize_every == 0:
                window.forget_before(p, stamp, t_now - lag_s)
                window.relinearize(smoother, nz, nodes, relinearize_tol, relinearize_grad_tol, relinearize_window)
            y_prev = np.asarray(smoother.calculateEstimateVector(k))
            if spatial:
                nodes.read(smoother)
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
    from rapins_grav.estimation.batch import _solution, _with_nodes

    sol = _solution(p, nz.s, y_out, cov_out, K, converged, "; ".join(messages), time.perf_counter() - t_start, upd_t)
    if spatial:
        sol = _with_nodes(sol, nodes.value * nz.s_node, nodes.sd * nz.s_node)
    return sol


class _Window:
    """The gravity rows still in the smoother: slot, epoch, measurement, linearization (h, rows, point)."""

    def __init__(self):
        self.n_relin = 0
        self.slot, self.k, self.j = [], [], []
        self.h, self.a, self.an, self.y, self.nv, self.ids = [], [], [], [], [], []

    def add(self, smoother, rows: _Rows, ks: np.ndarray):
        keep = np.flatnonzero(rows.inside)
        if not keep.size:
            return
        slots = list(smoother.getISAM2Result().getNewFactorsIndices())[-keep.size:]
        for slot, m in zip(slots, keep):
            self.slot.append(int(slot))
            self.k.append(int(ks[m]))
            self.j.append(int(rows.js[m]))
            self.h.append(rows.h[m])
            self.a.append(rows.a[m])
            self.y.append(rows.y[m])
            if rows.ids is not None:
                self.an.append(rows.an[m])
                self.nv.append(rows.node_val[m])
                self.ids.append(rows.ids[m])

    def _keep(self, mask):
        for name in ("slot", "k", "j", "h", "a", "y", "an", "nv", "ids"):
            v = getattr(self, name)
            if v:
                setattr(self, name, [x for x, m in zip(v, mask) if m])

    def forget_before(self, p: FusionProblem, stamp, t_oldest: float):
        """Drop the rows whose epoch has been marginalized (they are part of the marginal factor now)."""
        if self.k:
            self._keep([stamp(p.epoch_time_s[k]) >= t_oldest for k in self.k])

    def relinearize(self, smoother, nz: Normalized, nodes, tol: float, grad_tol: float, recent: int) -> bool:
        """Replace the rows of the last `recent` epochs whose linearization at the current estimate is off by more
        than tol sigma in value or by more than grad_tol (relative) in the position gradient."""
        if not self.k:
            return False
        p = nz.p
        ks_all = np.array(self.k)
        cand = np.flatnonzero(ks_all >= ks_all.max() - recent)
        ks = ks_all[cand]
        uk, inv = np.unique(ks, return_inverse=True)
        y_now = np.array([smoother.calculateEstimateVector(int(k)) for k in uk])[inv]
        rows = _Rows(nz, np.array(self.j)[cand], y_now, nodes)
        sig = p.meas_sigma_mgal[rows.js]
        a_old = np.array(self.a)[cand]
        h_lin = np.array(self.h)[cand] + np.einsum("mi,mi->m", a_old, y_now - np.array(self.y)[cand]) * sig
        if nodes is not None:
            dn = nodes.value[np.array(self.ids)[cand]] - np.array(self.nv)[cand]
            h_lin = h_lin + np.sum(np.array(self.an)[cand] * dn, axis=1) * sig
        err = np.abs(rows.h - h_lin) / sig
        ij = [p.i_north, p.i_east]
        gerr = np.hypot(*(rows.a[:, ij] - a_old[:, ij]).T) / np.maximum(np.hypot(*a_old[:, ij].T), 1e-12)
        stale = rows.inside & ((err > tol) | (gerr > grad_tol))
        if not stale.any():
            return False
        idx = np.flatnonzero(stale)
        self.n_relin += idx.size
        sub = _Rows.__new__(_Rows)
        for name in ("h", "r", "a", "inside", "y", "js"):
            setattr(sub, name, getattr(rows, name)[idx])
        for name in ("ids", "an", "node_val"):
            v = getattr(rows, name)
            setattr(sub, name, None if v is None else v[idx])
        graph = gtsam.NonlinearFactorGraph()
        for f in sub.factors(nz, ks[idx], nodes):
            graph.add(f)
        smoother.update(graph, gtsam.Values(), {}, [self.slot[cand[i]] for i in idx])
        drop = np.zeros(len(self.k), dtype=bool)
        drop[cand[idx]] = True
        self._keep(~drop)
        self.add(smoother, sub, ks[idx])
        return True


def _zeros(dims: dict) -> gtsam.Values:
    v = gtsam.Values()
    for key, d in dims.items():
        v.insert(int(key), np.zeros(d))
    return v


def _lcf(factor, dims: dict) -> gtsam.LinearContainerFactor:
    """A linear factor in absolute form as a nonlinear one: linearization point zero for its keys."""
    return gtsam.LinearContainerFactor(factor, _zeros(dims))
