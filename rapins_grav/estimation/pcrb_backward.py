"""The filtering and smoothing PCRB of the spatial map-error model from one forward and one backward pass over the
epochs, without a factor graph: the epoch chain given the nodes, and the nodes' posterior.

For nodes theta (the map-error field, normalized by its prior sigma) the model is linear-Gaussian: given theta the
epoch states form a Markov chain whose rows are y_j = a_j . x_k(j) + an_j . theta + v_j. Then exactly (the law of
total covariance)

    Cov(x_k | rows up to k) = C_k + A_k Sigma_k A_k^T,        Cov(x_k | all rows) = C^s_k + A^s_k Sigma A^s_k^T,

with C_k, C^s_k the filtered and the Rauch-Tung-Striebel smoothed covariance of the chain given theta (the same
for every theta), A_k, A^s_k = d E[x_k | theta, rows] / d theta (n x T) the filtered and smoothed mean's
sensitivity to the T nodes the rows touch (an untouched node moves no epoch state), and Sigma_k, Sigma the nodes'
posterior covariance given the rows up to k and all rows. The forward pass is the chain's covariance-form Kalman
recursion with the sensitivity carried along (predict A <- Phi A; a row A <- A - g c^T, c = a A + an its row on
theta, g the gain); by the prediction-error decomposition each row adds c c^T / s to theta's information (s the
innovation variance), so Sigma_k follows by one rank-1 update per row from the prior's block on the touched
nodes. The backward pass is the RTS recursion C^s_k = C_k + G_k (C^s_{k+1} - C^p_{k+1}) G_k^T and, for
D_k = A^s_k - A_k, D_k = G_k (D_{k+1} + dA_{k+1}), where dA_{k+1} = -sum g c^T is the rows' update of A at epoch
k + 1: the smoother reuses the filter's row updates, its Sigma and the rows `states` of A_k, and recomputes only
the chain's n x n covariances, from checkpoints every W epochs (as `pcrb.pcrb_smoother`), or none where the
forward pass could keep them all (`CHAIN_VALUES_MAX`).

Cost: O(K n^2 T + M T^2) arithmetic and O(N^2 + (M + K d) T) memory (and 2 K n^2 values for the kept chain, at
most `CHAIN_VALUES_MAX`) for K epochs, n states (d of them returned),
M rows and N nodes of which T touched, against the live-node filter of `pcrb.pcrb_filter_spatial` and the sparse
elimination of `pcrb.pcrb_smoother_spatial` (GTSAM's Bayes tree and its marginals, Python work per clique), whose
costs grow with K alone. `bounds` takes this pass where the dense blocks are small (`DENSE_NODES_MAX`,
`DENSE_VALUES_MAX`) and those beyond. The smoothing bounds are the same; the live-node filter lets a node that
leaves its live block and is met again re-enter without its correlations (as the online solver does), so its
filtering bound lies slightly above the exact one (tests/test_predict_backward.py, docs/planning.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rapins_grav.estimation.problem import FusionProblem, state_scale

DENSE_NODES_MAX = 1500          # map-error nodes of the dense pass at most (the prior's N x N inverse, 18 MB)
DENSE_VALUES_MAX = 2 ** 24      # (M + K d) N at most: the rows' updates and A's returned rows (128 MB)
CHAIN_VALUES_MAX = 2 ** 21      # 2 K n^2 at most: the forward pass keeps the chain's filtered and predicted C
                                # (16 MB; the backward pass then recomputes no window from its checkpoint)


def bounds(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, *,
           states=None) -> tuple[np.ndarray, np.ndarray]:
    """Filtering and smoothing PCRB of a problem for rows at the true track: `pcrb_split` with 1 to
    `DENSE_NODES_MAX` map-error nodes (and at most `DENSE_VALUES_MAX` values kept), else the map-error model's own
    bounds (`estimation.map_error`: the temporal recursions without nodes, the live-node filter and GTSAM's sparse
    elimination with many).

    Parameters
    ----------
    problem, H, node_ids, H_n, states
        The problem, its rows at the true track (mGal per state unit; their nodes and rows on them, mGal per mGal,
        S = 0 without nodes) and the block returned, as in `pcrb.pcrb_smoother_spatial`.

    Returns
    -------
    filtering, smoothing : np.ndarray (K, d, d)
        State units squared; d = n, or len(states).
    """
    d = problem.n_states if states is None else len(states)
    kept = (problem.n_meas + problem.n_epochs * d) * problem.n_nodes
    if 0 < problem.n_nodes <= DENSE_NODES_MAX and kept <= DENSE_VALUES_MAX:
        return pcrb_split(problem, H, node_ids, H_n, states=states)
    from rapins_grav.estimation.map_error import model_of

    model = model_of(problem)
    return (model.bound_filter(problem, H, node_ids, H_n, states=states),
            model.bound_smoother(problem, H, node_ids, H_n, states=states))


def _node_prior_cov(problem: FusionProblem, touched: np.ndarray) -> np.ndarray:
    """The prior covariance of the touched normalized nodes (n / node_scale_mgal), (T, T): the block of
    R^-1 R^-T, R^T R the Vecchia factors' precision (R's row k w_k (e_k - sum_i b_i e_P(i)), w_k = node_scale /
    sqrt(d_k), as the factor graph's node prior rows, `graph.Normalized.node_prior_rows`)."""
    from scipy.linalg import solve_triangular

    f = problem.map_field
    N = problem.n_nodes
    w = problem.node_scale_mgal / np.asarray(f.cond_sd_mgal, dtype=float)
    R = np.zeros((N, N))
    R[np.arange(N), np.arange(N)] = w
    ok = f.parents >= 0
    rows = np.broadcast_to(np.arange(N)[:, None], f.parents.shape)[ok]
    np.add.at(R, (rows, f.parents[ok]), -(f.coef * w[:, None])[ok])
    ri = solve_triangular(R, np.eye(N), lower=True)[touched]      # (a node's parents are earlier: R is lower)
    return ri @ ri.T


