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
    (x_k, nodes in) given the rows so far."""

    def __init__(self, problem: FusionProblem, x0: np.ndarray | None = None):
        p = problem
        self.p = p
        self.s = state_scale(p)
        s = self.s
        self.n = p.n_states
        self.phi = p.transition * s[None, None, :] / s[None, :, None]
        self.q = p.process_cov / (s[None, :, None] * s[None, None, :])
        self.f = p.map_field
        n_max = self.n + (self.f.n_nodes if self.f is not None else 0)
        self.P = np.zeros((n_max, n_max))
        self.P[:self.n, :self.n] = p.prior_cov / np.outer(s, s)
        self.x = np.zeros(n_max)
        self.x[:self.n] = (p.prior_mean if x0 is None else x0) / s
        self.m = self.n                                   # live block [:m]
        self.col = -np.ones(self.f.n_nodes if self.f is not None else 0, dtype=np.int64)
        self.k = 0

    def predict(self):
        """Advance one epoch (k -> k+1)."""
        n, m = self.n, self.m
        phi, q = self.phi[self.k], self.q[self.k]
        P = self.P
        P[:n, :m] = phi @ P[:n, :m]
        P[:m, :n] = P[:m, :n] @ phi.T
        P[:n, :n] += q
        self.x[:n] = phi @ self.x[:n]
        self.k += 1

    def add_nodes(self, ids: np.ndarray):
        """Nodes `ids` join if not in yet (in the field's creation order), with their Vecchia conditional (prior
        mean zero)."""
        f = self.f
        new = np.unique(ids[self.col[ids] < 0])
        for i in new[np.argsort(f.first_index[new], kind="stable")]:
            i = int(i)
            ok = f.parents[i] >= 0
            par, coef, sd = f.parents[i][ok], f.coef[i][ok], float(f.cond_sd_mgal[i])
            if par.size and not np.all(self.col[par] >= 0):
                par = par[self.col[par] >= 0]
                coef, sd = conditional(f, i, par)
            m = self.m
            cols = self.col[par]
            pb = self.P[:m, cols] @ coef
            self.P[:m, m] = pb
            self.P[m, :m] = pb
            self.P[m, m] = float(coef @ pb[cols]) + sd * sd
            self.x[m] = float(coef @ self.x[cols])
            self.col[i] = m
            self.m += 1

    def update(self, a: np.ndarray, ids: np.ndarray | None, an: np.ndarray | None, resid: float | None = None
               ) -> tuple[float, float]:
        """One whitened row in absolute form, z~ = a . x + an . n + v (rows linearized at a point x_l carry
        z~ = (z - h(x_l)) / sigma + a . x_l). Returns (innovation nu~ = z~ - a . x_pred, its variance S~); nu~ is
        NaN without z~ (`resid`)."""
        m = self.m
        h = np.zeros(m)
        h[:self.n] = a
        if ids is not None:
            h[self.col[ids]] += an
        P = self.P[:m, :m]
        ph = P @ h
        s = float(h @ ph) + 1.0
        nu = float("nan")
        if resid is not None:
            nu = float(resid - h @ self.x[:m])
            self.x[:m] += ph * (nu / s)
        P -= np.outer(ph, ph) / s
        return nu, s

    @property
    def P_x(self) -> np.ndarray:
        return self.P[:self.n, :self.n]


def conditional(f, i: int, par: np.ndarray):
    """Vecchia conditional of node i given the subset `par` of earlier nodes under the field's prior covariance:
    (coefficients, sigma in mGal)."""
    ne, cov = f.node_ne_m, f.prior_cov
    c0 = float(cov(0.0))
    d_pp = np.hypot(*(ne[par][:, None, :] - ne[par][None, :, :]).transpose(2, 0, 1))
    c_pk = cov(np.hypot(*(ne[par] - ne[i]).T))
    b = np.linalg.solve(cov(d_pp) + 1e-10 * c0 * np.eye(par.size), c_pk)
    return b, math.sqrt(max(c0 - float(c_pk @ b), 1e-12 * c0))


def filtered_covariance(problem: FusionProblem, H: np.ndarray, node_ids=None, H_n=None) -> np.ndarray:
    """Filtered covariance (K, n, n) in state units^2 for rows H (M, n) (and H_n (M, S) on `node_ids`), mGal per
    unit; the rows are whitened by the problem's meas_sigma_mgal here."""
    p = problem
    ff = ForwardFilter(p)
    a = H * ff.s[None, :] / p.meas_sigma_mgal[:, None]
    an = None if H_n is None else H_n / p.meas_sigma_mgal[:, None]
    bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1))
    out = np.empty((p.n_epochs, p.n_states, p.n_states))
    for k in range(p.n_epochs):
        if k:
            ff.predict()
        for j in range(bounds[k], bounds[k + 1]):
            if node_ids is not None:
                ff.add_nodes(node_ids[j])
            ff.update(a[j], None if node_ids is None else node_ids[j], None if an is None else an[j])
        out[k] = ff.P_x
    return out * np.outer(ff.s, ff.s)[None]
