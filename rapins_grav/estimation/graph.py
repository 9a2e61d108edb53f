"""The factor graph of a FusionProblem in normalized unknowns, shared by the batch and the fixed-lag smoothers.

Unknowns: the epoch states y_k = x_k / s (s: each state's prior sigma, so that rad, m, m/s and mGal states have
comparable magnitudes in the factorization), GTSAM keys 0..K-1; with a map field, the nodes y_n = n / sigma_map,
keys K..K+N-1 (dimension 1). Factors: the prior on y_0, one linear process factor per epoch [Phi_k, -I] whitened by
Q_k, the nodes' Vecchia prior, and one robust scalar gravity factor per measurement.

GTSAM's Python constructors of `JacobianFactor` take at most three keys, while a gravity row of the spatial model
touches its epoch and four nodes and a Vecchia factor up to 13 nodes. `linear_factors` builds such factors by
linearizing `CustomFactor`s whose callbacks only return precomputed rows, at a zero `Values` (so the factor is in
absolute form A y - b): one C++ pass, no Python work per variable (docs/gtsam.md gives its cost).
"""

from __future__ import annotations

import functools

import gtsam
import numpy as np

from rapins_grav.estimation.problem import FusionProblem, state_scale, whitening


class Normalized:
    """The problem in normalized unknowns: whitened linear factors, per-epoch measurement slices, node keys."""

    def __init__(self, p: FusionProblem):
        self.p = p
        self.s = state_scale(p)
        s = self.s
        K = p.n_epochs
        self.wp = whitening(p.prior_cov / np.outer(s, s))
        self.y0 = p.prior_mean / s
        self.bounds = np.searchsorted(p.meas_epoch, np.arange(K + 1))        # measurements of epoch k: b[k]:b[k+1]
        self.n_nodes = p.n_nodes
        self.s_node = p.node_scale_mgal
        self.node_keys = K + np.arange(self.n_nodes)
        self.ordering = gtsam.Ordering()
        for k in range(K + self.n_nodes):
            self.ordering.push_back(k)

    # the (K-1, n, n) arrays are made on first use: the fixed-lag smoother reads one epoch at a time (`epoch`)
    @functools.cached_property
    def phi(self) -> np.ndarray:
        """S^-1 Phi_k S, (K-1, n, n)."""
        s = self.s
        return self.p.transition * s[None, None, :] / s[None, :, None]

    @functools.cached_property
    def q(self) -> np.ndarray:
        """S^-1 Q_k S^-1, (K-1, n, n)."""
        s = self.s
        return self.p.process_cov / (s[None, :, None] * s[None, None, :])

    @functools.cached_property
    def wq(self) -> np.ndarray:
        """W_k with W_k^T W_k = (S^-1 Q_k S^-1)^-1, (K-1, n, n)."""
        return whitening(self.q) if self.p.n_epochs > 1 else np.zeros((0, self.p.n_states, self.p.n_states))

    EPOCH_CHUNK = 64    # `epoch` computes this many transitions at once (one batched eigh: the same bits)

    def epoch(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phi[k], q[k], wq[k]) of the transition k -> k+1: the rows of the whole arrays if they exist, else the
        same numbers computed for the EPOCH_CHUNK epochs from k on at once and kept until k leaves them (the fixed-
        lag smoother asks in order; memory stays one chunk)."""
        d = self.__dict__
        if "phi" in d and "q" in d and "wq" in d:
            return d["phi"][k], d["q"][k], d["wq"][k]
        c = getattr(self, "_chunk", None)
        if c is None or not (c[0] <= k < c[0] + len(c[1])):
            s = self.s
            sl = slice(k, min(k + self.EPOCH_CHUNK, self.p.n_epochs - 1))
            phi = d["phi"][sl] if "phi" in d else self.p.transition[sl] * s[None, None, :] / s[None, :, None]
            q = d["q"][sl] if "q" in d else self.p.process_cov[sl] / (s[None, :, None] * s[None, None, :])
            wq = d["wq"][sl] if "wq" in d else whitening(q)
            c = self._chunk = (k, phi, q, wq)
        i = k - c[0]
        return c[1][i], c[2][i], c[3][i]

    def base_graph(self) -> gtsam.GaussianFactorGraph:
        """Prior, process and (spatial model) node-prior factors in absolute form (linear: built once)."""
        n = self.p.n_states
        unit = gtsam.noiseModel.Unit.Create(n)
        g = gtsam.GaussianFactorGraph()
        g.add(gtsam.JacobianFactor(0, self.wp, self.wp @ self.y0, unit))
        a1 = -np.einsum("kij,kjl->kil", self.wq, self.phi)
        zero = np.zeros(n)
        for k in range(self.p.n_epochs - 1):
            g.add(gtsam.JacobianFactor(k, a1[k], k + 1, self.wq[k], zero, unit))
        if self.n_nodes:
            g.push_back(self.node_prior_graph())
        return g

    def node_prior_rows(self, ids=None):
        """The nodes' Vecchia prior as whitened rows (y_k - sum_i b_i y_P(i)) sigma / sqrt(d_k) ~ N(0, 1).

        Parameters
        ----------
        ids : iterable of int, optional
            The nodes (default: all).

        Returns
        -------
        list of (keys, blocks, b)
            One row per node for `linear_factors`: its GTSAM key and its parents', (1, 1) blocks, b = 0
            (normalized node units n / sigma_map).
        """
        f = self.p.map_field
        ids = range(self.n_nodes) if ids is None else ids
        rows = []
        for k in ids:
            par = f.parents[k]
            ok = par >= 0
            w = self.s_node / f.cond_sd_mgal[k]
            keys = [int(self.node_keys[k])] + [int(self.node_keys[i]) for i in par[ok]]
            blocks = [np.array([[w]])] + [np.array([[-c * w]]) for c in f.coef[k][ok]]
            rows.append((keys, blocks, np.zeros(1)))
        return rows

    def node_prior_graph(self) -> gtsam.GaussianFactorGraph:
        """The nodes' Vecchia prior factors (`node_prior_rows`) as a linear graph."""
        return linear_factors(self.node_prior_rows(), self.zero_values())

    def node_prior_cost(self, yn: np.ndarray) -> float:
        """Cost of the nodes' Vecchia prior, 0.5 sum r_k^2 with r_k = (y_k - sum_i b_i y_P(i)) sigma / sqrt(d_k).

        Parameters
        ----------
        yn : np.ndarray (N,)
            Normalized node values n / sigma_map (dimensionless).

        Returns
        -------
        float
            The cost (dimensionless).
        """
        f = self.p.map_field
        par = np.where(f.parents >= 0, f.parents, 0)
        mean = np.sum(np.where(f.parents >= 0, f.coef * yn[par], 0.0), axis=1)
        r = (yn - mean) * self.s_node / f.cond_sd_mgal
        return 0.5 * float(r @ r)

    def zero_values(self) -> gtsam.Values:
        """A Values with zeros for every key (the linearization point of `linear_factors`)."""
        if getattr(self, "_zero", None) is None:
            v = gtsam.Values()
            z = np.zeros(self.p.n_states)
            for k in range(self.p.n_epochs):
                v.insert(k, z)
            for k in self.node_keys:
                v.insert(int(k), np.zeros(1))
            self._zero = v
        return self._zero

    def linear_cost(self, y: np.ndarray) -> float:
        """Cost of the prior and process factors, 0.5 |W_p (y_0 - y0)|^2 + 0.5 sum_k |W_q,k (y_k+1 - Phi_k y_k)|^2.

        Parameters
        ----------
        y : np.ndarray (K, n)
            Normalized epoch states x_k / s (dimensionless).

        Returns
        -------
        float
            The cost (dimensionless).
        """
        r0 = self.wp @ (y[0] - self.y0)
        c = 0.5 * float(r0 @ r0)
        if len(y) > 1:
            d = y[1:] - np.einsum("kij,kj->ki", self.phi, y[:-1])
            r = np.einsum("kij,kj->ki", self.wq, d)
            c += 0.5 * float(np.sum(r * r))
        return c