def _ger(alpha: float, x: np.ndarray, y: np.ndarray, *, a: np.ndarray) -> np.ndarray:
    """a += alpha x y^T in place (BLAS dger: no n x m temporary for a Fortran-contiguous `a`, else a copy back)."""
    from scipy.linalg.blas import dger

    out = dger(alpha, x, y, a=a, overwrite_a=True)
    if out is not a:
        a[...] = out
    return a


def _spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 b for a symmetric positive definite a (LAPACK's posv, without numpy's per-call overhead); a general
    solve if the Cholesky factorization fails."""
    from scipy.linalg.lapack import dposv

    _, x, info = dposv(a, b)
    return x if info == 0 else np.linalg.solve(a, b)


class _Pass:
    """The chain's recursion given the nodes, in normalized units: the rows and transitions of the filtered
    covariance C (n, n) and sensitivity A (n, T). A's columns are the nodes the rows touch in the order the rows
    first touch them, so that the columns met by epoch k are a prefix (`seen[k]`) and the recursion works on it."""

    def __init__(self, p: FusionProblem, H, node_ids, H_n):
        self.p = p
        self.s = s = state_scale(p)
        sig = p.meas_sigma_mgal[:, None]
        self.a = np.asarray(H, dtype=float) * s[None, :] / sig
        self.an = np.asarray(H_n, dtype=float) * p.node_scale_mgal / sig
        ids = np.asarray(node_ids, dtype=np.int64)
        flat = ids.ravel()
        first = np.full(p.n_nodes, flat.size)
        np.minimum.at(first, flat, np.arange(flat.size))
        touched = np.flatnonzero(first < flat.size)
        self.touched = touched[np.argsort(first[touched], kind="stable")]
        col = np.full(p.n_nodes, -1)
        col[self.touched] = np.arange(self.touched.size)
        self.cols = col[ids]                                          # (M, S) columns of A
        self.bounds = np.searchsorted(p.meas_epoch, np.arange(p.n_epochs + 1))
        m_row = np.maximum.accumulate(self.cols.max(axis=1, initial=-1) + 1)
        self.seen = np.array([m_row[b - 1] if b else 0 for b in self.bounds[1:]], dtype=np.int64)

    def transitions(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Normalized (Phi_k, Q_k) of the epochs a <= k < b to the next, (b - a, n, n) each."""
        s = self.s
        return (self.p.transition[a:b] * s[None, None, :] / s[None, :, None],
                self.p.process_cov[a:b] / (s[None, :, None] * s[None, None, :]))

    def first(self) -> tuple[np.ndarray, np.ndarray]:
        """(C, A) of epoch 0 before its rows (A Fortran-ordered, as `rows` updates it)."""
        s = self.s
        return self.p.prior_cov / np.outer(s, s), np.zeros((self.p.n_states, self.touched.size), order="F")

    def rows(self, C, k: int, A=None, gains=None, theta=None, sigma=None) -> np.ndarray:
        """Epoch k's rows folded into C (returned, a new array) and, with `A`, into A and the nodes' posterior
        covariance `sigma` (T, T) in place (a row's information c c^T / s), each row's gain g into `gains[j]` and
        its row on theta c into `theta[j]` (on A's columns)."""
        m = self.seen[k]
        for j in range(self.bounds[k], self.bounds[k + 1]):
            a = self.a[j]
            v = C @ a
            sj = float(a @ v) + 1.0
            g = v / sj
            C = C - np.outer(g, v)
            C = 0.5 * (C + C.T)
            if A is not None:   # A and sigma Fortran-ordered: A[:, :m] is contiguous, both updated in place (BLAS)
                am = A[:, :m]
                c = a @ am
                np.add.at(c, self.cols[j], self.an[j])
                _ger(-1.0, g, c, a=am)
                gains[j], theta[j, :m] = g, c
                u = sigma[:, :m] @ c
                _ger(-1.0 / (sj + float(c @ u[:m])), u, u, a=sigma)
        return C


