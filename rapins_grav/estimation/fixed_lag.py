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
relinearizes is a Kalman filter (less accurate on the survey: docs/gtsam.md); relinearizing
only where the map's curvature makes the old row wrong keeps the lag's benefit at a cost paid only there. ISAM2's
own rule (a normalized state change) relinearizes ~25 variables and re-eliminates the whole window every update
(several times the cost of an update without it: docs/gtsam.md).

Map-error nodes (spatial model): a node's timestamp is refreshed each time a measurement touches it, so a node stays
while the track is near it and is marginalized with the epochs once untouched for the lag. Its marginal (mean,
sigma) is kept; when the track comes back, the node re-enters as a new variable with that marginal as its prior, so
a revisit after the lag sees what the earlier pass learned (its correlation with the rest of the graph at the time
it left is not kept: an approximation, docs/fusion.md). Timestamps are quantized to `block_s`, so the window's
oldest epochs are marginalized together once per block instead of one per update: marginalizing an epoch that
shares cliques with nodes makes GTSAM re-eliminate those cliques (a per-epoch cost several times a block's:
docs/gtsam.md).

The returned mean at epoch k is the *filtered* estimate (when k was the newest key). Its covariance is owned by a
covariance-form filter fed the same rows (`estimation.forward`), not by GTSAM's marginal of the newest key: the filter
runs anyway (it gives the consistency monitor its innovations and their variances, and a leaving node the sigma it
carries), it is exact for those rows and keeps every node touched within a day (`NODE_RETIRE_S`: the carried-marginal
approximation only for a node met again after that), and reading the
smoother's marginal as well would compute the same quantity twice. Rows the smoother later relinearizes keep their
first linearization in the filter. `studies.benchmark` replays this smoother's updates in a bare GTSAM loop that
reads the newest key's marginal each epoch: the engine's floor for the same graph.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

import gtsam
import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.fixed_lag_engine import Engine, Zeros, container, new_smoother, one_row
from rapins_grav.estimation.fixed_lag_rows import Rows, Subset, Window
from rapins_grav.estimation.forward import ForwardFilter, conditional
from rapins_grav.estimation.monitor import Monitor, MonitorConfig
from rapins_grav.estimation.graph import Normalized
from rapins_grav.estimation.node_posterior import NodePosterior, extend_by_prior
from rapins_grav.estimation.map_error import model_of
from rapins_grav.estimation.measurement_model import gradient_term_variance
from rapins_grav.estimation.problem import FusionProblem, FusionSolution


NODE_RETIRE_S = 86400.0
"""Default retirement time of a map-error node in the online solution's forward filter, s: one day. Without it the
filter's state holds every node the mission's rows ever touched: a covariance, and a cost per row, that grow with the
mission's length (docs/long_missions.md). With it the state holds the nodes of the last day of track; a mission up to
a day long keeps every node (the same numbers as without retirement), and a node met again more than a day later
re-enters with the marginal it had when it retired, the approximation the smoother itself makes after its lag."""


def _unique(ids: np.ndarray) -> np.ndarray:
    """The sorted distinct values of the node ids `ids` (any shape), as `np.unique` gives them, in a few numpy calls
    (np.unique's own checks cost more than the sort on a stencil's 16-32 ids, three times an epoch)."""
    s = np.sort(ids, axis=None)
    if s.size < 2:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


