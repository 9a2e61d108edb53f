"""The smoothing PCRB of the spatial model over a long mission, in windows: memory bounded by one window.

The bound's system is linear (its rows are the Jacobian at the TRUE track, `pcrb.pcrb_smoother_spatial`), so the
forward/backward messages of the windowed batch (`estimation.windowed_batch`) give it without iterations: the
epochs are cut into windows of ``window_h``; the forward sweep carries, from each window to the next, the marginal
on the boundary epoch (the next window's first) and the live nodes of the mission's prior and of every factor before
the boundary; the backward sweep solves each window with the forward message at its first epoch and the backward
message (the marginal of every factor after the boundary) at its last, and reads its epochs' marginals from GTSAM's
Bayes tree. Memory is one window's system and one message per boundary.

Map-error nodes (`node_lives`). A node is *used* at the epochs of the rows that read it and at the creation of each
node it is a parent of; a node enters the window of its first use with its Vecchia factor (its parents, used at the
same epoch, are in that window), and nodes no row reads and no read node descends from are left out (their factors
integrate to one: the marginal of a Vecchia prior on an ancestral set is the product of its members' factors).
Without revisits this is the whole system: the windowed bound equals `pcrb_smoother_spatial` to rounding. A node
whose next use is more than one window after the last one is retired (marginalized out of the carried message) and
created afresh at its next use, from its prior conditional on the parents present (`windows.restricted`):
its loop closure is lost, as in the windowed batch (docs/long_missions.md measures the difference).
"""

from __future__ import annotations

import numpy as np

from rapins_grav.estimation.graph import linear_factors, tree_marginals
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.estimation.windows import Message, Window, core_starts, marginal_factor, restricted, sub_problem


def node_lives(f, ids: np.ndarray, meas_epoch: np.ndarray, gap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lives of the map-error nodes the rows need: maximal runs of a node's uses with no gap above `gap` epochs.

    Parameters
    ----------
    f : MapErrorField
    ids : np.ndarray (M, S) of int
        The nodes each row reads.
    meas_epoch : np.ndarray (M,) of int
        Each row's epoch.
    gap : int
        The longest gap between two uses of one life, epochs.

    Returns
    -------
    node, start, end : np.ndarray (L,) of int
        Per life its node and its first and last use (epochs), sorted by node then start.
    """
    N = f.n_nodes
    node = ids.ravel().astype(np.int64)
    ep = np.repeat(np.asarray(meas_epoch, dtype=np.int64), ids.shape[1])
    first = np.full(N, np.iinfo(np.int64).max)
    np.minimum.at(first, node, ep)
    par = f.parents
    for k in range(N - 1, -1, -1):               # a parent is needed when its child is first: parents are earlier
        if first[k] < np.iinfo(np.int64).max:
            pk = par[k][par[k] >= 0]
            first[pk] = np.minimum(first[pk], first[k])
    need = np.flatnonzero(first < np.iinfo(np.int64).max)
    child, slot = np.nonzero(par[need] >= 0)
    node = np.concatenate([node, need, par[need][child, slot]])
    ep = np.concatenate([ep, first[need], first[need][child]])
    order = np.lexsort((ep, node))
    node, ep = node[order], ep[order]
    brk = np.ones(node.size, dtype=bool)              # a life starts at a node's first use or after a long gap
    brk[1:] = (node[1:] != node[:-1]) | (ep[1:] - ep[:-1] > gap)
    starts = np.flatnonzero(brk)
    ends = np.append(starts[1:], node.size) - 1
    return node[starts], ep[starts], ep[ends]


class _Windows:
    """The bound's windows over a problem: cores of `window_h`, the nodes' lives, each window's linear system."""

    def __init__(self, p: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, window_h: float):
        self.p, self.H, self.ids, self.H_n = p, H, node_ids, H_n
        self.bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1))
        self.cores = core_starts(p.epoch_time_s, window_h * 3600.0)
        self.nw = self.cores.size - 1
        gap = int(np.searchsorted(p.epoch_time_s, p.epoch_time_s[0] + window_h * 3600.0))
        self.life_node, self.life_a, self.life_e = node_lives(p.map_field, node_ids, p.meas_epoch, gap)

    def carried_at(self, c: int) -> np.ndarray:
        """The nodes of a life spanning the boundary c (used before it and at or after it), increasing."""
        return np.unique(self.life_node[(self.life_a < c) & (self.life_e >= c)])

    def alive(self, a: int, e: int):
        """(the nodes of a life overlapping epochs a..e-1, increasing; whether each is new there: not carried in)."""
        nodes = np.unique(self.life_node[(self.life_a < e) & (self.life_e >= a)])
        return nodes, ~np.isin(nodes, self.carried_at(a))

    def system(self, w: int, messages):
        """Window w's graph (epochs a..c, its rows, its new nodes' factors, the messages: None entries skipped, a
        forward one on the first epoch, a backward one on the last), its Window, its nodes and their local ids."""
        p, b, f = self.p, self.bounds, self.p.map_field
        a, c = int(self.cores[w]), int(self.cores[w + 1])
        e = c + 1 if w < self.nw - 1 else c
        nodes, new = self.alive(a, c)
        field, loc = restricted(f, nodes, new) if nodes.size else (None, np.zeros(f.n_nodes, np.int64))
        at = [0, e - a - 1]
        msgs = [(m, at[i], loc[m.nodes]) for i, m in enumerate(messages) if m is not None]
        nz = Window(sub_problem(p, a, e, b, m_end=int(b[c]), field=field), np.flatnonzero(new), msgs, w == 0)
        g = nz.base_graph()
        js = np.arange(b[a], b[c])
        aw = self.H[js] * nz.s[None, :] / p.meas_sigma_mgal[js, None]
        an = self.H_n[js] * nz.s_node / p.meas_sigma_mgal[js, None]
        keys = nz.node_keys[loc[self.ids[js]]] if nodes.size else np.zeros((js.size, 0), np.int64)
        rows = [([int(p.meas_epoch[j]) - a] + [int(k) for k in keys[i]],
                 [aw[i][None, :]] + [np.array([[v]]) for v in an[i]], np.zeros(1)) for i, j in enumerate(js)]
        if rows:
            g.push_back(linear_factors(rows, nz.zero_values()))
        return g, nz, nodes, loc


