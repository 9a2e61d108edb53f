"""The batch smoother of a long mission in windows: memory bounded by one window, cost linear in length.

`batch.smooth_batch` dispatches here when the mission is longer than WINDOWED_ABOVE windows (docs/long_missions.md
gives the design, what is exact and what is approximate, and the measured differences from the whole batch).

Windows. The epochs are cut into cores of ``window_h / 2``; window w is core w and core w+1 (the last window is its
core alone). Each solve is a robust Gauss-Newton solve of its own GTSAM system (`batch._gauss_newton` on a
`_Window`): its epochs, its gravity rows, the map-error nodes its rows read and Gaussian messages from the rest of
the mission (`_Message`).

1. Forward sweep: window w from the FILTERED prior carried to its first epoch. The prior carried to window w+1 is
   the marginal, on core w+1's first epoch and the nodes still needed there (read by window w+1's rows, or parents
   of nodes they read), of the carried prior and of core w's factors alone, at window w's solution: every row
   before the boundary and none after it (a smoothed prior would count the look-ahead's rows twice).
2. Backward sweep: core w, from the last, with the forward message at its first epoch and the backward message at
   its last (the boundary): the marginal of core w+1's factors and its own backward message on core w+1's first
   epoch and carried nodes. Its means and marginals are the output. Exact for the linear-Gaussian problem at a fixed
   linearization.

Map-error nodes. A window holds the nodes its rows read and the carried ones (`_restricted`: a field of those
nodes, renumbered); a node enters with its Vecchia factor on its parents when all are present, else with the
conditional on the present ones recomputed from the prior covariance (`forward.conditional`, as the forward filter
does); a node leaves (is marginalized out of the carried prior) when the next window neither reads it nor conditions
a new node on it; a later window that reads it again creates it afresh from the prior (its loop closure is lost).

The covariance-form filter the batch runs beside it (the monitor's innovations, the pass's gradient-term variance)
runs over the whole mission, reading the transitions one epoch at a time (`_lazy_filter`) and retiring nodes as the
windows do (`_lives`).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from rapins_grav.estimation.forward import ForwardFilter, conditional
from rapins_grav.estimation.graph import Normalized, linear_factors
from rapins_grav.estimation.map_error import model_of
from rapins_grav.estimation.problem import FusionProblem, state_scale

WINDOWED_ABOVE = 4          # missions longer than this many windows are windowed (shorter ones: the whole batch)


def windowed(p: FusionProblem, window_h: float, above_h: float | None = None) -> bool:
    """Whether `batch.smooth_batch` solves `p` in windows of `window_h` (h; 0: never).

    Parameters
    ----------
    p : FusionProblem
    window_h : float
        The window length, h.
    above_h : float, optional
        Window missions longer than this, h (default: WINDOWED_ABOVE windows; a smaller value, e.g. 0, forces
        windows on a shorter mission, for comparisons with the whole batch).

    Returns
    -------
    bool
        True when the mission is longer than `above_h` and than one window.
    """
    span_s = float(p.epoch_time_s[-1] - p.epoch_time_s[0])
    above_s = (WINDOWED_ABOVE * window_h if above_h is None else above_h) * 3600.0
    return window_h > 0 and span_s > max(above_s, window_h * 3600.0)


def core_starts(t: np.ndarray, core_s: float) -> np.ndarray:
    """The first epoch of each core of `core_s` (s, > 0) along the increasing epoch times `t` (K,), s, then K:
    core w is epochs [w]:[w + 1] (int array)."""
    starts = np.searchsorted(t, t[0] + core_s * np.arange(int(np.ceil((t[-1] - t[0]) / core_s)) + 1))
    return np.append(np.unique(np.append(starts[starts < t.size], 0)), t.size)


@dataclass(frozen=True)
class _Message:
    """A Gaussian factor 0.5 |A [y_k; n_nodes] - b|^2 on one epoch state (first n columns) and the global nodes
    `nodes` (one column each, in this order), normalized units: the filtered prior carried forward to a window's
    first epoch, or the information of the rest of the mission carried backward to a core's last epoch."""

    A: np.ndarray
    b: np.ndarray
    nodes: np.ndarray