def pcrb_split(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, *,
               states=None, window: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Filtering and smoothing PCRB of the spatial model (epoch states and map-error nodes) as the chain given the
    nodes plus the nodes' posterior (module docstring): the smoothing bound of `pcrb.pcrb_smoother_spatial` and the
    exact filtering bound (`pcrb.pcrb_filter_spatial` lets a node that leaves its live block re-enter without its
    correlations).

    Parameters
    ----------
    problem, H, node_ids, H_n, states
        The problem with map-error nodes, its rows at the true track (mGal per state unit; their nodes and rows on
        them, mGal per mGal) and the block returned, as in `pcrb.pcrb_smoother_spatial`.
    window : int, optional
        Epochs per checkpoint window of the chain's covariance (default ceil(sqrt(K)); K: no recomputation).

    Returns
    -------
    filtering, smoothing : np.ndarray (K, d, d)
        Given the rows up to each epoch and given all rows, state units squared; d = n, or len(states).
    """
    from rapins_grav.estimation.pcrb import _states, checkpoint_interval

    p = problem
    sel = np.arange(p.n_states) if states is None else _states(states, p.n_states)
    w = checkpoint_interval(p.n_epochs) if window is None else int(window)
    if w < 1:
        raise ValueError(f"window must be at least 1 epoch, got {window!r}")
    ch = _Pass(p, H, node_ids, H_n)
    fw = _forward(ch, sel, w)
    scale = np.outer(ch.s[sel], ch.s[sel])[None]
    return fw.filtering * scale, _backward(ch, fw, sel, w, 0.5 * (fw.sigma + fw.sigma.T)) * scale


@dataclass
class _Forward:
    """What the forward pass keeps: the chain's C at the checkpoints (and every epoch's, if small), every row's
    gain (M, n) and row on theta
    (M, T), the rows `sel` of A_k (K, d, T), the nodes' posterior covariance (T, T) and the filtering bound
    (K, d, d, normalized)."""

    checkpoints: dict
    chain: dict                 # window start -> (filtered C, predicted C) lists, if kept (CHAIN_VALUES_MAX)
    gains: np.ndarray
    theta: np.ndarray
    a_sel: np.ndarray
    sigma: np.ndarray
    filtering: np.ndarray


def _forward(ch: _Pass, sel: np.ndarray, w: int) -> _Forward:
    """The forward pass: C checkpointed every `w` epochs, A and the nodes' posterior carried along, the filtering
    bound C_k + A_k Sigma_k A_k^T on the rows `sel` (module docstring)."""
    p = ch.p
    K, n, M, T = p.n_epochs, p.n_states, p.n_meas, ch.touched.size
    fw = _Forward({}, {}, np.zeros((M, n)), np.zeros((M, T)), np.zeros((K, sel.size, T)),
                  np.asfortranarray(_node_prior_cov(p, ch.touched)), np.empty((K, sel.size, sel.size)))
    keep = 2 * K * n * n <= CHAIN_VALUES_MAX
    block = np.ix_(sel, sel)
    C, A = ch.first()
    for a0 in range(0, K, w):
        fw.checkpoints[a0] = C                           # epoch a0 before its rows
        filt, pred = fw.chain.setdefault(a0, ([], [])) if keep else (None, None)
        phis, qs = ch.transitions(a0, min(a0 + w, K - 1))
        for k in range(a0, min(a0 + w, K)):
            C = ch.rows(C, k, A, fw.gains, fw.theta, fw.sigma)
            m = ch.seen[k]
            b = fw.a_sel[k, :, :m] = A[sel, :m]
            fw.filtering[k] = C[block] + b @ fw.sigma[:m, :m] @ b.T
            if keep:
                filt.append(C)
            if k < K - 1:
                phi = phis[k - a0]
                C = phi @ C @ phi.T + qs[k - a0]
                A[:, :m] = phi @ A[:, :m]
                if keep:
                    pred.append(C)
    return fw


def _backward(ch: _Pass, fw: _Forward, sel: np.ndarray, w: int, sigma: np.ndarray) -> np.ndarray:
    """The backward pass, window by window from the last (the chain's covariances recomputed from the checkpoints):
    C^s_k and D_k = A^s_k - A_k = G_k (D_k+1 + dA_k+1), dA the rows' update of A at epoch k + 1; returns the
    normalized bound (K, d, d), C^s_k + A^s_k Sigma A^s_k^T on the rows `sel`. Turns fw.a_sel into A^s's rows."""
    p = ch.p
    K, n, T = p.n_epochs, p.n_states, ch.touched.size
    block = np.ix_(sel, sel)
    out = np.empty((K, sel.size, sel.size))
    cs_next = None
    d_next = np.zeros((n, T))
    for a0 in range(((K - 1) // w) * w, -1, -w):
        e = min(a0 + w, K)
        C = fw.checkpoints.pop(a0)
        phis, qs = ch.transitions(a0, min(e, K - 1))
        filt, pred = fw.chain.pop(a0, ([], []))
        for k in range(a0, e if not filt else a0):      # the window's chain again, from its checkpoint
            C = ch.rows(C, k)
            filt.append(C)
            if k < K - 1:
                C = phis[k - a0] @ C @ phis[k - a0].T + qs[k - a0]
                pred.append(C)
        for k in range(e - 1, a0 - 1, -1):
            C = filt[k - a0]
            if k == K - 1:
                cs, d = C, d_next
            else:
                cp = pred[k - a0]
                g = _spd_solve(cp, phis[k - a0] @ C).T       # C Phi^T Cp^-1 (Cp symmetric)
                cs = C + g @ (cs_next - cp) @ g.T
                cs = 0.5 * (cs + cs.T)
                r0, r1 = ch.bounds[k + 1], ch.bounds[k + 2]
                d = g @ (d_next - fw.gains[r0:r1].T @ fw.theta[r0:r1]) if r1 > r0 else g @ d_next
            out[k] = cs[block]
            fw.a_sel[k] += d[sel]                       # now A^s_k's rows
            cs_next, d_next = cs, d
        rows = fw.a_sel[a0:e]
        out[a0:e] += np.einsum("kit,kjt->kij", (rows.reshape(-1, T) @ sigma).reshape(rows.shape), rows)
    return out
