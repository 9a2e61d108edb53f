"""The batch smoother of a long mission in windows: memory bounded by one window, cost linear in length.

`batch.smooth_batch` dispatches here when the mission is longer than WINDOWED_ABOVE windows (docs/long_missions.md
gives the design, what is exact and what is approximate, and the measured differences from the whole batch).

Windows. The epochs are cut into cores of ``window_h / 2``; window w is core w and core w+1 (the last window is its
core alone). Each solve is a robust Gauss-Newton solve of its own GTSAM system (`batch._gauss_newton` on a
`Window`): its epochs, its gravity rows, the map-error nodes its rows read and Gaussian messages from the rest of
the mission (`Message`).

1. Forward sweep: window w from the FILTERED prior carried to its first epoch. The prior carried to window w+1 is
   the marginal, on core w+1's first epoch and the nodes still needed there (read by window w+1's rows, or parents
   of nodes they read), of the carried prior and of core w's factors alone, at window w's solution: every row
   before the boundary and none after it (a smoothed prior would count the look-ahead's rows twice).
2. Backward sweep: core w, from the last, with the forward message at its first epoch and the backward message at
   its last (the boundary): the marginal of core w+1's factors and its own backward message on core w+1's first
   epoch and carried nodes. Its means and marginals are the output. Exact for the linear-Gaussian problem at a fixed
   linearization.

Map-error nodes. A window holds the nodes its rows read, their ancestors in the Vecchia prior that no core has
held yet (a node a window held in its look-ahead alone entered no message), and the carried ones (`restricted`: a
field of those nodes, renumbered); a node enters with its Vecchia factor on its parents when all are present (an
ancestral set: the prior's exact marginal), else with the conditional on the present ones recomputed from the
prior covariance (`forward.conditional`, as the forward filter does); a node leaves (is marginalized out of the
carried prior) when the next window neither reads it nor conditions a new node on it; a later window that reads it
again creates it afresh from the prior (its loop closure is lost).

The filter beside the batch (the monitor's innovations, the pass's gradient-term variance) runs over the whole
mission, one epoch's transition at a time, retiring nodes as the windows do (`estimation.windowed_filter`)."""
from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from rapins_grav.estimation.map_error import model_of
from rapins_grav.estimation.problem import FusionProblem, state_scale
from rapins_grav.estimation.windowed_filter import lazy_filter, lives
from rapins_grav.estimation.windows import (WINDOWED_ABOVE, Message, Window, closure, core_starts,  # noqa: F401
                                            marginal_factor, release, restricted, sub_problem, windowed)

LOOKAHEAD = 1.0             # a forward window's look-ahead past its core, in cores (docs/long_missions.md)
BACKWARD_ITERATIONS = 2     # Gauss-Newton steps of a backward core from the forward sweep's estimate


