"""The batch smoother of a long mission in overlapping windows: memory bounded by one window, cost linear in length.

`batch.smooth_batch` dispatches here when the mission is longer than WINDOWED_ABOVE windows (docs/long_missions.md
gives the design, what is exact and what is approximate, and the measured differences from the whole batch).

Windows. The epochs are cut into cores of ``window_h / 2``; window w is its core and the next core (the
look-ahead), ``window_h`` long (the last window is its core alone). Each window is a robust Gauss-Newton solve of its
own GTSAM system (`batch._gauss_newton` on a `_Window`): its epochs, its gravity rows, the map-error nodes its rows
read and the FILTERED prior carried from the previous window. The estimates and marginal covariances of a window's
core epochs are the output; its look-ahead only informs them.

The carried prior at the start of window w+1 is the marginal, on that epoch's state and on the nodes still needed
(read by the next window's rows or parents of nodes it creates), of the previous carried prior and the factors of
window w's core (its process factors up to the boundary epoch, its gravity rows with their final IRLS weights, the
node-prior factors of the nodes it created), linearized at window w's solution: the information of every row before
the boundary, and of none after it (a smoothed prior would count the look-ahead's rows twice). It is one dense
Gaussian factor on those keys (GTSAM's ``marginal`` of the core graph, in square-root form).

Map-error nodes. A window holds the nodes its rows read and the carried ones (`_restricted`: a field of those
nodes, renumbered); a node enters with its Vecchia factor on its parents when all are present, else with the
conditional on the present ones recomputed from the prior covariance (`forward.conditional`, as the forward filter
does); a node leaves (is marginalized out of the carried prior) when the next window neither reads it nor conditions
a new node on it. Its mean and marginal sigma are then those of the window it leaves; a later window that reads it
again creates it afresh from the prior (a loop closure's information is lost).

The covariance-form filter the batch runs beside it (the monitor's innovations, the pass's gradient-term variance)
runs over the whole mission as before, reading the transitions one epoch at a time (`_lazy_filter`).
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


def windowed(p: FusionProblem, window_h: float) -> bool:
    """Whether `batch.smooth_batch` solves `p` in windows of `window_h` (h; 0: never).

    Parameters
    ----------
    p : FusionProblem
    window_h : float
        The window length, h.

    Returns
    -------
    bool
        True when the mission is longer than WINDOWED_ABOVE windows.
    """
    span_s = float(p.epoch_time_s[-1] - p.epoch_time_s[0])
    return window_h > 0 and span_s > WINDOWED_ABOVE * window_h * 3600.0


@dataclass(frozen=True)
class _Carried:
    """The filtered prior at a window's first epoch: 0.5 |R [y_0; n_nodes] - d|^2 in normalized units, over the
    epoch state (first n columns) and the global nodes `nodes` (one column each, in this order)."""

    R: np.ndarray
    d: np.ndarray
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
    """One window's system: `Normalized` of the window's sub-problem, with the carried prior in place of the prior
    on its first epoch and the node-prior factors of its new nodes only (the carried nodes' prior is in the carried
    factor; their conditional sigma in the window's field is infinite, so their node-prior cost is zero)."""

    def __init__(self, p: FusionProblem, carried: _Carried | None, loc_carried: np.ndarray, new: np.ndarray):
        super().__init__(p)
        self.carried = carried
        self.new = new
        self._cl = loc_carried
        self._ck = [0] + [int(k) for k in self.node_keys[loc_carried]]
        if carried is not None:
            self.wp = np.zeros_like(self.wp)         # the prior of the first epoch is the carried factor

    def base_graph(self) -> gtsam.GaussianFactorGraph:
        g = super().base_graph()
        if self.carried is not None:
            n, R = self.p.n_states, self.carried.R
            blocks = [R[:, :n]] + [R[:, n + i:n + i + 1] for i in range(self._cl.size)]
            g.push_back(linear_factors([(self._ck, blocks, self.carried.d)], self.zero_values()))
        return g

    def node_prior_graph(self) -> gtsam.GaussianFactorGraph:
        if not self.new.size:
            return gtsam.GaussianFactorGraph()
        return linear_factors(self.node_prior_rows(self.new), self.zero_values())

    def carried_cost(self, y: np.ndarray, yn: np.ndarray) -> float:
        """The carried factor's cost, 0.5 |R [y_0; yn_carried] - d|^2 (0 without one; `batch._cost` adds it).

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
        if self.carried is None:
            return 0.0
        r = self.carried.R @ np.concatenate([y[0], yn[self._cl]]) - self.carried.d
        return 0.5 * float(r @ r)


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
    """

    def __init__(self, p: FusionProblem, window_h: float):
        t = p.epoch_time_s
        core_s = 0.5 * window_h * 3600.0
        starts = np.searchsorted(t, t[0] + core_s * np.arange(int(np.ceil((t[-1] - t[0]) / core_s)) + 1))
        starts = np.unique(np.append(starts[starts < p.n_epochs], 0))
        self.cores = np.append(starts, p.n_epochs)             # core w: cores[w]:cores[w+1]
        self.window_h = window_h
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
        from rapins_grav.estimation.batch import _forward

        return _forward(nz, y, yn, rows, make_filter=_lazy_filter)

    def marginals(self, nz, y, yn, rows):
        var, pos, node_var, err = self._marg
        return var, pos, node_var, err

    def with_nodes(self, sol, nz, y, yn, rows, node_var, posterior: bool):
        """The solution with the nodes' means and sigmas at their retirement (the window they left last) and, if
        asked, their posterior: the per-node marginals (``joint=False``)."""
        from rapins_grav.estimation.batch import _with_nodes
        from rapins_grav.estimation.node_posterior import NodePosterior

        mean, sd = self._node_mean * nz.s_node, np.sqrt(self._node_var) * nz.s_node
        sol = _with_nodes(sol, mean, sd)
        if posterior:
            sol = replace(sol, node_posterior=NodePosterior(
                mean, np.diag(sd ** 2), False, "windowed batch smoother: per-node marginals when the node left its "
                "last window"))
        return sol

    def solve(self, nz: _Global, y, yn, *, max_iterations, tol, cost_rtol, progress, first=False):
        """One sweep of the windows over the mission: returns (y, yn, rows at them, iterations, converged,
        messages) like `batch._gauss_newton`, and keeps the core epochs' marginals and the nodes' estimates at
        their retirement for `marginals` and `node_estimates`. `first`: the sweep starts from a propagated
        trajectory (each window's new half is propagated from the previous window's estimate)."""
        from rapins_grav.estimation.batch import _gauss_newton, _gravity_eval, _marginals_of

        q, b = nz.p, nz.bounds
        K, n, N = q.n_epochs, q.n_states, q.n_nodes
        ij = [q.i_north, q.i_east]
        opts = dict(max_iterations=max_iterations, tol=tol, cost_rtol=cost_rtol, progress=progress)
        y, yn = y.copy(), yn.copy()
        var, pos = np.full((K, n), np.nan), np.full((K, 2, 2), np.nan)
        node_mean, node_var = np.zeros(N), np.ones(N)          # nodes no row reads: the prior (normalized)
        ids_all = inside_all = None
        self._field = q.map_field
        if N:
            ids_all, _, inside_all = model_of(q).node_rows_at(q.node_ref[:, 0], q.node_ref[:, 1])
        carried, iterations, converged, messages, errs = None, 0, True, [], []
        cores = self.cores
        nw = cores.size - 1
        for w in range(nw):
            a, c, e = int(cores[w]), int(cores[w + 1]), int(cores[min(w + 2, nw)])
            last = w == nw - 1
            if first and w > 0:                       # the new half from the previous window's estimate
                for k in range(c, e):
                    y[k] = (q.transition[k - 1] * nz.s[None, :] / nz.s[:, None]) @ y[k - 1]
            ma, me = int(b[a]), int(b[e])
            field, nodes, new_l, cl, real = None, np.zeros(0, np.int64), np.zeros(0, np.int64), \
                np.zeros(0, np.int64), False
            if N:
                act = carried.nodes if carried is not None else np.zeros(0, np.int64)
                nodes = np.union1d(act, np.unique(ids_all[ma:me][inside_all[ma:me]]))
                real = nodes.size > 0
                nodes = nodes if real else np.zeros(1, np.int64)   # (no node read: one stand-in, not reported)
                new_mask = ~np.isin(nodes, act)
                field, loc = _restricted(q.map_field, nodes, new_mask)
                new_l, cl = np.flatnonzero(new_mask), loc[act]
            nzw = _Window(_sub(q, a, e, b, field=field), carried, cl, new_l)
            yw, ynw, rows, it, conv, msg = _gauss_newton(nzw, y[a:e], yn[nodes], **opts)
            iterations += it
            converged &= conv
            messages += [f"window {w + 1} of {nw} (epochs {a}-{e - 1}): {m}" for m in msg if m]
            ce = e if last else c
            cov, nvar, err = _marginals_of(nzw, yw, ynw, rows, range(ce - a))
            if err:
                errs.append(f"window {w + 1} of {nw}: {err}")
            var[a:ce] = np.einsum("kii->ki", cov)
            pos[a:ce] = cov[:, ij][:, :, ij]
            y[a:e] = yw
            if N:
                yn[nodes] = ynw
            if last:
                out = np.arange(nodes.size) if real else np.zeros(0, np.int64)
            else:
                e2 = int(cores[min(w + 3, nw)])                 # the next window's rows
                nxt = ids_all[int(b[c]):int(b[e2])][inside_all[int(b[c]):int(b[e2])]] if N else None
                carried, out = self._carry(nzw, yw, ynw, rows, c - a, int(b[c]) - ma, nodes, new_l, field, nxt)
                out = out if real else np.zeros(0, np.int64)
            if N:
                node_mean[nodes[out]], node_var[nodes[out]] = ynw[out], nvar[out]
        self._marg = (var, pos, node_var, "; ".join(errs))
        self._node_mean, self._node_var = node_mean, node_var
        rows = _gravity_eval(nz, y, yn)
        return y, yn, rows, iterations, converged, messages

    def _carry(self, nzw: _Window, yw, ynw, rows, C: int, mc: int, nodes, new_l, field, ids_next):
        """The filtered prior at the window's core end (epoch C of the window) and the window nodes it retires
        (local ids)."""
        from rapins_grav.estimation.batch import _Rows, _final_graph

        q = nzw.p
        n = q.n_states
        core_rows = _Rows(rows.r[:mc], rows.a[:mc], rows.inside[:mc], rows.ids[:mc], rows.an[:mc])
        keep_l = np.zeros(0, np.int64)
        in_graph = np.zeros(0, np.int64)
        if field is not None:
            f = self._field
            touched = np.unique(core_rows.ids[core_rows.inside]) if mc else np.zeros(0, np.int64)
            new_core = _closure(field, np.intersect1d(touched, new_l), new_l)
            carried_l = np.setdiff1d(np.arange(nodes.size), new_l)
            in_graph = np.union1d(carried_l, np.union1d(touched, new_core))
            need = np.unique(ids_next) if ids_next is not None and ids_next.size else np.zeros(0, np.int64)
            par = f.parents[need]
            need = np.union1d(need, par[par >= 0])
            keep_l = in_graph[np.isin(nodes[in_graph], need)]
        else:
            new_core = np.zeros(0, np.int64)
        pc = _sub(q, 0, C + 1, nzw.bounds, m_end=mc, field=field)
        nzc = _Window(pc, nzw.carried, nzw._cl, new_core)
        g = _final_graph(nzc, yw[:C + 1], ynw, core_rows)
        keys = [C] + [int(k) for k in nzc.node_keys[keep_l]]
        try:
            rem = g.marginal(gtsam.KeyVector(keys))
        except RuntimeError:
            rem = g.marginal(gtsam.KeyVector(keys), gtsam.EliminateQR)
        order = gtsam.Ordering()
        for k in keys:
            order.push_back(k)
        A, rhs = rem.jacobian(order)
        Rr = np.linalg.qr(np.column_stack([A, rhs]), mode="r")
        d = n + keep_l.size
        R = Rr[:d, :d]
        dd = Rr[:d, d]
        retired = np.setdiff1d(in_graph, keep_l)
        return _Carried(R, dd, nodes[keep_l]), retired


def _lazy_filter(p: FusionProblem) -> ForwardFilter:
    """A `ForwardFilter` over `p` that scales each epoch's transition and process noise when it reaches it (instead
    of two (K-1, n, n) copies): the same arithmetic, element by element."""
    head = _sub(p, 0, 1, np.zeros(2, dtype=np.int64), field=p.map_field)
    ff = ForwardFilter(head)
    ff.p = p
    ff.phi = _Scaled(p.transition, ff.s, "phi")
    ff.q = _Scaled(p.process_cov, ff.s, "q")
    return ff


class _Scaled:
    """Phi_k or Q_k of a problem in normalized units, computed when indexed."""

    def __init__(self, a: np.ndarray, s: np.ndarray, kind: str):
        self.a, self.s, self.kind = a, s, kind

    def __getitem__(self, k):
        s = self.s
        if self.kind == "phi":
            return self.a[k] * s[None, :] / s[:, None]
        return self.a[k] / (s[:, None] * s[None, :])