def linear_factors(rows, zero: gtsam.Values) -> gtsam.GaussianFactorGraph:
    """JacobianFactors A y = b over any number of keys, with unit noise.

    Built by linearizing CustomFactors at zero, whose error there is -b (see the module docstring).

    Parameters
    ----------
    rows : iterable of (keys, blocks, b)
        Per factor: its GTSAM keys, one block (m, dim of the key) per key, and b (m,).
    zero : gtsam.Values
        Zeros for every key used (the linearization point).

    Returns
    -------
    gtsam.GaussianFactorGraph
        One factor per row, in order.
    """
    g = gtsam.NonlinearFactorGraph()
    for keys, blocks, b in rows:
        g.add(_row_factor(list(keys), blocks, np.asarray(b, dtype=float)))
    return g.linearize(zero)


def _row_factor(keys, blocks, b):
    minus_b = -b

    def error(this, values, jac):
        if jac is not None:
            for i, blk in enumerate(blocks):
                jac[i] = blk
        return minus_b

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(b.size), keys, error)


def tree_marginals(bt: gtsam.GaussianBayesTree, keys, dim_of) -> dict:
    """Marginal covariances of keys from a Bayes tree, by one top-down pass (docs/gtsam.md compares it with GTSAM's
    per-key marginalCovariance).

    Notes: a clique's conditional R x_F + S x_S = d gives Cov(F) = R^-1 R^-T + G Cov(S) G^T and
    Cov(F, S) = G Cov(S) with G = -R^-1 S; a clique's separator lies in its parent's variables. A clique's joint
    covariance (its frontals and separator) is kept only until its last child has read it, and the children are
    visited smallest subtree first, so that at most ~log2(cliques) joints are held at once (all of them at once
    would be cliques x (frontal + separator dimension)^2 float64, a window-sized amount on a long mission).

    Parameters
    ----------
    bt : gtsam.GaussianBayesTree
    keys : iterable of int
    dim_of : callable
        key -> the key's dimension.

    Returns
    -------
    dict
        {key: (d, d) covariance} for `keys` and every variable of the cliques on their way to the root, in the
        unknowns' (normalized) units squared.
    """
    cliques = _cliques(bt, keys, dim_of)
    children = {}
    for fk, (_, _, _, par) in cliques.items():
        children.setdefault(par, []).append(fk)
    size = _subtree_sizes(children)
    left = {fk: len(kids) for fk, kids in children.items() if fk is not None}   # children still to read a joint
    out, joint = {}, {}
    todo = sorted(children.get(None, []), key=lambda c: -size[c])
    while todo:
        fk = todo.pop()
        F, S, clique, par = cliques.pop(fk)
        cond = clique.conditional()
        R, Sm = cond.R(), (cond.S() if S else None)
        nr = R.shape[0]
        Rinv_T = _upper_solve(R, np.eye(nr)).T
        base = Rinv_T.T @ Rinv_T
        if S:
            pvars, pcov, poff = joint[par]
            idx = np.concatenate([np.arange(*poff[v]) for v in S])
            cs = pcov[np.ix_(idx, idx)]
            G = -_upper_solve(R, Sm)
            cfs = G @ cs
            cov = np.empty((nr + cs.shape[0],) * 2)
            cov[:nr, :nr] = base + cfs @ G.T
            cov[:nr, nr:] = cfs
            cov[nr:, :nr] = cfs.T
            cov[nr:, nr:] = cs
            variables = F + S
        else:
            cov, variables = base, F
        off, o = {}, 0
        for v in variables:
            off[v] = (o, o + dim_of(v))
            o += dim_of(v)
        for v in F:
            a, b = off[v]
            out[v] = cov[a:b, a:b].copy()      # (a copy: not a view that would keep the whole joint alive)
        kids = children.get(fk, [])
        if kids:
            joint[fk] = (variables, cov, off)
            todo.extend(sorted(kids, key=lambda c: -size[c]))     # the largest subtree last
        if par is not None:
            left[par] -= 1
            if not left[par]:
                del joint[par]
    return out