class _Global:
    """The windowed engine's view of the whole problem: what the helpers of `batch` read of a `Normalized` (the
    problem, the scales, the measurements of each epoch), without the whole mission's whitened factors."""

    def __init__(self, p: FusionProblem, like: "_Global | None" = None):
        self.p = p
        self.s = state_scale(p) if like is None else like.s
        self.s_node = p.node_scale_mgal
        self.n_nodes = p.n_nodes
        self.bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1)) if like is None else like.bounds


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
        self._field = p.map_field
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
        return self.b._forward(nz, y, yn, rows, make_filter=lazy_filter,
                               schedule=lambda f, ids, fed, bounds: lives(f, ids, fed, bounds, gap))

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
        back_opts = dict(opts, max_iterations=min(max_iterations, BACKWARD_ITERATIONS))
        y, yn = y.copy(), yn.copy()
        self._ids = self._inside = None
        if N:
            self._ids, _, self._inside = model_of(q).node_rows_at(q.node_ref[:, 0], q.node_ref[:, 1])
        cores = self.cores
        nw = cores.size - 1
        carried, cores_kept, log = None, [], _Log(nw)
        fresh = np.ones(N, dtype=bool)                          # nodes no core has held yet
        for w in range(nw):
            a, c, e = int(cores[w]), int(cores[w + 1]), self._ahead(w + 1)
            if first and w > 0:                       # the new half from the previous window's estimate
                for k in range(c, e):
                    y[k] = (q.transition[k - 1] * nz.s[None, :] / nz.s[:, None]) @ y[k - 1]
            act = carried.nodes if carried is not None else np.zeros(0, np.int64)
            nodes = np.union1d(act, self._ancestral(int(b[a]), int(b[e]), fresh)) if N else act
            nodes = nodes if nodes.size or not N else np.zeros(1, np.int64)   # (no node read: a stand-in)
            new_mask = ~np.isin(nodes, act)
            nzw = self._system(q, a, e, b, None, nodes, new_mask, [carried], w == 0)
            yw, ynw, rows, it, conv, msg = _gauss_newton(nzw, y[a:e], yn[nodes], **opts)
            log.add(w, a, e, it, conv, msg)
            y[a:e] = yw
            yn[nodes] = ynw
            if w == nw - 1:
                cores_kept.append((carried, nodes, new_mask))
                release(nzw)
                break
            e2 = self._ahead(w + 2)                         # the next window's rows
            nxt = self._touched(int(b[c]), int(b[e2])) if N else None
            nxt_carried, in_graph, core_new = self._carry(nzw, yw, ynw, rows, c - a, int(b[c]) - int(b[a]),
                                                          nodes, new_mask, nxt)
            release(nzw)
            fresh[nodes[in_graph]] = False          # (the look-ahead's other nodes are in no message: still fresh)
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
            yc, ync, rows, it, conv, msg = _gauss_newton(nzc, y[a:e], yn[nodes], **back_opts)
            capped = [m for m in msg if m.startswith("not converged after")]    # (the cap is not a failure)
            msg = [m for m in msg if m not in capped]
            log.add(w, a, e, it, conv or (bool(capped) and not msg), msg, "backward")
            cov, nvar, err = self.b._marginals_of(nzc, yc, ync, rows, range(c - a))
            log.error(w, err)
            ij = [q.i_north, q.i_east]
            var[a:c], pos[a:c] = np.einsum("kii->ki", cov), cov[:, ij][:, :, ij]
            y[a:e], yn[nodes] = yc, ync
            node_mean[nodes], node_var[nodes] = ync, nvar          # (the earliest core holding a node writes last)
            if w:
                back = self._back(nzc, yc, ync, rows, carried, nodes, new_mask)
            release(nzc)
        self._marg = (var, pos, node_var, log.errors())
        self._node_mean, self._node_var = node_mean, node_var
        rows = self.b._gravity_eval(nz, y, yn)
        return y, yn, rows, log.iterations, log.converged, log.messages

    def _ahead(self, w: int) -> int:
        """The end of a forward window whose look-ahead starts at core w's first epoch: LOOKAHEAD of core w."""
        c = self.cores
        if w >= c.size - 1:
            return int(c[-1])
        return int(c[w] + np.ceil(LOOKAHEAD * (c[w + 1] - c[w])))

    def _touched(self, m0: int, m1: int) -> np.ndarray:
        """The nodes the rows m0:m1 read (global ids, increasing)."""
        return np.unique(self._ids[m0:m1][self._inside[m0:m1]])

    def _ancestral(self, m0: int, m1: int, fresh: np.ndarray) -> np.ndarray:
        """The nodes the rows m0:m1 read and their Vecchia ancestors no core has held yet (`fresh`): the new
        nodes' exact factors (the conditionals on the read nodes alone failed GTSAM's Cholesky on most windows)."""
        t = self._touched(m0, m1)
        return closure(self._field, t, np.union1d(t, np.flatnonzero(fresh)))

    def _system(self, q, a, e, b, m_end, nodes, new_mask, messages, first_prior) -> "Window":
        """The `Window` of epochs a..e-1 (their rows up to m_end), nodes `nodes` (global; `new_mask`: those whose
        node-prior factors it holds) and the messages (None entries skipped; a forward one on the first epoch, a
        backward one on the last)."""
        field, loc = restricted(q.map_field, nodes, new_mask) if nodes.size else (None, None)
        at = [0, e - a - 1]
        msgs = [(m, at[i], loc[m.nodes] if m.nodes.size else np.zeros(0, np.int64))
                for i, m in enumerate(messages) if m is not None]
        return Window(sub_problem(q, a, e, b, m_end=m_end, field=field), np.flatnonzero(new_mask), msgs, first_prior)

    def _carry(self, nzw: Window, yw, ynw, rows, C: int, mc: int, nodes, new_mask, need):
        """The filtered prior at the window's core end (its epoch C: the marginal of the carried prior and the
        core's factors there), the window's nodes (local ids) in the core's graph, and those of them whose
        node-prior factors are in the core."""
        q = nzw.p
        core_rows = self.b._Rows(rows.r[:mc], rows.a[:mc], rows.inside[:mc], rows.ids[:mc], rows.an[:mc])
        keep_l, in_graph, new_core = (np.zeros(0, np.int64),) * 3
        new_l = np.flatnonzero(new_mask)
        if q.map_field is not None and nodes.size:
            touched = np.unique(core_rows.ids[core_rows.inside])
            new_core = closure(q.map_field, np.intersect1d(touched, new_l), new_l)
            in_graph = np.union1d(np.flatnonzero(~new_mask), np.union1d(touched, new_core))
            par = self._field_parents(need)
            keep_l = in_graph[np.isin(nodes[in_graph], np.union1d(need, par))]
        msgs = [(m, 0, l) for m, _, l in nzw.messages]
        nzc = Window(sub_problem(q, 0, C + 1, nzw.bounds, m_end=mc, field=q.map_field), new_core, msgs,
                      not nzw.messages)
        g = self.b._final_graph(nzc, yw[:C + 1], ynw, core_rows)
        release(nzc)
        return Message(*marginal_factor(g, C, nzc.node_keys[keep_l], q.n_states), nodes[keep_l]), in_graph, new_core

    def _back(self, nzc: Window, yc, ync, rows, carried, nodes, new_mask) -> Message:
        """The backward message to the previous core: the marginal on this core's first epoch and its carried
        nodes of this core's factors and the backward message at its end (not the forward one)."""
        msgs = [(m, at, l) for m, at, l in nzc.messages if m is not carried]
        nzb = Window(nzc.p, nzc.new, msgs, False)
        g = self.b._final_graph(nzb, yc, ync, rows)
        release(nzb)
        have = g.keys()
        loc = np.flatnonzero(~new_mask)
        loc = np.array([i for i in loc if have.count(int(nzb.node_keys[i]))], dtype=np.int64)
        A, bb = marginal_factor(g, 0, nzb.node_keys[loc], nzb.p.n_states)
        return Message(A, bb, nodes[loc])

    def _field_parents(self, ids) -> np.ndarray:
        """The Vecchia parents (global ids) of the global nodes `ids`."""
        if ids is None or not ids.size:
            return np.zeros(0, np.int64)
        par = self._parents[ids]
        return np.unique(par[par >= 0])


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