class _Global:
    """The windowed engine's view of the whole problem: what the helpers of `batch` read of a `Normalized` (the
    problem, the scales, the measurements of each epoch), without the whole mission's whitened factors."""

    def __init__(self, p: FusionProblem, like: "_Global | None" = None):
        self.p = p
        self.s = state_scale(p) if like is None else like.s
        self.s_node = p.node_scale_mgal
        self.n_nodes = p.n_nodes
        self.bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1)) if like is None else like.bounds


class _Window(Normalized):
    """One window's (or core's) system: `Normalized` of its sub-problem with Gaussian messages from the rest of the
    mission in place of the prior on its first epoch (unless `first_prior`: the mission's first window), and the
    node-prior factors of its new nodes only (a carried node's prior is in a message; its conditional sigma in the
    window's field is infinite, so its own node-prior cost is zero).

    Parameters
    ----------
    p : FusionProblem
        The sub-problem (`_sub`), its field restricted to the window's nodes (`_restricted`).
    new : np.ndarray of int
        The window's nodes (local ids) whose node-prior factors it holds.
    messages : sequence of (_Message, int, np.ndarray)
        Each message, the local epoch it is on and the local ids of its nodes.
    first_prior : bool
        Whether the mission's prior is on the first epoch.
    """

    def __init__(self, p: FusionProblem, new: np.ndarray, messages=(), first_prior: bool = True):
        super().__init__(p)
        self.new = new
        self.messages = list(messages)
        if not first_prior:
            self.wp = np.zeros_like(self.wp)         # (a zero factor: the first epoch's prior is a message)

    def base_graph(self) -> gtsam.GaussianFactorGraph:
        g = super().base_graph()
        n = self.p.n_states
        for msg, at, loc in self.messages:
            keys = [at] + [int(k) for k in self.node_keys[loc]]
            blocks = [msg.A[:, :n]] + [msg.A[:, n + i:n + i + 1] for i in range(loc.size)]
            g.push_back(linear_factors([(keys, blocks, msg.b)], self.zero_values()))
        return g

    def node_prior_graph(self) -> gtsam.GaussianFactorGraph:
        if not self.new.size:
            return gtsam.GaussianFactorGraph()
        return linear_factors(self.node_prior_rows(self.new), self.zero_values())

    def carried_cost(self, y: np.ndarray, yn: np.ndarray) -> float:
        """The messages' cost, sum of 0.5 |A [y_at; yn_nodes] - b|^2 (`batch._cost` adds it).

        Parameters
        ----------
        y : np.ndarray (K_w, n)
            The window's normalized epoch states.
        yn : np.ndarray (N_w,)
            Its normalized nodes.

        Returns
        -------
        float
            The cost (dimensionless).
        """
        c = 0.0
        for msg, at, loc in self.messages:
            r = msg.A @ np.concatenate([y[at], yn[loc]]) - msg.b
            c += 0.5 * float(r @ r)
        return c


def _restricted(f, nodes: np.ndarray, new_mask: np.ndarray):
    """The field of `nodes` (global ids, increasing) renumbered 0..len-1: new nodes keep their Vecchia factor if all
    their parents are among `nodes`, else the conditional on those that are; the others (carried) have no parents
    and an infinite conditional sigma (no node-prior factor of their own)."""
    N = f.n_nodes
    loc = -np.ones(N, dtype=np.int64)
    loc[nodes] = np.arange(nodes.size)
    grid = f.index_grid
    grid2 = np.where(grid >= 0, loc[np.clip(grid, 0, N - 1)], -1)
    par = f.parents[nodes]
    coef = f.coef[nodes].copy()
    sd = f.cond_sd_mgal[nodes].astype(float).copy()
    lp = np.where(par >= 0, loc[np.clip(par, 0, N - 1)], -1)
    missing = np.flatnonzero(new_mask & np.any((par >= 0) & (lp < 0), axis=1))
    for j in missing:
        ok = lp[j] >= 0
        present = par[j][ok]
        c, s = conditional(f, int(nodes[j]), present) if present.size else (np.zeros(0), _prior_sd(f, int(nodes[j])))
        lp[j] = -1
        coef[j] = 0.0
        lp[j, :present.size] = loc[present]
        coef[j, :present.size] = c
        sd[j] = s
    old = ~new_mask
    lp[old] = -1
    coef[old] = 0.0
    sd[old] = np.inf
    return replace(f, node_ij=f.node_ij[nodes], node_lat_rad=f.node_lat_rad[nodes], node_lon_rad=f.node_lon_rad[nodes],
                   node_ne_m=f.node_ne_m[nodes], parents=lp, coef=coef, cond_sd_mgal=sd,
                   first_index=f.first_index[nodes], index_grid=grid2,
                   scale=None if f.scale is None else f.scale[nodes]), loc


