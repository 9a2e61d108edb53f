"""The smoothing PCRB of the spatial map-error model from one forward and one backward pass over the epochs,
without a factor graph: the epoch chain given the nodes, and the nodes' posterior.

For nodes theta (the map-error field, normalized by its prior sigma) the model is linear-Gaussian: given theta the
epoch states form a Markov chain whose rows are y_j = a_j . x_k(j) + an_j . theta + v_j. Then exactly (the law of
total covariance)

    Cov(x_k | all rows) = C^s_k + A^s_k Sigma A^s_k^T,

with C^s_k the Rauch-Tung-Striebel smoothed covariance of the chain given theta (the same for every theta),
A^s_k = d E[x_k | theta, rows] / d theta (n x T) the smoothed mean's sensitivity to the T nodes the rows touch (an
untouched node moves no epoch state) and Sigma the nodes' posterior covariance. The forward pass is the chain's
covariance-form Kalman recursion with the filtered sensitivity A_k carried along (predict A <- Phi A; a row
A <- A - g c^T, c = a A + an its row on theta, g the gain); by the prediction-error decomposition each row adds
c c^T / s to theta's information (s the innovation variance), so Sigma is one dense inverse of the prior's
precision plus those rows. The backward pass is the RTS recursion C^s_k = C_k + G_k (C^s_{k+1} - C^p_{k+1})
G_k^T and, for D_k = A^s_k - A_k, D_k = G_k (D_{k+1} + dA_{k+1}), where dA_{k+1} = -sum g c^T is the rows' update of
A at epoch k + 1: the backward pass reuses the forward pass's row updates and the rows `states` of A_k, and
recomputes only the chain's n x n covariances, from checkpoints every W epochs (as `pcrb.pcrb_smoother`).

Cost: O(K n^2 T) arithmetic and O(N^2 + (M + K d) T) memory for K epochs, n states (d of them returned), M rows
and N nodes of which T touched, against the sparse elimination of `pcrb.pcrb_smoother_spatial` (GTSAM's Bayes tree
and its marginals, Python work per clique), whose cost grows with K alone. `bounds` takes this pass where the dense
blocks are small (`DENSE_NODES_MAX`, `DENSE_VALUES_MAX`) and the sparse elimination beyond; they give the same
bound (tests/test_predict_backward.py). The filtering bound stays the run's live-node filter
(`pcrb.pcrb_filter_spatial`), whose re-entering nodes come back without their correlations, as in the online
solver (docs/planning.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rapins_grav.estimation.problem import FusionProblem, state_scale

DENSE_NODES_MAX = 1500          # map-error nodes of the dense pass at most (the prior's N x N inverse, 18 MB)
DENSE_VALUES_MAX = 2 ** 24      # (M + K d) N at most: the rows' updates and A's returned rows (128 MB)


def bounds(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, *,
           states=None) -> tuple[np.ndarray, np.ndarray]:
    """Filtering and smoothing PCRB of a problem for rows at the true track: the map-error model's own bounds
    (`estimation.map_error`: the temporal recursions without nodes, the live-node filter and GTSAM's sparse
    elimination with them), the smoothing one by `pcrb_smoother_split` with 1 to `DENSE_NODES_MAX` nodes (and
    at most `DENSE_VALUES_MAX` values kept).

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
    from rapins_grav.estimation.map_error import model_of

    model = model_of(problem)
    filtering = model.bound_filter(problem, H, node_ids, H_n, states=states)
    d = problem.n_states if states is None else len(states)
    kept = (problem.n_meas + problem.n_epochs * d) * problem.n_nodes
    if 0 < problem.n_nodes <= DENSE_NODES_MAX and kept <= DENSE_VALUES_MAX:
        return filtering, pcrb_smoother_split(problem, H, node_ids, H_n, states=states)
    return filtering, model.bound_smoother(problem, H, node_ids, H_n, states=states)