class _NodeState:
    """The map-error nodes in the online smoother: current keys, estimates, carried marginals (normalized units);
    none without map-error nodes (every method is then a no-op)."""

    def __init__(self, nz: Normalized, first_key: int, zeros: Zeros):
        self.nz = nz
        self.zeros = zeros
        self.f = nz.p.map_field
        n_nodes = nz.p.n_nodes
        self.key = -np.ones(n_nodes, dtype=np.int64)          # current GTSAM key, -1: not in the smoother
        self.entered = np.zeros(n_nodes, dtype=bool)
        self.value = np.zeros(n_nodes)                        # last estimate
        self.mgal = np.zeros(n_nodes)                         # value * s_node (mGal), kept with it for the rows
        self.sd = np.ones(n_nodes)                            # marginal sigma when it left (or the prior's)
        self.stamp = np.full(n_nodes, -np.inf)                # last timestamp given to its key
        self.live: set[int] = set()                           # the nodes with a key (a window's worth, not N)
        self.checked_at = None                                # the last t_now `leaving` looked at
        self.next_key = first_key
        self.reentries = 0

    def _new_key(self, i: int, theta, stamps: dict, t_now: float) -> int:
        key = self.next_key
        self.next_key += 1
        self.key[i] = key
        self.live.add(i)
        self.entered[i] = True
        theta.insert(key, np.array([self.value[i]]))
        stamps[key] = t_now
        self.stamp[i] = t_now
        return key

    def ensure(self, ids: np.ndarray, graph, theta, stamps: dict, t_now: float):
        """Make nodes `ids` live: a node met for the first time enters with its Vecchia factor on the nodes live now
        (recomputed on them when some of its parents are not); a node that left re-enters with its carried
        marginal as prior. New nodes enter in the field's creation order, parents first."""
        f, s = self.f, self.nz.s_node
        ids = _unique(ids)
        ids = ids[self.key[ids] < 0]
        if not ids.size:
            return
        for i in ids[np.argsort(f.first_index[ids], kind="stable")]:
            i = int(i)
            if self.entered[i]:
                key = self._new_key(i, theta, stamps, t_now)
                self.reentries += 1
                graph.add(container(gtsam.JacobianFactor(key, np.array([[1.0 / self.sd[i]]]),
                                                    np.array([self.value[i] / self.sd[i]]),
                                                    gtsam.noiseModel.Unit.Create(1)), {key: 1}, self.zeros))
                continue
            mask = f.parents[i] >= 0
            par, coef, sd = f.parents[i][mask], f.coef[i][mask], f.cond_sd_mgal[i]
            if par.size and not np.all(self.key[par] >= 0):
                par = par[self.key[par] >= 0]
                coef, sd = conditional(f, i, par)
            self.value[i] = float(coef @ self.value[par]) if par.size else 0.0
            self.mgal[i] = self.value[i] * s
            self.sd[i] = sd / s
            keys = [self._new_key(i, theta, stamps, t_now)] + self.key[par].tolist()
            w = s / sd
            dims = {kk: 1 for kk in keys}
            factor = one_row(keys, (1,) * len(keys), np.concatenate([[w], -coef * w]), 0.0)
            graph.add(container(factor, dims, self.zeros))

    def touch(self, ids: np.ndarray, stamps: dict, t_now: float):
        """Renew the timestamp of the nodes `ids` to `t_now` (s) so that the smoother keeps them in its window."""
        ids = _unique(ids)
        old = ids[self.stamp[ids] < t_now]
        for key in self.key[old].tolist():
            stamps[key] = t_now
        self.stamp[old] = t_now

    def leaving(self, smoother, t_now: float, lag_s: float, ff: ForwardFilter):
        """Before an update at time t_now: keep the marginal of the nodes it will marginalize (the mean from the
        smoother, the sigma from the forward filter, which keeps every node). Only the live nodes are looked at
        (in node order, as a scan of all N would give them): the cost per epoch follows the window, not the mission."""
        if not self.live or t_now == self.checked_at:
            return                  # (none leaves until t_now moves on: stamps only grow, and new ones are t_now)
        self.checked_at = t_now
        live = np.array(sorted(self.live), dtype=np.int64)
        for i in live[self.stamp[live] < t_now - lag_s]:
            key = int(self.key[i])
            self.value[i] = float(smoother.estimate(key)[0])
            self.mgal[i] = self.value[i] * self.nz.s_node
            c = ff.col[i]
            if c >= 0:
                var = ff.node_var(c) / self.nz.s_node ** 2
            elif c == -2:   # retired from the filter (untouched for its retirement time): the marginal it kept
                var = ff.kept_var[i] / self.nz.s_node ** 2
            else:
                var = smoother.marginalCovariance(key)[0, 0]
            self.sd[i] = float(np.sqrt(var))
            self.key[i] = -1
            self.live.discard(int(i))

    def read(self, smoother: Engine, ids):
        """Refresh the estimates of the live nodes among `ids` (only those a row is about to use)."""
        ids = _unique(ids)
        ids = ids[self.key[ids] >= 0]
        if ids.size:
            self.value[ids] = smoother.estimates(self.key[ids].tolist())
            self.mgal[ids] = self.value[ids] * self.nz.s_node