def _prior_sd(f, i: int) -> float:
    """The prior sigma of node i, mGal (the sparse prior's, scaled for a nonstationary field)."""
    c0 = float(np.sqrt(f.prior_cov(0.0)))
    return c0 * (1.0 if f.scale is None else float(f.scale[i]))


def _sub(q: FusionProblem, a: int, e: int, bounds: np.ndarray, m_end: int | None = None, field=None
         ) -> FusionProblem:
    """The sub-problem of epochs a..e-1 and their measurements (up to measurement `m_end`), with the whole
    problem's prior (so that its state scales are the whole problem's) and the window's node field."""
    ma, me = int(bounds[a]), int(bounds[e] if m_end is None else m_end)
    sl = slice(ma, me)
    return FusionProblem(
        epoch_time_s=q.epoch_time_s[a:e], transition=q.transition[a:e - 1], process_cov=q.process_cov[a:e - 1],
        prior_mean=q.prior_mean, prior_cov=q.prior_cov, meas_epoch=q.meas_epoch[sl] - a,
        meas_time_s=q.meas_time_s[sl], meas_value_mgal=q.meas_value_mgal[sl], meas_lat_ins_rad=q.meas_lat_ins_rad[sl],
        meas_lon_ins_rad=q.meas_lon_ins_rad[sl], meas_linear=q.meas_linear[sl], meas_sigma_mgal=q.meas_sigma_mgal[sl],
        i_north=q.i_north, i_east=q.i_east, map_sample=q.map_sample, robust=q.robust, robust_k=q.robust_k,
        state_names=q.state_names, map_field=field, node_ref=None if q.node_ref is None else q.node_ref[sl],
        meas_grad_var=q.meas_grad_var)


def _closure(f, seed: np.ndarray, pool: np.ndarray) -> np.ndarray:
    """`seed` and, recursively, their parents (in `f`'s Vecchia structure, global ids) that are in `pool`."""
    pool_set = np.zeros(f.n_nodes, dtype=bool)
    pool_set[pool] = True
    have = np.zeros(f.n_nodes, dtype=bool)
    have[seed] = True
    todo = seed
    while todo.size:
        par = f.parents[todo]
        par = np.unique(par[par >= 0])
        par = par[pool_set[par] & ~have[par]]
        have[par] = True
        todo = par
    return np.flatnonzero(have)


