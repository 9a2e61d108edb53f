"""The posterior of the map-error nodes: what a smoother learned about the map error e = map - truth at the nodes.

Both solvers estimate the nodes n (mGal, `estimation.map_field`) with the epoch states. Their posterior is a
Gaussian N(mean, cov) over the nodes:

  * batch smoother: the smoothed node means and the joint marginal covariance of the node keys in the final (IRLS-
    weighted) linear system, from GTSAM's ``Marginals.jointMarginalCovariance`` (the epoch states marginalized),
    or where its Cholesky factorization fails by QR throughout (`schur_covariance`); with more than
    `MAX_JOINT_NODES` nodes only the per-node marginals (a diagonal covariance, ``joint=False``);
  * online (fixed-lag) smoother: each node's mean when it leaves the window or at the end; the covariance of the
    nodes the rows touched is the final joint covariance of the covariance-form filter fed the same rows (the nodes
    are static states, so the filter's covariance after the last row is their posterior given every row); a node no
    row touched (the corridor's margin) is the prior's conditional on the touched ones (`extend_by_prior`).

Units: mGal for the means, mGal^2 for the covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_JOINT_NODES = 6000      # a joint (N, N) covariance is 8 N^2 bytes: 0.29 GB at this size


@dataclass(frozen=True)
class NodePosterior:
    """Gaussian posterior of the map-error nodes (node order of the field).

    Attributes
    ----------
    mean_mgal : ndarray (N,)
        Posterior mean of the map error at the nodes, mGal.
    cov_mgal2 : ndarray (N, N)
        Its covariance, mGal^2 (diagonal when ``joint`` is False).
    joint : bool
        True when ``cov_mgal2`` is the joint covariance, False when only the per-node marginals are known.
    source : str
        How it was computed (for the file's attributes).
    """

    mean_mgal: np.ndarray
    cov_mgal2: np.ndarray
    joint: bool
    source: str

    @property
    def sd_mgal(self) -> np.ndarray:
        """Marginal standard deviation of each node, mGal."""
        return np.sqrt(np.clip(np.diag(self.cov_mgal2), 0.0, None))


def joint_from_graph(graph, node_keys, scale_mgal: float, mean_mgal: np.ndarray, sd_mgal: np.ndarray
                     ) -> NodePosterior:
    """The batch smoother's node posterior from its final linear system: the joint marginal covariance of the
    node keys by ``gtsam.Marginals``, by `schur_covariance` where GTSAM's Cholesky fails; beyond MAX_JOINT_NODES
    nodes, or if both fail, the per-node marginals.

    Parameters
    ----------
    graph : gtsam.GaussianFactorGraph
        The final linear system in normalized unknowns.
    node_keys : array_like of int
        The nodes' GTSAM keys, in node order.
    scale_mgal : float
        The nodes' normalization, mGal (a normalized node times it is mGal).
    mean_mgal, sd_mgal : np.ndarray (N,)
        The smoothed node means and per-node marginal sigmas, mGal.

    Returns
    -------
    NodePosterior
    """
    keys = [int(k) for k in node_keys]
    mean = np.asarray(mean_mgal, dtype=float)
    diag = NodePosterior(mean, np.diag(np.asarray(sd_mgal, dtype=float) ** 2), False,
                         "batch smoother: per-node marginals")
    if not keys or len(keys) > MAX_JOINT_NODES:
        return diag
    try:
        cov, source = _joint_marginal(graph, keys), "batch smoother: joint marginal covariance (GTSAM)"
    except RuntimeError:        # GTSAM's Cholesky pivots: "indeterminant linear system"
        try:
            cov = schur_covariance(graph, keys)
        except (RuntimeError, np.linalg.LinAlgError):
            return diag
        source = "batch smoother: joint marginal covariance (QR: GTSAM on the epoch states, numpy on the nodes)"
    return NodePosterior(mean, 0.5 * (cov + cov.T) * scale_mgal ** 2, True, source)


def _joint_marginal(graph, keys) -> np.ndarray:
    """GTSAM's joint marginal covariance of `keys` (dimension 1 each) in `graph`, its unknowns' units squared."""
    import gtsam

    marg = gtsam.Marginals(graph, graph.optimize())
    return np.asarray(marg.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix())


def schur_covariance(graph, keys) -> np.ndarray:
    """The joint marginal covariance of `keys` by QR throughout: every other variable eliminated by GTSAM's QR (COLAMD
    order), then the square-root information R of the remaining graph on the keys by numpy's QR, and
    cov = R^-1 R^-T by triangular solves.

    GTSAM's Marginals factorizes the whole system by Cholesky on the normal equations, which square its condition
    number; its pivots can fail there ("indeterminant linear system", at a node's key) where QR does not. The
    batch's own elimination falls back to QR in that case; Marginals cannot.

    Parameters
    ----------
    graph : gtsam.GaussianFactorGraph
        The linear system, in its own (normalized) unknowns.
    keys : list of int
        The variables kept, each of dimension 1 (the map-error nodes), in the order wanted.

    Returns
    -------
    np.ndarray (len(keys), len(keys))
        Their covariance, in the unknowns' units squared; LinAlgError if R is singular.
    """
    import gtsam
    from scipy.linalg import solve_triangular

    kept = set(int(k) for k in keys)
    other = [int(k) for k in gtsam.KeyVector(graph.keys()) if int(k) not in kept]
    rest = graph.eliminatePartialMultifrontal(other, gtsam.EliminateQR)[1] if other else graph
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(int(k))
    a = np.asarray(rest.jacobian(order)[0])
    r = np.linalg.qr(a, mode="r")
    if a.shape[0] < len(keys) or not np.all(np.abs(np.diag(r)) > 0):
        raise np.linalg.LinAlgError("the nodes' square-root information is singular")
    r_inv = solve_triangular(r, np.eye(len(keys)))
    return r_inv @ r_inv.T


def extend_by_prior(field, joined: np.ndarray, mean_j: np.ndarray, cov_j: np.ndarray, source: str
                    ) -> NodePosterior:
    """The posterior of every node of a field from that of some nodes, the others conditioned on them through the
    field's sparse prior. Beyond MAX_JOINT_NODES nodes the others keep their prior sigma and no correlation
    (``joint=False``).

    Notes: with C the prior's implied covariance, B = C_uj C_jj^-1, mean_u = B mean_j,
    cov_uu = C_uu - B C_ju + B cov_jj B^T, cov_uj = B cov_jj (exact when no row touches the others).

    Parameters
    ----------
    field : estimation.map_field.MapErrorField
    joined : np.ndarray (J,) of int
        The nodes whose posterior is known.
    mean_j : np.ndarray (J,)
        Their posterior mean, mGal.
    cov_j : np.ndarray (J, J)
        Their posterior covariance, mGal^2.
    source : str
        How it was computed (`NodePosterior.source`).

    Returns
    -------
    NodePosterior
        Over all N nodes of the field, in node order.
    """
    from rapins_grav.estimation.map_field import implied_covariance

    n = field.n_nodes
    joined = np.asarray(joined, dtype=np.int64)
    other = np.setdiff1d(np.arange(n), joined)
    mean = np.zeros(n)
    mean[joined] = mean_j
    if n > MAX_JOINT_NODES:
        var = np.full(n, field.prior_cov.sigma_mgal ** 2) * (1.0 if field.scale is None else field.scale ** 2)
        var[joined] = np.diag(cov_j)
        return NodePosterior(mean, np.diag(var), False, source + "; nodes no row touched: their prior sigma")
    cov = np.zeros((n, n))
    cov[np.ix_(joined, joined)] = cov_j
    if other.size:
        c = implied_covariance(field)
        if joined.size:
            b = np.linalg.solve(c[np.ix_(joined, joined)], c[np.ix_(joined, other)]).T      # (U, J)
            mean[other] = b @ mean_j
            cu = c[np.ix_(other, other)] - b @ c[np.ix_(joined, other)] + b @ cov_j @ b.T
            cov[np.ix_(other, joined)] = b @ cov_j
            cov[np.ix_(joined, other)] = cov[np.ix_(other, joined)].T
        else:
            cu = c[np.ix_(other, other)]
        cov[np.ix_(other, other)] = cu
    return NodePosterior(mean, 0.5 * (cov + cov.T), True, source)