def smooth_fixed_lag(problem: FusionProblem, *, lag_s: float, progress: Callable | None = None,
                     relinearize_tol: float = 0.05, relinearize_grad_tol: float = 0.02, relinearize_every: int = 4,
                     relinearize_window: int = 12, block_s: float | None = None,
                     factorization: str = "QR", monitor: MonitorConfig | None = None,
                     node_posterior: bool = False, node_retire_s: float = NODE_RETIRE_S) -> FusionSolution:
    """Online solution of `problem` with `gtsam.IncrementalFixedLagSmoother` (see the module docstring).

    Parameters
    ----------
    problem : FusionProblem
    lag_s : float
        Smoother lag, s (keys older than newest - lag are marginalized).
    progress : callable, optional
        ``progress(k, K)`` after each epoch.
    relinearize_tol, relinearize_grad_tol, relinearize_every, relinearize_window : float, float, int, int
        A row of the last `relinearize_window` epochs is relinearized when its value at the current estimate differs
        from its linearization by more than `relinearize_tol` sigma or its position gradient by more than
        `relinearize_grad_tol` (relative), checked every `relinearize_every` epochs (0: never).
    block_s : float, optional
        Timestamp quantization, s (default: the map-error model's, `estimation.map_error`).
    factorization : str
        ISAM2's, "QR" (Cholesky fails on the nearly singular process noise of constant states).
    monitor : MonitorConfig, optional
        The consistency monitor (`estimation.monitor`; None: none), fed by a covariance-form filter of the same rows
        (`estimation.forward`); its adaptation scales the variances of the measurements that follow an alert.
    node_posterior : bool
        Also return the nodes' posterior (`estimation.node_posterior`, ``FusionSolution.node_posterior``).
    node_retire_s : float
        A map-error node no row has touched for this long, s, leaves the forward filter with its marginal kept (it
        re-enters with that marginal if touched again): the filter's state, its memory and its cost per row stay
        bounded on a mission of any length (`NODE_RETIRE_S`).

    Returns
    -------
    FusionSolution : the filtered estimate per epoch, ``update_time_s`` (s); with nodes their estimates, mGal.
    """
    if not (np.isfinite(lag_s) and lag_s > 0):
        raise InputError(f"lag_s must be a positive number of seconds, got {lag_s}.", key="lag_s")
    if not (node_retire_s > 0):
        raise InputError(f"node_retire_s must be a positive number of seconds, got {node_retire_s}.",
                         key="node_retire_s")
    if not (np.isfinite(relinearize_tol) and relinearize_tol > 0):
        raise InputError(f"relinearize_tol must be a positive number, got {relinearize_tol}.", key="relinearize_tol")
    t_start = time.perf_counter()
    p = problem
    nz = Normalized(p)
    K, n = p.n_epochs, p.n_states
    model = model_of(p)
    block = model.block_s(lag_s) if block_s is None else float(block_s)
    smoother = Engine(new_smoother(lag_s, factorization))
    unit = gtsam.noiseModel.Unit.Create(n)
    zero_n = np.zeros(n)
    stamp = (lambda t: math.floor(t / block) * block) if block > 0 else (lambda t: float(t))
    y_out = np.full((K, n), np.nan)
    # the filtered covariance per epoch as the solution reports it (diagonal, horizontal block), not (K, n, n)
    var_out = np.full((K, n), np.nan)
    ij = [p.i_north, p.i_east]
    pos_out = np.full((K, 2, 2), np.nan)
    s2, pos_ix, pos_scale = nz.s ** 2, np.ix_(ij, ij), np.outer(nz.s[ij], nz.s[ij])
    upd_t = np.full(K, np.nan)
    messages, skipped = [], 0
    window = Window()
    zeros = Zeros()
    nodes = _NodeState(nz, first_key=K, zeros=zeros)
    mon = Monitor(monitor, t0=float(p.epoch_time_s[0])) if monitor is not None else None
    ff = ForwardFilter(p)
    last_fed = np.full(p.n_nodes, -np.inf)           # when a row last touched each node in the filter, s
    retire_every_s = node_retire_s / 24.0
    next_retire = float(p.epoch_time_s[0]) + retire_every_s
    lam_out = np.ones(K)
    y_prev = cov_prev = None
    k = -1
    try:
        for k in range(K):
            t0 = time.perf_counter()
            t_now = stamp(p.epoch_time_s[k])
            graph = gtsam.NonlinearFactorGraph()
            theta = gtsam.Values()
            stamps = {k: t_now}
            if k == 0:
                phi_k = q_k = None
                y_pred = nz.y0.copy()
                graph.add(container(gtsam.JacobianFactor(0, nz.wp, nz.wp @ nz.y0, unit), {0: n}, zeros))
            else:
                phi_k, q_k, wq_k = nz.epoch(k - 1)
                y_pred = phi_k @ y_prev
                graph.add(container(gtsam.JacobianFactor(k - 1, -wq_k @ phi_k, k, wq_k, zero_n, unit),
                                    {k - 1: n, k: n}, zeros))
            theta.insert(k, y_pred)
            if k:
                ff.predict()
            js = np.arange(nz.bounds[k], nz.bounds[k + 1])
            nodes.leaving(smoother, t_now, lag_s, ff)
            rows = None
            if js.size:
                y_rows = np.repeat(y_pred[None, :], js.size, axis=0)
                sub = Subset(p, js, y_rows * nz.s)
                stencil = sub.stencil(model)
                nodes.read(smoother, stencil)
                nodes.ensure(stencil, graph, theta, stamps, t_now)
                lam = mon.scale if mon is not None else 1.0
                lam_out[k] = lam
                extra = _gradient_term(p, nz, cov_prev, k, phi_k, q_k)
                rows = Rows(nz, js, y_rows, nodes, lam=lam, extra_var=extra, sub=sub)
                _filter_rows(ff, mon, rows, p, nz)
                last_fed[rows.ids[rows.inside].ravel()] = p.epoch_time_s[k]
                if not np.all(rows.inside):
                    skipped += int(np.sum(~rows.inside))
                    if skipped == int(np.sum(~rows.inside)):
                        j = int(js[np.argmin(rows.inside)])
                        messages.append(f"measurement {j} (epoch {k}, t = {p.meas_time_s[j]:.0f} s) was outside the "
                                        "map at prediction and not used")
                for f in rows.factors(nz, np.full(js.size, k), nodes, zeros):
                    graph.add(f)
                nodes.touch(rows.ids[rows.inside].ravel(), stamps, t_now)
            smoother.update(graph, theta, stamps)
            if rows is not None:
                window.add(smoother, rows, np.full(js.size, k))
            if relinearize_every and k % relinearize_every == 0:
                window.forget_before(p, stamp, t_now - lag_s)
                window.relinearize(smoother, nz, nodes, relinearize_tol, relinearize_grad_tol, relinearize_window,
                                  zeros)
            if model.n_nodes and p.epoch_time_s[k] >= next_retire:
                ff.retire(np.flatnonzero((ff.col >= 0) & (last_fed < p.epoch_time_s[k] - node_retire_s)))
                next_retire = float(p.epoch_time_s[k]) + retire_every_s
            y_prev = smoother.estimate(k)
            y_out[k] = y_prev
            cov_prev = ff.P_x
            var_out[k] = cov_prev.diagonal() * s2
            pos_out[k] = cov_prev[pos_ix] * pos_scale
            upd_t[k] = time.perf_counter() - t0
            if progress is not None:
                progress(k, K)
        converged = True
    except RuntimeError as exc:
        messages.append(f"fixed-lag smoother failed at epoch {k} (t = {p.epoch_time_s[k]:.0f} s): {exc}")
        converged = False
    if skipped > 1:
        messages.append(f"{skipped} measurements in all were outside the map at prediction")
    from rapins_grav.estimation.batch import _with_monitor, _with_nodes

    sol = FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=y_out * nz.s, pos_cov=pos_out, var=var_out,
                         iterations=K, converged=converged, message="; ".join(messages),
                         timing_s=time.perf_counter() - t_start, update_time_s=upd_t)
    if model.n_nodes:
        sol = _with_nodes(sol, nodes.value * nz.s_node, nodes.sd * nz.s_node)
        if node_posterior and converged:
            sol = replace(sol, node_posterior=_node_posterior(ff, p.map_field))
    if mon is not None:
        mon.finish()
        sol = _with_monitor(sol, mon, lam_out)
    return sol


