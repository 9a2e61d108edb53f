"""Posterior Cramer-Rao bounds of the fusion model, and the NEES consistency statistic.

The bound uses the measurement Jacobian rows H_j at the TRUE track (the caller samples the map gradient there:
H_j = c_j with -d_dnorth added on i_north and -d_deast on i_east). For the linear-Gaussian state model the Fisher
information of the measurement at epoch k is sum_j H_j^T H_j / sigma_j^2; evaluating the gradient at the truth
instead of taking its expectation over the posterior is the usual approximation (exact for a linear map). The
robust kernel is ignored: the bound is for the Gaussian measurement noise of the model.

Both recursions run in covariance form (which equals the information recursion J_{k+1} = (Q_k + Phi_k J_k^{-1}
Phi_k^T)^{-1} + I_{k+1}) so that a singular Q_k needs no special care, in the normalized unknowns x / s, one epoch
at a time; the smoother is checkpointed (`pcrb_smoother`), so neither keeps an array of K covariances beyond its
result, and `states=` makes the result a block (the horizontal 2 x 2 the callers read). With map-error nodes the
bounds are `pcrb_filter_spatial` (`estimation.forward`) and `pcrb_smoother_spatial` (GTSAM's Bayes tree).
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, state_scale


def _spd_inv(a: np.ndarray) -> np.ndarray:
    a = 0.5 * (a + np.swapaxes(a, -1, -2))
    out = np.linalg.inv(a)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def _checked_rows(p: FusionProblem, H) -> np.ndarray:
    """H (M, n) as a float array, refused (InputError) unless of the problem's shape and finite."""
    H = np.asarray(H, dtype=float)
    if H.shape != (p.n_meas, p.n_states):
        raise InputError(f"H must have shape ({p.n_meas}, {p.n_states}) (one Jacobian row per measurement), "
                         f"got {H.shape}.", key="H")
    if not np.all(np.isfinite(H)):
        raise InputError("H must be finite (is the true track inside the map?).", key="H")
    return H