def _node_precision(problem: FusionProblem) -> np.ndarray:
    """The Vecchia prior's precision of the normalized nodes (n / node_scale_mgal), (N, N): R^T R with R's row k
    w_k (e_k - sum_i b_i e_P(i)), w_k = node_scale / sqrt(d_k), as the factor graph's node prior rows
    (`graph.Normalized.node_prior_rows`)."""
    f = problem.map_field
    N = problem.n_nodes
    w = problem.node_scale_mgal / np.asarray(f.cond_sd_mgal, dtype=float)
    R = np.zeros((N, N))
    R[np.arange(N), np.arange(N)] = w
    ok = f.parents >= 0
    rows = np.broadcast_to(np.arange(N)[:, None], f.parents.shape)[ok]
    np.add.at(R, (rows, f.parents[ok]), -(f.coef * w[:, None])[ok])
    return R.T @ R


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
        """(C, A) of epoch 0 before its rows."""
        s = self.s
        return self.p.prior_cov / np.outer(s, s), np.zeros((self.p.n_states, self.touched.size))

    def rows(self, C, k: int, A=None, gains=None, theta=None, innov=None) -> np.ndarray:
        """Epoch k's rows folded into C (returned, a new array) and, with `A`, into A in place, each row's gain g
        into `gains[j]`, its row on theta c into `theta[j]` (on A's columns) and its innovation variance into
        `innov[j]`."""
        m = self.seen[k]
        for j in range(self.bounds[k], self.bounds[k + 1]):
            a = self.a[j]
            v = C @ a
            sj = float(a @ v) + 1.0
            g = v / sj
            C = C - np.outer(g, v)
            C = 0.5 * (C + C.T)
            if A is not None:
                c = a @ A[:, :m]
                np.add.at(c, self.cols[j], self.an[j])
                A[:, :m] -= np.outer(g, c)
                gains[j], theta[j, :m], innov[j] = g, c, sj
        return C


def pcrb_smoother_split(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray, *,
                        states=None, window: int | None = None) -> np.ndarray:
    """Smoothing PCRB of the spatial model (epoch states and map-error nodes, all measurements) as the chain given
    the nodes plus the nodes' posterior (module docstring): the bound of `pcrb.pcrb_smoother_spatial`.

    Parameters
    ----------
    problem, H, node_ids, H_n, states
        The problem with map-error nodes, its rows at the true track (mGal per state unit; their nodes and rows on
        them, mGal per mGal) and the block returned, as in `pcrb.pcrb_smoother_spatial`.
    window : int, optional
        Epochs per checkpoint window of the chain's covariance (default ceil(sqrt(K)); K: no recomputation).

    Returns
    -------
    np.ndarray (K, d, d)
        State units squared; d = n, or len(states).
    """
    from rapins_grav.estimation.pcrb import _states, checkpoint_interval

    p = problem
    sel = np.arange(p.n_states) if states is None else _states(states, p.n_states)
    w = checkpoint_interval(p.n_epochs) if window is None else int(window)
    if w < 1:
        raise ValueError(f"window must be at least 1 epoch, got {window!r}")
    ch = _Pass(p, H, node_ids, H_n)
    fw = _forward(ch, sel, w)
    # the nodes' posterior: the prior's precision plus the rows' information c c^T / s on the touched nodes
    lam = _node_precision(p)
    wt = fw.theta / np.sqrt(fw.innov)[:, None]
    lam[np.ix_(ch.touched, ch.touched)] += wt.T @ wt
    del wt
    li = np.linalg.solve(np.linalg.cholesky(lam), np.eye(p.n_nodes)[:, ch.touched])    # Sigma_TT = li^T li
    return _backward(ch, fw, sel, w, li.T @ li) * np.outer(ch.s[sel], ch.s[sel])[None]


@dataclass
class _Forward:
    """What the forward pass keeps: the chain's C at the checkpoints, every row's gain (M, n), row on theta (M, T)
    and innovation variance (M,), and the rows `sel` of A_k (K, d, T)."""

    checkpoints: dict
    gains: np.ndarray
    theta: np.ndarray
    innov: np.ndarray
    a_sel: np.ndarray


def _forward(ch: _Pass, sel: np.ndarray, w: int) -> _Forward:
    """The forward pass: C checkpointed every `w` epochs, A carried along (module docstring)."""
    p = ch.p
    K, n, M, T = p.n_epochs, p.n_states, p.n_meas, ch.touched.size
    fw = _Forward({}, np.zeros((M, n)), np.zeros((M, T)), np.zeros(M), np.zeros((K, sel.size, T)))
    C, A = ch.first()
    for a0 in range(0, K, w):
        fw.checkpoints[a0] = C                           # epoch a0 before its rows
        phis, qs = ch.transitions(a0, min(a0 + w, K - 1))
        for k in range(a0, min(a0 + w, K)):
            C = ch.rows(C, k, A, fw.gains, fw.theta, fw.innov)
            m = ch.seen[k]
            fw.a_sel[k, :, :m] = A[sel, :m]
            if k < K - 1:
                phi = phis[k - a0]
                C = phi @ C @ phi.T + qs[k - a0]
                A[:, :m] = phi @ A[:, :m]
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
        filt, pred = [], []
        phis, qs = ch.transitions(a0, min(e, K - 1))
        for k in range(a0, e):                          # the window's chain again, from its checkpoint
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