class WindowedEngine:
    """The windowed batch: the operations `batch.smooth_batch` asks of its engine (`batch._WholeEngine`).

    Parameters
    ----------
    p : FusionProblem
        The whole problem.
    window_h : float
        The window length, h (cores of half of it).
    steps : module
        `estimation.batch` (passed in, not imported: batch dispatches here), whose Gauss-Newton solve, rows,
        final graph, marginals and forward filter the windows use.
    """

    def __init__(self, p: FusionProblem, window_h: float, steps):
        self.b = steps                      # estimation.batch, whose Gauss-Newton steps the windows share
        self.cores = core_starts(p.epoch_time_s, 0.5 * window_h * 3600.0)     # core w: cores[w]:cores[w+1]
        self.window_h = window_h
        self._parents = None if p.map_field is None else p.map_field.parents
        self._marg = None

    # --- what smooth_batch asks of an engine

    def normalized(self, p):
        return _Global(p)

    def renormalized(self, q, like):
        return _Global(q, like)

    def amend(self, p: FusionProblem, **kw) -> FusionProblem:
        """p with new measurement noise or node reference (computed here, of the right shapes): no validation pass
        over the whole mission's transitions."""
        q = copy.copy(p)
        for k, v in kw.items():
            object.__setattr__(q, k, np.asarray(v, dtype=float))
        return q

    def forward(self, nz, y, yn, rows):
        gap = int(np.searchsorted(nz.p.epoch_time_s, nz.p.epoch_time_s[0] + self.window_h * 3600.0))
        return self.b._forward(nz, y, yn, rows, make_filter=_lazy_filter,
                               schedule=lambda f, ids, fed, bounds: _lives(f, ids, fed, bounds, gap))

    def marginals(self, nz, y, yn, rows):
        var, pos, node_var, err = self._marg
        return var, pos, node_var, err

    def with_nodes(self, sol, nz, y, yn, rows, node_var, posterior: bool):
        """The solution with the nodes' means and sigmas (of the earliest core holding each node; a node no row
        reads: its prior) and, if asked, their posterior: the per-node marginals (``joint=False``)."""
        from rapins_grav.estimation.node_posterior import NodePosterior

        mean, sd = self._node_mean * nz.s_node, np.sqrt(self._node_var) * nz.s_node
        sol = self.b._with_nodes(sol, mean, sd)
        if posterior:
            sol = replace(sol, node_posterior=NodePosterior(
                mean, np.diag(sd ** 2), False, "windowed batch smoother: per-node marginals of the earliest core "
                "holding each node"))
        return sol

    def solve(self, nz: _Global, y, yn, *, max_iterations, tol, cost_rtol, progress, first=False):
        """The windows' forward sweep (each window from the filtered prior carried to its start) and the cores'
        backward sweep (each core with the forward message at its start and the backward message at its end):
        returns (y, yn, rows at them, iterations, converged, messages) like `batch._gauss_newton`, and keeps the
        core epochs' marginals and the nodes' estimates for `marginals` and `with_nodes`. `first`: the sweep starts
        from a propagated trajectory (each window's new half is propagated from the previous window's estimate)."""
        _gauss_newton = self.b._gauss_newton
        q, b = nz.p, nz.bounds
        N = q.n_nodes
        opts = dict(max_iterations=max_iterations, tol=tol, cost_rtol=cost_rtol, progress=progress)
        y, yn = y.copy(), yn.copy()
        self._ids = self._inside = None
        if N:
            self._ids, _, self._inside = model_of(q).node_rows_at(q.node_ref[:, 0], q.node_ref[:, 1])
        cores = self.cores
        nw = cores.size - 1
        carried, cores_kept, log = None, [], _Log(nw)
        for w in range(nw):
            a, c, e = int(cores[w]), int(cores[w + 1]), int(cores[min(w + 2, nw)])
            if first and w > 0:                       # the new half from the previous window's estimate
                for k in range(c, e):
                    y[k] = (q.transition[k - 1] * nz.s[None, :] / nz.s[:, None]) @ y[k - 1]
            act = carried.nodes if carried is not None else np.zeros(0, np.int64)
            nodes = np.union1d(act, self._touched(int(b[a]), int(b[e]))) if N else act
            nodes = nodes if nodes.size or not N else np.zeros(1, np.int64)   # (no node read: a stand-in)
            new_mask = ~np.isin(nodes, act)
            nzw = self._system(q, a, e, b, None, nodes, new_mask, [carried], w == 0)
            yw, ynw, rows, it, conv, msg = _gauss_newton(nzw, y[a:e], yn[nodes], **opts)
            log.add(w, a, e, it, conv, msg)
            y[a:e] = yw
            yn[nodes] = ynw
            if w == nw - 1:
                cores_kept.append((carried, nodes, new_mask))
                _release(nzw)
                break
            e2 = int(cores[min(w + 3, nw)])                 # the next window's rows
            nxt = self._touched(int(b[c]), int(b[e2])) if N else None
            nxt_carried, in_graph, core_new = self._carry(nzw, yw, ynw, rows, c - a, int(b[c]) - int(b[a]),
                                                          nodes, new_mask, nxt)
            _release(nzw)
            cores_kept.append((carried, nodes[in_graph], np.isin(in_graph, core_new)))
            carried = nxt_carried
        K, n = q.n_epochs, q.n_states
        var, pos = np.full((K, n), np.nan), np.full((K, 2, 2), np.nan)
        node_mean = np.zeros(N)                                 # nodes no row reads: the prior (normalized)
        node_var = np.ones(N) if q.map_field is None or q.map_field.scale is None else q.map_field.scale ** 2
        back = None
        for w in range(nw - 1, -1, -1):
            a, c = int(cores[w]), int(cores[w + 1])
            e = c if w == nw - 1 else c + 1                     # (the boundary epoch: the next core's first)
            carried, nodes, new_mask = cores_kept[w]
            nzc = self._system(q, a, e, b, int(b[c]), nodes, new_mask, [carried, back], w == 0)
            yc, ync, rows, it, conv, msg = _gauss_newton(nzc, y[a:e], yn[nodes], **opts)
            log.add(w, a, e, it, conv, msg, "backward")
            cov, nvar, err = self.b._marginals_of(nzc, yc, ync, rows, range(c - a))
            log.error(w, err)
            ij = [q.i_north, q.i_east]
            var[a:c], pos[a:c] = np.einsum("kii->ki", cov), cov[:, ij][:, :, ij]
            y[a:e], yn[nodes] = yc, ync
            node_mean[nodes], node_var[nodes] = ync, nvar          # (the earliest core holding a node writes last)
            if w:
                back = self._back(nzc, yc, ync, rows, carried, nodes, new_mask)
            _release(nzc)
        self._marg = (var, pos, node_var, log.errors())
        self._node_mean, self._node_var = node_mean, node_var
        rows = self.b._gravity_eval(nz, y, yn)
        return y, yn, rows, log.iterations, log.converged, log.messages

    def _touched(self, m0: int, m1: int) -> np.ndarray:
        """The nodes the rows m0:m1 read (global ids, increasing)."""
        return np.unique(self._ids[m0:m1][self._inside[m0:m1]])

    def _system(self, q, a, e, b, m_end, nodes, new_mask, messages, first_prior) -> "_Window":
        """The `_Window` of epochs a..e-1 (their rows up to m_end), nodes `nodes` (global; `new_mask`: those whose
        node-prior factors it holds) and the messages (None entries skipped; a forward one on the first epoch, a
        backward one on the last)."""
        field, loc = _restricted(q.map_field, nodes, new_mask) if nodes.size else (None, None)
        at = [0, e - a - 1]
        msgs = [(m, at[i], loc[m.nodes] if m.nodes.size else np.zeros(0, np.int64))
                for i, m in enumerate(messages) if m is not None]
        return _Window(_sub(q, a, e, b, m_end=m_end, field=field), np.flatnonzero(new_mask), msgs, first_prior)

    def _carry(self, nzw: _Window, yw, ynw, rows, C: int, mc: int, nodes, new_mask, need):
        """The filtered prior at the window's core end (its epoch C: the marginal of the carried prior and the
        core's factors there), the window's nodes (local ids) in the core's graph, and those of them whose
        node-prior factors are in the core."""
        q = nzw.p
        core_rows = self.b._Rows(rows.r[:mc], rows.a[:mc], rows.inside[:mc], rows.ids[:mc], rows.an[:mc])
        keep_l, in_graph, new_core = (np.zeros(0, np.int64),) * 3
        new_l = np.flatnonzero(new_mask)
        if q.map_field is not None and nodes.size:
            touched = np.unique(core_rows.ids[core_rows.inside])
            new_core = _closure(q.map_field, np.intersect1d(touched, new_l), new_l)
            in_graph = np.union1d(np.flatnonzero(~new_mask), np.union1d(touched, new_core))
            par = self._field_parents(need)
            keep_l = in_graph[np.isin(nodes[in_graph], np.union1d(need, par))]
        msgs = [(m, 0, l) for m, _, l in nzw.messages]
        nzc = _Window(_sub(q, 0, C + 1, nzw.bounds, m_end=mc, field=q.map_field), new_core, msgs,
                      not nzw.messages)
        g = self.b._final_graph(nzc, yw[:C + 1], ynw, core_rows)
        _release(nzc)
        return _Message(*_marginal(g, C, nzc.node_keys[keep_l], q.n_states), nodes[keep_l]), in_graph, new_core

    def _back(self, nzc: _Window, yc, ync, rows, carried, nodes, new_mask) -> _Message:
        """The backward message to the previous core: the marginal on this core's first epoch and its carried
        nodes of this core's factors and the backward message at its end (not the forward one)."""
        msgs = [(m, at, l) for m, at, l in nzc.messages if m is not carried]
        nzb = _Window(nzc.p, nzc.new, msgs, False)
        g = self.b._final_graph(nzb, yc, ync, rows)
        _release(nzb)
        have = g.keys()
        loc = np.flatnonzero(~new_mask)
        loc = np.array([i for i in loc if have.count(int(nzb.node_keys[i]))], dtype=np.int64)
        A, bb = _marginal(g, 0, nzb.node_keys[loc], nzb.p.n_states)
        return _Message(A, bb, nodes[loc])

    def _field_parents(self, ids) -> np.ndarray:
        """The Vecchia parents (global ids) of the global nodes `ids`."""
        if ids is None or not ids.size:
            return np.zeros(0, np.int64)
        par = self._parents[ids]
        return np.unique(par[par >= 0])