def _cliques(bt: gtsam.GaussianBayesTree, keys, dim_of) -> dict:
    """{first frontal key: (frontal keys, separator keys, the clique, its parent's first frontal key or None)} of the
    cliques of `keys` and of every clique on their way to the root (R and S are read when the clique is reached)."""
    cliques = {}
    for k in keys:
        c = bt[int(k)]
        while c is not None:
            cond = c.conditional()
            fk = cond.firstFrontalKey()
            if fk in cliques:
                break
            ks = list(cond.keys())
            nr = cond.R().shape[0]
            nf, d = 0, 0
            while d < nr:
                d += dim_of(ks[nf])
                nf += 1
            parent = None if c.isRoot() else c.parent()
            cliques[fk] = (ks[:nf], ks[nf:], c, None if parent is None else parent.conditional().firstFrontalKey())
            c = parent
    return cliques


def _subtree_sizes(children: dict) -> dict:
    """{clique: the number of cliques in its subtree} of a forest given as {parent (None: root): [children]}."""
    size, order, todo = {}, [], list(children.get(None, []))
    while todo:
        c = todo.pop()
        order.append(c)
        todo.extend(children.get(c, []))
    for c in reversed(order):
        size[c] = 1 + sum(size[k] for k in children.get(c, []))
    return size


