"""The building blocks of the windowed solvers (`estimation.windowed_batch`, `estimation.pcrb_windowed`): the
threshold above which a mission is solved in windows, its cores, a window's system with Gaussian messages from the
rest of the mission (`Window`, `Message`), the window's field of map-error nodes (`restricted`), and the marginal of
a system on a boundary as a square-root factor (`marginal_factor`). docs/long_missions.md gives the design."""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np

from rapins_grav.estimation.forward import conditional
from rapins_grav.estimation.graph import Normalized, linear_factors
from rapins_grav.estimation.problem import FusionProblem

WINDOW_H = 24.0             # the default window, h (`batch.BATCH_WINDOW_H`, fusion.batch_window_h)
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
class Message:
    """A Gaussian factor 0.5 |A [y_k; n_nodes] - b|^2 on one epoch state (first n columns) and the global nodes
    `nodes` (one column each, in this order), normalized units: the filtered prior carried forward to a window's
    first epoch, or the information of the rest of the mission carried backward to a core's last epoch."""

    A: np.ndarray
    b: np.ndarray
    nodes: np.ndarray


class Window(Normalized):
    """One window's (or core's) system: `Normalized` of its sub-problem with Gaussian messages from the rest of the
    mission in place of the prior on its first epoch (unless `first_prior`: the mission's first window), and the
    node-prior factors of its new nodes only (a carried node's prior is in a message; its conditional sigma in the
    window's field is infinite, so its own node-prior cost is zero).

    Parameters
    ----------
    p : FusionProblem
        The sub-problem (`sub_problem`), its field restricted to the window's nodes (`restricted`).
    new : np.ndarray of int
        The window's nodes (local ids) whose node-prior factors it holds.
    messages : sequence of (Message, int, np.ndarray)
        Each message, the local epoch it is on and the local ids of its nodes.
    first_prior : bool
        Whether the mission's prior is on the first epoch.
    """

    qr = False          # Cholesky found this window's system indeterminate: QR (`factorization`)

    def __init__(self, p: FusionProblem, new: np.ndarray, messages=(), first_prior: bool = True):
        super().__init__(p)
        self.new = new
        self.messages = list(messages)
        if not first_prior:
            self.wp = np.zeros_like(self.wp)         # (a zero factor: the first epoch's prior is a message)

    def factorization(self, call):
        """`call` (``graph.optimize`` or ``eliminateMultifrontal``, given the map-error model's ordering and
        optionally a factorization) that, once GTSAM's default (Cholesky) factorization has found this window's
        system indeterminate, factorizes by QR at once: the model's fall-back (`map_error`) to QR after a failed
        Cholesky, without repeating the failed Cholesky at every Gauss-Newton iteration of the window (the same
        numbers).

        Parameters
        ----------
        call : callable
            ``call(ordering[, eliminate])``.

        Returns
        -------
        callable
            The same signature.
        """
        def factorized(order, *how):
            if not how and self.qr:
                return call(order, gtsam.EliminateQR)
            try:
                return call(order, *how)
            except RuntimeError:
                self.qr = self.qr or not how
                raise
        return factorized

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


def restricted(f, nodes: np.ndarray, new_mask: np.ndarray):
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


def sub_problem(q: FusionProblem, a: int, e: int, bounds: np.ndarray, m_end: int | None = None, field=None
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


def closure(f, seed: np.ndarray, pool: np.ndarray) -> np.ndarray:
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


def marginal_factor(g: gtsam.GaussianFactorGraph, epoch_key: int, node_keys, n: int):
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


def release(nz: Window) -> None:
    """Free a finished window's cached gravity-row factors (`map_error.SpatialMapError.batch_factors`,
    `graph.RowFactors`): their callbacks refer back to the object that holds their C++ graph, a cycle through C++
    that Python's collector cannot see, so each window's rows would stay in memory to the end of the mission."""
    rf = getattr(nz, "_row_factors", None)
    if rf is not None:
        rf[1].graph = None
        nz._row_factors = None
