"""The evaluation's memory on a windowed mission: the marginals read from a Bayes tree (`graph.tree_marginals`, used
by the windowed smoothing bound on every window, the whole bound and the batch) hold a clique's joint covariance
only until its children have read it, not every clique's at once; and the windowed bound's elimination order keeps
a window with a turn from carrying every node read on both legs in its separators.

A day's window of the 30-day racetrack has ~1440 cliques whose separators carry hundreds of map-error nodes: their
joints all held at once were the evaluation's +3.3 GiB step (docs/long_missions.md, "Memory and cost"). The test's
system has the same shape in small: a chain of epochs that all read the same nodes, so that every clique's separator
is the next epoch and every node."""

from __future__ import annotations

import tracemalloc

import gtsam
import numpy as np

from rapins_grav.estimation import pcrb_windowed as pw
from rapins_grav.estimation.graph import linear_factors, tree_marginals
from rapins_grav.estimation.pcrb import _checked_rows
from rapins_grav.estimation.windows import Message, marginal_factor

from test_pcrb_windowed import _rows  # noqa: E402
from test_windowed_batch import _spatial_problem  # noqa: E402

D = 5          # an epoch's dimension
M = 120        # the nodes every epoch reads


def _chain(K: int, seed: int = 0):
    """The graph of K epochs (dimension D, a random transition between neighbours, a prior on the first) reading the
    same M nodes (dimension 1, unit priors) through two random rows each, its Bayes tree in the order epochs then
    nodes, and the dense information matrix (keys in that order)."""
    rng = np.random.default_rng(seed)
    nodes = list(range(K, K + M))
    rows = [([0], [np.eye(D)], np.zeros(D))] + [([i], [np.eye(1)], np.zeros(1)) for i in nodes]
    for k in range(K):
        if k:
            rows.append(([k - 1, k], [rng.normal(size=(D, D)), np.eye(D)], np.zeros(D)))
        rows.append(([k] + nodes, [rng.normal(size=(2, D))] + [rng.normal(size=(2, 1)) for _ in nodes], np.zeros(2)))
    zero = gtsam.Values()
    for k in range(K):
        zero.insert(k, np.zeros(D))
    for i in nodes:
        zero.insert(i, np.zeros(1))
    order = gtsam.Ordering()
    for k in range(K + M):
        order.push_back(k)
    g = linear_factors(rows, zero)
    A = np.zeros((sum(len(b) for _, _, b in rows), K * D + M))
    r = 0
    for keys, blocks, b in rows:
        for k, blk in zip(keys, blocks):
            c = k * D if k < K else K * D + (k - K)
            A[r:r + blk.shape[0], c:c + blk.shape[1]] = blk
        r += b.size
    return g.eliminateMultifrontal(order), A.T @ A


def _dim(K):
    return lambda k: D if k < K else 1


def _peak_bytes(bt, K) -> tuple[int, dict]:
    """The peak of the Python allocations (numpy included) of `tree_marginals` on the epochs, bytes, and its result."""
    tracemalloc.start()
    try:
        m = tree_marginals(bt, range(K), _dim(K))
        return tracemalloc.get_traced_memory()[1], m
    finally:
        tracemalloc.stop()


def test_the_marginals_are_those_of_the_inverse_information():
    """Every epoch's and node's marginal against the dense inverse of the information matrix (the chain of 30
    epochs): the top-down pass that frees joints computes the same thing."""
    K = 30
    bt, info = _chain(K, seed=3)
    m = tree_marginals(bt, range(K), _dim(K))
    cov = np.linalg.inv(info)
    for k in range(K):
        np.testing.assert_allclose(m[k], cov[k * D:(k + 1) * D, k * D:(k + 1) * D], rtol=1e-7, atol=1e-12)
    for i in range(M):                               # the nodes: the root clique's frontals, on the epochs' way
        c = K * D + i
        np.testing.assert_allclose(m[K + i], cov[c:c + 1, c:c + 1], rtol=1e-7)


def test_the_peak_does_not_grow_by_a_joint_per_clique():
    """From 100 to 200 epochs the peak of the Python allocations grows by less than 10 % of the 100 added cliques'
    joint covariances ((2 D + M)^2 float64 each: 13.5 MB in all). Holding every joint (as before) grows it by all of
    them (measured: 28 -> 56 MB at 100 -> 200 epochs); freeing each after its children grows it by the per-clique
    key lists (~0.5 MB) only."""
    joint = (2 * D + M) ** 2 * 8
    bt, _ = _chain(5)
    _peak_bytes(bt, 5)                               # (first-call allocations out of the measurement)
    peaks = []
    for K in (100, 200):
        bt, _ = _chain(K)
        pk, m = _peak_bytes(bt, K)
        assert len(m) == K + M
        peaks.append(pk)
    assert peaks[1] - peaks[0] < 0.1 * 100 * joint, peaks
    assert peaks[1] < 0.1 * 200 * joint, peaks       # nor a joint per clique at 200 epochs (5.3 % measured)


def test_the_returned_blocks_hold_no_joint():
    """Each returned block owns its memory (or is the joint of a childless clique, no larger than its frontals):
    a view into a clique's joint would keep the whole joint alive as long as the result."""
    K = 40
    bt, _ = _chain(K)
    m = tree_marginals(bt, range(K), _dim(K))
    held = sum(v.base.nbytes for v in m.values() if v.base is not None)
    assert held <= 2 * sum(v.nbytes for v in m.values()), held


def _widest_separator(bt, order) -> int:
    """The widest separator of a Bayes tree (its cliques reached through the keys of `order`), unknowns."""
    widest = 0
    for i in range(order.size()):
        S = bt[order.at(i)].conditional().S()
        widest = max(widest, S.shape[1] if S.size else 0)
    return widest


def test_a_turn_within_a_window_does_not_widen_the_bound_s_cliques_with_the_window():
    """The windowed smoothing bound's window that holds a turn (a line there and back, 3 windows, the turn in the
    middle one): its nodes are read on both legs, and the elimination order (`pcrb_windowed._ordering`) must not keep
    them all in the separators of the epochs between their two reads. From 4/3 h to 16/3 h windows (four times the
    nodes between the reads) the widest separator of that window's Bayes tree grows 43 -> 50 unknowns (measured);
    in the time order (each node after its last use) it grew 46 -> 93, as the QR workspace did on the 30-day
    racetrack's turn windows. Asserted: less than 1.4 x."""
    widest = []
    for K, window_h in ((240, 4.0 / 3.0), (960, 16.0 / 3.0)):
        p = _spatial_problem(1, K=K, revisit=True)
        H, ids, hn = _rows(p)
        ws = pw._Windows(p, _checked_rows(p, H), ids, hn, window_h)
        assert ws.nw == 3
        g, nz, nodes, loc = ws.system(0, [None])
        keep = ws.carried_at(int(ws.cores[1]))
        fwd = Message(*marginal_factor(g, nz.p.n_epochs - 1, nz.node_keys[loc[keep]], p.n_states), keep)
        g, nz, nodes, loc = ws.system(1, [fwd])            # the turn's window, with everything before it
        order = pw._ordering(g)
        widest.append(_widest_separator(pw._eliminate(g, order), order))
    assert widest[1] < 1.4 * widest[0], widest
