"""The forward filter beside the windowed batch (`estimation.windowed_batch`): the covariance-form filter
(`forward.ForwardFilter`) that reads each epoch's transition when it reaches it and retires a node after a window
without a read, taking it in again from its prior when a row reads it later (a revisit: the loop closure is lost, as
in the windowed batch; docs/long_missions.md)."""

from __future__ import annotations

import numpy as np

from rapins_grav.estimation.forward import ForwardFilter
from rapins_grav.estimation.problem import FusionProblem


def lives(f, ids: np.ndarray, fed: np.ndarray, bounds: np.ndarray, gap: int) -> list:
    """`forward.retirement` for the forward filter beside the windowed batch: per epoch, the nodes to retire after
    it. A node leaves after a row reads it when no row reads it again within `gap` epochs (one window), as the
    windowed batch retires it, and joins again from the prior when a later row reads it (`RevisitFilter`): the filter's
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


class RevisitFilter(ForwardFilter):
    """A `ForwardFilter` whose retired nodes may join again (from their prior conditional on the live nodes, as a
    new node): the windowed batch's revisits."""

    def retire(self, ids: np.ndarray):
        ids = np.asarray(ids)
        super().retire(ids)
        self.col[ids[self.col[ids] == -2]] = -1


def lazy_filter(p: FusionProblem) -> ForwardFilter:
    """The forward filter beside the windowed batch: a `RevisitFilter` over `p` (`ForwardFilter` reads each epoch's
    normalized transition when it reaches it, so it holds no (K-1, n, n) copy)."""
    return RevisitFilter(p)
