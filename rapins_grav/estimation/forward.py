"""A covariance-form Kalman recursion over a FusionProblem's epoch states and the map-error nodes met so far.

One implementation serves three purposes, each feeding it whitened linear gravity rows (row / sigma):
  * the filtering PCRB (rows at the true track, no residuals);
  * the consistency monitor's innovations nu and their variances S (rows at an estimate, with its residuals):
    a smoother in information form gives no cheap innovation variance (a joint marginal of an epoch and its 16
    stencil nodes from ISAM2 costs 2.5 ms), a covariance-form filter has it for free;
  * (through the monitor) the online solution's adaptation.

Nodes join when a row first touches them, with their Vecchia conditional on the parents already in (on all the
nodes in, the sparse prior says a node depends on its parents only; a parent that never joined is left out and the
conditional recomputed on the rest). Untouched nodes never enter, so the state stays as small as the track's
stencils need. Units: the state in normalized units (x / s, `state_scale`), nodes in mGal.
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.estimation.problem import FusionProblem, state_scale


class ForwardFilter:
    """x_{k+1} = Phi_k x_k + w_k; rows z~ = a . x + an . n + v, v ~ N(0, 1) (whitened). Mean and covariance of
    (x_k, nodes in) given the rows so far.

    The covariance is kept as P = P0 - U diag(d) U^T with up to RANK pending rank-1 updates (U's columns are the
    gains P h of the rows since the last flush): a row costs O(m (nnz + RANK)) for its m live states and nodes, and
    every RANK rows one matrix product folds U into P0 (BLAS-3) instead of an O(m^2) rank-1 pass per row (the nodes
    met so far grow with the track: on a 72 h transit m reaches ~1,200 and the rank-1 passes took 40 % of the run);
    below DENSE_BELOW live states each row is folded in at once.
    The same arithmetic as the dense form up to rounding (the products are grouped differently, ~1e-15 relative)."""

    RANK = 32
    DENSE_BELOW = 400   # a smaller live block folds each row in at once (the pending products cost more there)
    CAPACITY = 512      # node columns allocated at first (then doubled as needed): memory follows the live block

    def __init__(self, problem: FusionProblem, x0: np.ndarray | None = None):
        p = problem
        self.p = p
        self.s = state_scale(p)
        s = self.s
        self.n = p.n_states
        self._phi = self._q = None                        # the whole (K-1, n, n) arrays, only if asked for
        self.f = p.map_field
        cap = self.n + min(p.n_nodes, self.CAPACITY)      # the buffers grow (doubling) as nodes join
        self._P = np.zeros((cap, cap))
        self._P[:self.n, :self.n] = p.prior_cov / np.outer(s, s)
        self._U = np.zeros((cap, self.RANK))              # pending gains (rows >= m are zero for every column)
        self._d = np.zeros(self.RANK)                     # their weights 1 / S
        self._r = 0                                       # pending count
        self.x = np.zeros(cap)
        self.x[:self.n] = (p.prior_mean if x0 is None else x0) / s
        self.m = self.n                                   # live block [:m]
        self.col = -np.ones(p.n_nodes, dtype=np.int64)    # column of each node; -1 never joined, -2 retired
        self.kept_mean = np.zeros(p.n_nodes)              # a retired node's marginal when it retired (normalized
        self.kept_var = np.zeros(p.n_nodes)               #   state units: mGal, mGal^2)
        self.reentries = 0
        self.k = 0
        self._states = np.arange(self.n)
        self._dead = []                                   # retired columns not yet compacted

    @property
    def phi(self) -> np.ndarray:
        """Normalized transitions S^-1 Phi_k S, (K-1, n, n) (made on first use; `predict` makes one epoch's at a
        time, so a long mission holds no second copy of the problem's transitions). Settable."""
        if self._phi is None:
            s = self.s
            self._phi = self.p.transition * s[None, None, :] / s[None, :, None]
        return self._phi

    @phi.setter
    def phi(self, value):
        self._phi = value

    @property
    def q(self) -> np.ndarray:
        """Normalized process covariances, (K-1, n, n), as `phi`. Settable."""
        if self._q is None:
            s = self.s
            self._q = self.p.process_cov / (s[None, :, None] * s[None, None, :])
        return self._q

    @q.setter
    def q(self, value):
        self._q = value

    def transition(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(S^-1 Phi_k S, S^-1 Q_k S^-1) of epoch k -> k+1 (normalized), the same numbers as the rows of `phi` and
        `q`, computed for this epoch alone unless those arrays exist."""
        s = self.s
        phi = self._phi[k] if self._phi is not None else self.p.transition[k] * s[None, :] / s[:, None]
        q = self._q[k] if self._q is not None else self.p.process_cov[k] / (s[:, None] * s[None, :])
        return phi, q

    def flush(self):
        """Fold the pending updates into P0."""
        r, m = self._r, self.m
        if r:
            u = self._U[:m, :r]
            self._P[:m, :m] -= (u * self._d[:r]) @ u.T
            self._r = 0

    @property
    def P(self) -> np.ndarray:
        """The covariance buffer, live block [:m, :m] (pending updates folded in first)."""
        self.flush()
        return self._P

    def _cols(self, cols: np.ndarray) -> np.ndarray:
        """Columns `cols` of the live covariance, (m, len(cols))."""
        m, r = self.m, self._r
        out = self._P[:m, cols]
        if r:
            out -= self._U[:m, :r] @ (self._U[cols, :r] * self._d[:r]).T
        return out

    def node_var(self, c: int) -> float:
        """Variance of the live state or node in column c."""
        r = self._r
        u = self._U[c, :r]
        return float(self._P[c, c] - u @ (self._d[:r] * u))

    def predict(self):
        """Advance one epoch (k -> k+1)."""
        n, m, r = self.n, self.m, self._r
        phi, q = self.transition(self.k)
        P = self._P
        P[:n, :m] = phi @ P[:n, :m]
        P[:m, :n] = P[:m, :n] @ phi.T
        P[:n, :n] += q
        if r:
            self._U[:n, :r] = phi @ self._U[:n, :r]
        self.x[:n] = phi @ self.x[:n]
        self.k += 1

    def add_nodes(self, ids: np.ndarray):
        """Nodes `ids` join if not in yet (in the field's creation order), with their Vecchia conditional (prior
        mean zero)."""
        c = self.col[ids]
        if c.size == 0 or c.min() >= 0:                   # every node in already (most rows)
            return
        f = self.f
        back = np.unique(ids[c == -2])
        if back.size:
            self._reenter(back)
        new = np.unique(ids[c == -1])
        if not new.size:
            return
        self._reserve(self.m + new.size)
        for i in new[np.argsort(f.first_index[new], kind="stable")]:
            i = int(i)
            ok = f.parents[i] >= 0
            par, coef, sd = f.parents[i][ok], f.coef[i][ok], float(f.cond_sd_mgal[i])
            if par.size and not np.all(self.col[par] >= 0):   # (a retired parent: no later child, see retire)
                par = par[self.col[par] >= 0]
                coef, sd = conditional(f, i, par)
            m = self.m
            cols = self.col[par]
            pb = self._cols(cols) @ coef
            self._P[:m, m] = pb
            self._P[m, :m] = pb
            self._P[m, m] = float(coef @ pb[cols]) + sd * sd
            self._U[m, :] = 0.0
            self.x[m] = float(coef @ self.x[cols])
            self.col[i] = m
            self.m += 1

    def update(self, a: np.ndarray, ids: np.ndarray, an: np.ndarray, resid: float | None = None
               ) -> tuple[float, float]:
        """One whitened row in absolute form, z~ = a . x + an . n + v (rows linearized at a point x_l carry
        z~ = (z - h(x_l)) / sigma + a . x_l), on the epoch state (a (n,)) and the nodes `ids` (an (S,); S = 0
        without map-error nodes). Returns (innovation nu~ = z~ - a . x_pred, its variance S~); nu~ is NaN without
        z~ (`resid`)."""
        m, n, r = self.m, self.n, self._r
        # (a node twice in a row, as the zero rows off the nodes: its entries add up, as they should)
        idx = np.concatenate([self._states, self.col[ids]])
        hv = np.concatenate([np.asarray(a, dtype=float), an])
        ph = hv @ self._P[idx, :m]             # (rows: P0 is symmetric up to rounding)
        if r:
            u = self._U[:m, :r]
            ph -= u @ (self._d[:r] * (hv @ self._U[idx, :r]))
        s = float(hv @ ph[idx]) + 1.0
        nu = float("nan")
        if resid is not None:
            nu = float(resid - hv @ self.x[idx])
            self.x[:m] += ph * (nu / s)
        self._U[:m, r] = ph
        self._d[r] = 1.0 / s
        self._r = r + 1
        if self._r == self.RANK or self.m < self.DENSE_BELOW:
            self.flush()
        return nu, s

    def _reserve(self, m_needed: int):
        """Room for `m_needed` live columns: the buffers doubled (their live part copied) when full, and the retired
        columns compacted first."""
        cap = self._P.shape[0]
        if m_needed <= cap:
            return
        if self._dead:
            m_needed -= len(self._dead)
            self._compact()
            if m_needed <= cap:
                return
        new_cap = max(2 * cap, m_needed)
        m = self.m
        P = np.zeros((new_cap, new_cap))
        P[:m, :m] = self._P[:m, :m]
        U = np.zeros((new_cap, self.RANK))
        U[:m] = self._U[:m]
        x = np.zeros(new_cap)
        x[:m] = self.x[:m]
        self._P, self._U, self.x = P, U, x

    def _reenter(self, ids: np.ndarray):
        """Retired nodes `ids` touched again re-enter with the marginal they had when they retired as an independent
        prior (their correlation with the rest at that time is not kept: the fixed-lag smoother's approximation for
        a node that comes back after its lag, docs/fusion.md)."""
        self._reserve(self.m + ids.size)
        for i in ids:
            m = self.m
            self._P[:m, m] = 0.0
            self._P[m, :m] = 0.0
            self._P[m, m] = self.kept_var[i]
            self._U[m, :] = 0.0
            self.x[m] = self.kept_mean[i]
            self.col[i] = m
            self.m += 1
        self.reentries += int(ids.size)

    def retire(self, ids: np.ndarray):
        """Nodes `ids` leave the state, their marginal (mean, variance) kept (`kept_mean`, `kept_var`). Dropping a
        node's row and column is its exact marginalization in covariance form, so the rest is unchanged; the block
        is compacted once a quarter of it (at least 64 nodes) is retired, which keeps the state as small as the live
        stencils and costs linear in mission length on a transit. Exact when no later row touches them and no later
        node is conditioned on them (`retirement`); a retired node touched again re-enters with its kept marginal
        (`add_nodes`)."""
        ids = np.asarray(ids)[self.col[ids] >= 0]
        if not ids.size:
            return
        cols = self.col[ids]
        self.kept_mean[ids] = self.x[cols]
        self.kept_var[ids] = [self.node_var(int(c)) for c in cols]
        self.col[ids] = -2                                # retired (re-enters only through `_reenter`)
        self._dead.extend(int(c) for c in cols)
        if len(self._dead) < max(64, (self.m - self.n) // 4):
            return
        self._compact()

    def _compact(self):
        """Drop the retired columns from the live block."""
        self.flush()
        m = self.m
        keep = np.ones(m, dtype=bool)
        keep[self._dead] = False
        kk = np.flatnonzero(keep)
        m2 = kk.size
        self._P[:m2, :m2] = self._P[np.ix_(kk, kk)]
        self.x[:m2] = self.x[kk]
        new = -np.ones(m, dtype=np.int64)
        new[kk] = np.arange(m2)
        live = self.col >= 0
        self.col[live] = new[self.col[live]]
        self.m = m2
        self._dead = []

    @property
    def P_x(self) -> np.ndarray:
        """Covariance of the epoch state (n, n), a new array."""
        n, r = self.n, self._r
        out = self._P[:n, :n].copy()
        if r:
            u = self._U[:n, :r]
            out -= (u * self._d[:r]) @ u.T
        return out


def conditional(f, i: int, par: np.ndarray):
    """Vecchia conditional of node i given the subset `par` of earlier nodes under the field's prior covariance
    (scaled per node for a nonstationary prior, `map_field.with_node_scale`).

    Parameters
    ----------
    f : estimation.map_field.MapErrorField
    i : int
        The node.
    par : np.ndarray int
        The nodes it is conditioned on.

    Returns
    -------
    (coefficients (len(par),), conditional sigma mGal)
    """
    from rapins_grav.estimation.map_field import scaled_conditional

    ne, cov = f.node_ne_m, f.prior_cov
    c0 = float(cov(0.0))
    d_pp = np.hypot(*(ne[par][:, None, :] - ne[par][None, :, :]).transpose(2, 0, 1))
    c_pk = cov(np.hypot(*(ne[par] - ne[i]).T))
    b = np.linalg.solve(cov(d_pp) + 1e-10 * c0 * np.eye(par.size), c_pk)
    return scaled_conditional(f, i, par, b, math.sqrt(max(c0 - float(c_pk @ b), 1e-12 * c0)))


def retirement(f, ids: np.ndarray, fed: np.ndarray, bounds: np.ndarray) -> list:
    """Per epoch, the nodes a ForwardFilter can retire after that epoch's rows: those no later row touches and on
    which no node joining later is conditioned (a node joins at the first row touching it).

    Parameters
    ----------
    f : estimation.map_field.MapErrorField or None
        None (no map-error nodes): nothing retires.
    ids : np.ndarray (M, S) int
        The rows' stencil nodes (S = 0 without nodes).
    fed : np.ndarray (M,) bool
        The rows the filter is fed, in order.
    bounds : np.ndarray (K + 1,)
        Epoch k holds rows bounds[k]:bounds[k+1].

    Returns
    -------
    list of K int arrays
    """
    K = bounds.size - 1
    if f is None or not np.any(fed):
        return [np.zeros(0, dtype=np.int64)] * K
    rows = np.flatnonzero(fed)
    flat = ids[rows].ravel()
    rr = np.repeat(rows, ids.shape[1])
    first = np.full(f.n_nodes, np.iinfo(np.int64).max)
    last = np.full(f.n_nodes, -1)
    np.minimum.at(first, flat, rr)
    np.maximum.at(last, flat, rr)
    joined = np.flatnonzero(last >= 0)
    par = f.parents[joined]
    ok = par >= 0
    np.maximum.at(last, par[ok], np.broadcast_to(first[joined][:, None], par.shape)[ok])
    ep = np.searchsorted(bounds, last[joined], side="right") - 1       # the epoch of the last use
    order = np.argsort(ep, kind="stable")
    cut = np.searchsorted(ep[order], np.arange(K + 1))
    return [joined[order[cut[k]:cut[k + 1]]] for k in range(K)]


def filtered_covariance(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray,
                        states=None) -> np.ndarray:
    """Filtered covariance (K, n, n) in state units^2 for rows H (M, n) and H_n (M, S) on `node_ids` (M, S; S = 0
    without map-error nodes), mGal per unit; the rows are whitened by the problem's meas_sigma_mgal here.
    `states`: only the block of these state indices, (K, d, d), is kept (the same numbers as that block of the
    whole)."""
    p = problem
    ff = ForwardFilter(p)
    a = H * ff.s[None, :] / p.meas_sigma_mgal[:, None]
    an = H_n / p.meas_sigma_mgal[:, None]
    bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1))
    sel = np.arange(p.n_states) if states is None else np.asarray(states, dtype=np.int64)
    out = np.empty((p.n_epochs, sel.size, sel.size))
    retire = retirement(p.map_field, np.asarray(node_ids), np.ones(p.n_meas, dtype=bool), bounds)
    for k in range(p.n_epochs):
        if k:
            ff.predict()
        for j in range(bounds[k], bounds[k + 1]):
            ff.add_nodes(node_ids[j])
            ff.update(a[j], node_ids[j], an[j])
        out[k] = ff.P_x if states is None else ff.P_x[np.ix_(sel, sel)]
        ff.retire(retire[k])
    out *= np.outer(ff.s[sel], ff.s[sel])[None]     # (in place: no second (K, n, n) array)
    return out