def _node_posterior(ff: ForwardFilter, field) -> NodePosterior:
    """The nodes' posterior at the end: the forward filter fed the same rows holds the nodes a row touched within
    its retirement time, and the nodes are static states, so its mean and joint covariance after the last row are
    their posterior given every row (at the rows' first linearization); a node it retired contributes the marginal
    it kept (no correlation with the others); the nodes no row touched are the prior's conditional on them
    (`estimation.node_posterior`). The smoother's own node means are not used: a node that left the window keeps
    its mean from then, while the filter's covariance has the later rows' information on it too."""
    joined = np.flatnonzero(ff.col != -1)
    cols = ff.col[joined]
    live = cols >= 0
    if live.all():
        mean, cov = ff.x[cols].copy(), ff.P[np.ix_(cols, cols)]
    else:
        mean = ff.kept_mean[joined].copy()
        mean[live] = ff.x[cols[live]]
        cov = np.diag(ff.kept_var[joined])
        cov[np.ix_(live, live)] = ff.P[np.ix_(cols[live], cols[live])]
    return extend_by_prior(field, joined, mean, cov,
                           "online smoother: mean and joint covariance of the nodes in the forward filter fed the "
                           "same rows, after the last row (a node retired from it: its marginal then)")


def _gradient_term(p: FusionProblem, nz: Normalized, cov_prev, k: int, phi, q) -> float:
    """The map-error gradient x position error variance (mGal^2) of epoch k's rows, from the predicted position
    covariance (the previous epoch's filtered one, normalized, `cov_prev`, propagated by the normalized transition
    `phi` and process covariance `q` of epoch k-1 -> k; 0 at the first epoch or without it)."""
    if not (p.meas_grad_var > 0 and cov_prev is not None):
        return 0.0
    pc = phi @ cov_prev @ phi.T + q
    tr_pos = float(pc[p.i_north, p.i_north] * nz.s[p.i_north] ** 2 + pc[p.i_east, p.i_east] * nz.s[p.i_east] ** 2)
    return gradient_term_variance(p.meas_grad_var, tr_pos)


def _filter_rows(ff: ForwardFilter, mon: Monitor | None, rows: Rows, p: FusionProblem, nz: Normalized):
    """Feed the epoch's weighted rows to the forward filter (its innovations before the update go to the monitor)."""
    for m in np.flatnonzero(rows.inside):
        ff.add_nodes(rows.ids[m])
        nu, s = ff.update(rows.aw[m], rows.ids[m], rows.anw[m] / nz.s_node, resid=float(rows.bw[m]))
        if mon is not None:
            mon.add(float(p.meas_time_s[rows.js[m]]), nu, s)