def _marginal(g: gtsam.GaussianFactorGraph, epoch_key: int, node_keys, n: int):
    """The marginal of the linear system `g` on an epoch key (dimension n) and node keys (dimension 1), as a
    square-root factor (A, b) with at most as many rows as unknowns: the other keys eliminated by QR (Cholesky squares
    the chain's condition number: docs/long_missions.md), the rows compressed by QR."""
    keys = [int(epoch_key)] + [int(k) for k in node_keys]
    rem = g.marginal(gtsam.KeyVector(keys), gtsam.EliminateQR)
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(k)
    A, b = rem.jacobian(order)
    d = A.shape[1]
    r = np.linalg.qr(np.column_stack([A, b]), mode="r")
    m = min(r.shape[0], d)
    return r[:m, :d], r[:m, d]


class _Log:
    """The sweeps' iterations, convergence and messages."""

    def __init__(self, nw: int):
        self.nw, self.iterations, self.converged, self.messages, self._err = nw, 0, True, [], []

    def add(self, w, a, e, it, conv, msg, what="forward"):
        self.iterations += it
        self.converged &= bool(conv)
        self.messages += [f"window {w + 1} of {self.nw} ({what}, epochs {a}-{e - 1}): {m}" for m in msg if m]

    def error(self, w, err):
        if err:
            self._err.append(f"window {w + 1} of {self.nw}: {err}")

    def errors(self) -> str:
        return "; ".join(self._err)