def pcrb_smoother_windowed(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, *,
                           window_h: float, states=None) -> np.ndarray:
    """Smoothing PCRB of the spatial model by forward and backward messages over windows of `window_h`.

    Parameters
    ----------
    problem, H, node_ids, H_n
        As in `pcrb.pcrb_smoother_spatial` (the problem with map-error nodes, its rows at the true track).
    window_h : float
        The window, h (> 0).
    states : sequence of int, optional
        The block of the states returned (default: all n).

    Returns
    -------
    np.ndarray (K, d, d)
        The bound at every epoch (d = n, or len(states)), state units squared.
    """
    from rapins_grav.estimation.pcrb import _checked_rows, _states

    p = problem
    K, n = p.n_epochs, p.n_states
    sel = _states(states, n)
    ws = _Windows(p, _checked_rows(p, H), node_ids, H_n, window_h)
    cores, nw = ws.cores, ws.nw
    fwd = [None]
    for w in range(nw - 1):                     # forward: the message at each boundary from all before it
        g, nz, nodes, loc = ws.system(w, [fwd[-1]])
        keep = ws.carried_at(int(cores[w + 1]))
        fwd.append(Message(*marginal_factor(g, nz.p.n_epochs - 1, nz.node_keys[loc[keep]], n), keep))
    out = np.empty((K,) + ((n, n) if sel is None else (sel.size, sel.size)))
    back = None
    for w in range(nw - 1, -1, -1):             # backward: each window with both messages, its marginals
        a, c = int(cores[w]), int(cores[w + 1])
        g, nz, nodes, loc = ws.system(w, [fwd[w], back])
        scale, Kw = np.outer(nz.s, nz.s), nz.p.n_epochs
        bt = _eliminate(g, _ordering(g))
        m = tree_marginals(bt, list(range(c - a)), lambda k: n if k < Kw else 1)
        for k in range(c - a):
            cov = m[k] * scale
            out[a + k] = cov if sel is None else cov[np.ix_(sel, sel)]
        del bt, m
        if w:                                   # the message to window w-1: this window's factors and `back`
            g, nz, nodes, loc = ws.system(w, [None, back])
            have = g.keys()
            keep = np.array([i for i in fwd[w].nodes if have.count(int(nz.node_keys[loc[i]]))], dtype=np.int64)
            back = Message(*marginal_factor(g, 0, nz.node_keys[loc[keep]], n), keep)
        fwd[w] = None
    return out


def _ordering(g):
    """The elimination order of a window's system: GTSAM's COLAMD of its graph. (An order in time, each node after
    its last use in the window, is the natural one for a chain, but where the track turns within a window it keeps
    every node read on both legs in the separators of the epochs between the two reads: wide cliques, a Cholesky
    that finds the system indeterminate and a QR that holds a window-sized workspace; docs/long_missions.md.)"""
    import gtsam

    return gtsam.Ordering.ColamdGaussianFactorGraph(g)


def _eliminate(g, order):
    """The Bayes tree of `g` in `order`, by GTSAM's default factorization, by QR where it finds it indeterminate."""
    import gtsam

    try:
        return g.eliminateMultifrontal(order)
    except RuntimeError:
        return g.eliminateMultifrontal(order, gtsam.EliminateQR)