class _Chain:
    """The covariance-form recursion over the epoch states in normalized units, one epoch at a time: nothing of size
    (K, n, n) is kept (the transition and process noise are normalized per epoch, the information per epoch summed
    from its rows). The arithmetic is that of the whole-array form (the same products, the rows' information added
    in row order), so a recomputed epoch is bit-identical to its first computation."""

    def __init__(self, p: FusionProblem, H: np.ndarray):
        self.p = p
        self.s = s = state_scale(p)
        self.hw = (_checked_rows(p, H) / p.meas_sigma_mgal[:, None]) * s[None, :]
        self.order = np.argsort(p.meas_epoch, kind="stable")
        self.bounds = np.searchsorted(p.meas_epoch[self.order], np.arange(p.n_epochs + 1))
        self.n_epochs = p.n_epochs

    def info(self, k: int) -> np.ndarray:
        """The measurements' information at epoch k, (n, n) normalized."""
        n = self.p.n_states
        acc = np.zeros((n, n))
        for j in self.order[self.bounds[k]:self.bounds[k + 1]]:
            acc += np.outer(self.hw[j], self.hw[j])
        return acc

    def phi(self, k: int) -> np.ndarray:
        """Normalized transition of epoch k -> k + 1."""
        s = self.s
        return self.p.transition[k] * s[None, :] / s[:, None]

    def first(self) -> np.ndarray:
        """The filtered covariance of epoch 0."""
        s = self.s
        return _spd_inv(_spd_inv(self.p.prior_cov / np.outer(s, s)) + self.info(0))

    def predict(self, pf: np.ndarray, k: int) -> np.ndarray:
        """The predicted covariance of epoch k + 1 from the filtered one of epoch k."""
        s = self.s
        phi = self.phi(k)
        return phi @ pf @ phi.T + self.p.process_cov[k] / (s[:, None] * s[None, :])

    def step(self, pf: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(predicted, filtered) covariance of epoch k + 1 from the filtered one of epoch k."""
        pp = self.predict(pf, k)
        return pp, _spd_inv(_spd_inv(pp) + self.info(k + 1))

    def unscaled(self, cov: np.ndarray, states) -> np.ndarray:
        """A normalized covariance in state units squared, the `states` block only (all with None)."""
        out = cov * np.outer(self.s, self.s)
        return out if states is None else out[np.ix_(states, states)]


def _block_size(states, n: int) -> int:
    return n if states is None else len(states)


def _states(states, n: int):
    if states is None:
        return None
    idx = np.asarray(states, dtype=np.int64).ravel()
    if idx.size == 0 or idx.min() < 0 or idx.max() >= n:
        raise InputError(f"states must be indices of the problem's {n} states, got {states!r}.", key="states")
    return idx


def pcrb_filter(problem: FusionProblem, H: np.ndarray, *, states=None) -> np.ndarray:
    """Filtering PCRB: the covariance bound J_k^{-1} at each epoch given the measurements up to it.

    Memory O(K d^2 + M n): one epoch's covariance at a time.

    Parameters
    ----------
    problem : FusionProblem
        Without map-error nodes (with them: `pcrb_filter_spatial`; `estimation.map_error` chooses).
    H : np.ndarray (M, n)
        Jacobian rows at the true track, mGal per state unit.
    states : sequence of int, optional
        Return only this block of the states (e.g. `INS.horizontal`); default all n.

    Returns
    -------
    np.ndarray (K, d, d)
        State units squared (m^2 on the position states); d = n, or len(states).
    """
    ch = _Chain(problem, H)
    n = problem.n_states
    sel = _states(states, n)
    out = np.empty((problem.n_epochs, _block_size(sel, n), _block_size(sel, n)))
    pf = ch.first()
    out[0] = ch.unscaled(pf, sel)
    for k in range(problem.n_epochs - 1):
        pf = ch.step(pf, k)[1]
        out[k + 1] = ch.unscaled(pf, sel)
    return out


def checkpoint_interval(n_epochs: int) -> int:
    """Epochs per window of the checkpointed smoother: ceil(sqrt(K)), which minimizes checkpoints + one window."""
    return max(1, math.isqrt(max(n_epochs - 1, 0)) + 1)


def pcrb_smoother(problem: FusionProblem, H: np.ndarray, *, states=None, window: int | None = None) -> np.ndarray:
    """Smoothing PCRB: the diagonal blocks of the inverse of the full block-tridiagonal information matrix (all
    measurements of the mission), by the Rauch-Tung-Striebel backward recursion.

    Checkpointed: the forward pass keeps the filtered covariance at the first epoch of every window of `window`
    epochs only; the backward sweep recomputes each window's forward pass from its checkpoint (bit-identical to the
    first pass) and runs the RTS recursion through it. Memory O((K / W + W) n^2 + K d^2), about twice the forward
    pass's arithmetic; exactly the numbers of the unwindowed recursion.

    Parameters
    ----------
    problem, H
        As in `pcrb_filter`.
    states : sequence of int, optional
        Return only this block of the states; default all n.
    window : int, optional
        Epochs per window (default `checkpoint_interval(K)`; K: no recomputation, the full recursion's memory).

    Returns
    -------
    np.ndarray (K, d, d)
        State units squared; d = n, or len(states).
    """
    ch = _Chain(problem, H)
    K, n = problem.n_epochs, problem.n_states
    sel = _states(states, n)
    w = checkpoint_interval(K) if window is None else int(window)
    if w < 1:
        raise InputError(f"window must be at least 1 epoch, got {window!r}.", key="window")
    checkpoints = {}
    pf = ch.first()
    for k in range(K):
        if k % w == 0:
            checkpoints[k] = pf
        if k < K - 1:
            pf = ch.step(pf, k)[1]
    out = np.empty((K, _block_size(sel, n), _block_size(sel, n)))
    ps_next = None
    for a in range(((K - 1) // w) * w, -1, -w):
        e = min(a + w, K)
        pfs, pps = [checkpoints.pop(a)], [None]
        for k in range(a, e - 1):               # the window's forward pass again, from its checkpoint
            pp, pf = ch.step(pfs[-1], k)
            pps.append(pp)
            pfs.append(pf)
        pps.append(ch.predict(pfs[-1], e - 1) if e < K else None)    # the link to the next window
        for k in range(e - 1, a - 1, -1):
            i = k - a
            if k == K - 1:
                ps = pfs[i]
            else:
                g = np.linalg.solve(pps[i + 1], ch.phi(k) @ pfs[i]).T    # P_f Phi^T P_pred^-1 (P_pred symmetric)
                ps = pfs[i] + g @ (ps_next - pps[i + 1]) @ g.T
                ps = 0.5 * (ps + ps.T)
            out[k] = ch.unscaled(ps, sel)
            ps_next = ps
    return out


def nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared e^T P^{-1} e per epoch; its expectation is d for a consistent estimator.

    Parameters
    ----------
    err : np.ndarray (K, d)
        Estimate - truth (e.g. the 2-D position error, m).
    cov : np.ndarray (K, d, d)
        The estimator's covariance, in err's units squared.

    Returns
    -------
    np.ndarray (K,), dimensionless.
    """
    err = np.asarray(err, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if err.ndim != 2 or cov.shape != err.shape + (err.shape[1],):
        raise InputError(f"nees needs err (K, d) and cov (K, d, d), got {err.shape} and {cov.shape}.", key="cov")
    return np.einsum("ki,ki->k", err, np.linalg.solve(cov, err[..., None])[..., 0])


# ----------------------------------------------------------------------------------------------------------------
# the spatial model: bounds over the epoch states and the map-error nodes


def pcrb_smoother_spatial(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, *,
                          states=None) -> np.ndarray:
    """Smoothing PCRB of the spatial model (epoch states and map-error nodes, all measurements): the marginal
    covariances of the linear information system, from GTSAM's Bayes tree.

    Parameters
    ----------
    problem : FusionProblem
        With map-error nodes.
    H : np.ndarray (M, n)
        Rows on the epoch states at the true track, mGal per state unit.
    node_ids : np.ndarray (M, S) int
        The stencil nodes of each row.
    H_n : np.ndarray (M, S)
        The rows on them, mGal per mGal.
    states : sequence of int, optional
        Return only this block of the states; default all n.

    Returns
    -------
    np.ndarray (K, d, d)
        State units squared; d = n, or len(states).
    """
    import gtsam

    from rapins_grav.estimation.graph import Normalized, linear_factors, tree_marginals

    p = problem
    nz = Normalized(p)
    g = nz.base_graph()
    a = H * nz.s[None, :] / p.meas_sigma_mgal[:, None]
    an = H_n * nz.s_node / p.meas_sigma_mgal[:, None]
    rows = [([int(p.meas_epoch[j])] + [int(nz.node_keys[i]) for i in node_ids[j]],
             [a[j][None, :]] + [np.array([[v]]) for v in an[j]], np.zeros(1)) for j in range(p.n_meas)]
    g.push_back(linear_factors(rows, nz.zero_values()))
    order = gtsam.Ordering.ColamdGaussianFactorGraph(g)
    try:
        bt = g.eliminateMultifrontal(order)
    except RuntimeError:       # GTSAM's default (Cholesky) found it indeterminate: QR
        bt = g.eliminateMultifrontal(order, gtsam.EliminateQR)
    K, n = p.n_epochs, p.n_states
    sel = _states(states, n)
    m = tree_marginals(bt, list(range(K)), lambda k: n if k < K else 1)
    scale = np.outer(nz.s, nz.s)
    if sel is None:
        return np.array([m[k] for k in range(K)]) * scale[None]
    return np.array([(m[k] * scale)[np.ix_(sel, sel)] for k in range(K)])


def pcrb_filter_spatial(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, *,
                        states=None) -> np.ndarray:
    """Filtering PCRB of the spatial model: the covariance-form recursion over the epoch states and the nodes met
    so far (`estimation.forward`).

    Parameters
    ----------
    problem, H, node_ids, H_n
        The problem with map-error nodes and its rows at the true track, as in `pcrb_smoother_spatial`.
    states : sequence of int, optional
        Return only this block of the states; default all n.

    Returns
    -------
    np.ndarray (K, d, d)
        The bound at each epoch given the measurements up to it, state units squared; d = n, or len(states).
    """
    from rapins_grav.estimation.forward import filtered_covariance

    sel = _states(states, problem.n_states)
    cov = filtered_covariance(problem, H, node_ids, H_n)
    return cov if sel is None else cov[:, sel][:, :, sel]