def _release(nz: _Window) -> None:
    """Free a finished window's cached gravity-row factors (`map_error.SpatialMapError.batch_factors`,
    `graph.RowFactors`): their callbacks refer back to the object that holds their C++ graph, a cycle through C++
    that Python's collector cannot see, so each window's rows would stay in memory to the end of the mission."""
    rf = getattr(nz, "_row_factors", None)
    if rf is not None:
        rf[1].graph = None
        nz._row_factors = None


def _lives(f, ids: np.ndarray, fed: np.ndarray, bounds: np.ndarray, gap: int) -> list:
    """`forward.retirement` for the forward filter beside the windowed batch: per epoch, the nodes to retire after
    it. A node leaves after a row reads it when no row reads it again within `gap` epochs (one window), as the
    windowed batch retires it, and joins again from the prior when a later row reads it (`_Filter`): the filter's
    live block stays a window's nodes. Returns a list of K int arrays (no node without `f` or rows)."""
    K = bounds.size - 1
    if f is None or not np.any(fed):
        return [np.zeros(0, dtype=np.int64) for _ in range(K)]
    rows = np.flatnonzero(fed)
    node = ids[rows].ravel()
    ep = np.repeat(np.searchsorted(bounds, rows, side="right") - 1, ids.shape[1])
    order = np.lexsort((ep, node))
    node, ep = node[order], ep[order]
    end = np.ones(node.size, dtype=bool)             # the last read of a life: the node's next read is far or none
    end[:-1] = (node[1:] != node[:-1]) | (ep[1:] - ep[:-1] > gap)
    node, ep = node[end], ep[end]
    o = np.argsort(ep, kind="stable")
    cut = np.searchsorted(ep[o], np.arange(K + 1))
    return [np.unique(node[o[cut[k]:cut[k + 1]]]) for k in range(K)]


class _Filter(ForwardFilter):
    """A `ForwardFilter` whose retired nodes may join again (from their prior conditional on the live nodes, as a
    new node): the windowed batch's revisits."""

    def retire(self, ids: np.ndarray):
        ids = np.asarray(ids)
        super().retire(ids)
        self.col[ids[self.col[ids] == -2]] = -1


def _lazy_filter(p: FusionProblem) -> ForwardFilter:
    """The forward filter beside the windowed batch: a `_Filter` over `p` (`ForwardFilter` reads each epoch's
    normalized transition when it reaches it, so it holds no (K-1, n, n) copy)."""
    return _Filter(p)