def _upper_solve(R: np.ndarray, B: np.ndarray) -> np.ndarray:
    """R^-1 B for an upper triangular R: LAPACK's trtrs as `scipy.linalg.solve_triangular` calls it (the same
    arguments, so the same bits) without the per-call overhead of its input handling; raises as it does: ValueError
    for a non-finite input, numpy.linalg.LinAlgError for a singular R."""
    from scipy.linalg.lapack import dtrtrs

    if not (np.isfinite(R).all() and np.isfinite(B).all()):
        raise ValueError("array must not contain infs or NaNs")
    if R.flags.f_contiguous:
        x, info = dtrtrs(R, B, lower=False, trans=0)
    else:
        x, info = dtrtrs(R.T, B, lower=True, trans=1)
    if info > 0:
        raise np.linalg.LinAlgError(f"singular matrix: resolution failed at diagonal {info - 1}")
    return x


class RowFactors:
    """Scalar rows a_j . u = b_j on fixed keys (an epoch and its stencil nodes), relinearized by new numbers only.

    The JacobianFactors are built once (by `linear_factors`, at zero rows) and every `linearize` writes the new
    numbers into them in place through GTSAM's views of each factor's A and b (`JacobianFactor.getA`, `getb`): no
    Python callback and no GTSAM object is made per row and iteration, only one row copy per factor. The numbers
    are the same bits the CustomFactor route gives (its linearization copies the callback's blocks and negates
    -b; a unit noise model whitens nothing).

    Parameters
    ----------
    keys : list of list of int
        Each row's GTSAM keys (all rows of the same total dimension: an epoch and the same number of nodes).
    zero : gtsam.Values
        Zeros for every key (the linearization point; it fixes each key's dimension).
    """

    def __init__(self, keys: list, zero: gtsam.Values):
        self.keys = keys
        dim = {k: zero.atVector(k).size for k in set().union(*keys)}
        widths = {sum(map(dim.__getitem__, ks)) for ks in keys}
        if len(widths) > 1:
            raise ValueError(f"RowFactors: rows of different widths {sorted(widths)}")
        zero_block = {d: np.zeros((1, d)) for d in set(dim.values())}    # (only read: GTSAM copies them)
        rows = [(ks, [zero_block[dim[k]] for k in ks], np.zeros(1)) for ks in keys]
        self.graph = linear_factors(rows, zero)
        factors = [self.graph.at(j) for j in range(len(keys))]
        self._a = [f.getA() for f in factors]        # views into the factors' own storage
        self._b = [f.getb() for f in factors]

    def linearize(self, a: np.ndarray, b: np.ndarray) -> gtsam.GaussianFactorGraph:
        """The rows with new numbers, as linear factors in absolute form.

        Parameters
        ----------
        a : np.ndarray (M, C)
            Row j's Jacobian blocks on its keys side by side, in the order of its keys (normalized units).
        b : np.ndarray (M,)
            The right-hand sides.

        Returns
        -------
        gtsam.GaussianFactorGraph
            One JacobianFactor per row: this object's own factors, so the next call overwrites their numbers
            (eliminate or clone the graph before it).
        """
        for av, bv, row, bj in zip(self._a, self._b, a, b):
            av[0] = row
            bv[0] = bj
        return self.graph
