"""Posterior Cramer-Rao bounds of the fusion model, and the NEES consistency statistic.

The bound uses the measurement Jacobian rows H_j at the TRUE track (the caller samples the map gradient there:
H_j = c_j with -d_dnorth added on i_north and -d_deast on i_east). For the linear-Gaussian state model the Fisher
information of the measurement at epoch k is sum_j H_j^T H_j / sigma_j^2; evaluating the gradient at the truth
instead of taking its expectation over the posterior is the usual approximation (exact for a linear map). The
robust kernel is ignored: the bound is for the Gaussian measurement noise of the model.

Both recursions run in covariance form (which equals the information recursion J_{k+1} = (Q_k + Phi_k J_k^{-1}
Phi_k^T)^{-1} + I_{k+1}) so that a singular Q_k needs no special care, in the normalized unknowns x / s.
"""

from __future__ import annotations

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.problem import FusionProblem, state_scale


def _spd_inv(a: np.ndarray) -> np.ndarray:
    a = 0.5 * (a + np.swapaxes(a, -1, -2))
    out = np.linalg.inv(a)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def measurement_information(problem: FusionProblem, H: np.ndarray, s: np.ndarray | None = None) -> np.ndarray:
    """Per-epoch Fisher information of the gravity measurements.

    Parameters
    ----------
    problem : FusionProblem
    H : np.ndarray (M, n)
        Jacobian rows at the true track, mGal per state unit (`measurement.true_jacobian`).
    s : np.ndarray (n,), optional
        State scales: the information of the normalized states x / s.

    Returns
    -------
    np.ndarray (K, n, n)
        In 1/(state unit)^2 (or of the normalized states).
    """
    p = problem
    H = np.asarray(H, dtype=float)
    if H.shape != (p.n_meas, p.n_states):
        raise InputError(f"H must have shape ({p.n_meas}, {p.n_states}) (one Jacobian row per measurement), "
                         f"got {H.shape}.", key="H")
    if not np.all(np.isfinite(H)):
        raise InputError("H must be finite (is the true track inside the map?).", key="H")
    hw = H / p.meas_sigma_mgal[:, None]
    if s is not None:
        hw = hw * s[None, :]
    info = np.zeros((p.n_epochs, p.n_states, p.n_states))
    np.add.at(info, p.meas_epoch, np.einsum("mi,mj->mij", hw, hw))
    return info


def _forward(p: FusionProblem, H: np.ndarray):
    """Filtered and predicted covariances in normalized units, plus the normalized transition."""
    s = state_scale(p)
    info = measurement_information(p, H, s)
    phi = p.transition * s[None, None, :] / s[None, :, None]
    q = p.process_cov / (s[None, :, None] * s[None, None, :])
    K, n = p.n_epochs, p.n_states
    pf = np.empty((K, n, n))
    pp = np.empty((K, n, n))
    pp[0] = p.prior_cov / np.outer(s, s)
    pf[0] = _spd_inv(_spd_inv(pp[0]) + info[0])
    for k in range(K - 1):
        pp[k + 1] = phi[k] @ pf[k] @ phi[k].T + q[k]
        pf[k + 1] = _spd_inv(_spd_inv(pp[k + 1]) + info[k + 1])
    return s, phi, pf, pp


def pcrb_filter(problem: FusionProblem, H: np.ndarray) -> np.ndarray:
    """Filtering PCRB: the covariance bound J_k^{-1} at each epoch given the measurements up to it.

    Parameters
    ----------
    problem : FusionProblem
        Without map-error nodes (with them: `pcrb_filter_spatial`; `estimation.map_error` chooses).
    H : np.ndarray (M, n)
        Jacobian rows at the true track, mGal per state unit.

    Returns
    -------
    np.ndarray (K, n, n)
        State units squared (m^2 on the position states).
    """
    s, _, pf, _ = _forward(problem, H)
    return pf * np.outer(s, s)[None]


def pcrb_smoother(problem: FusionProblem, H: np.ndarray) -> np.ndarray:
    """Smoothing PCRB: the diagonal blocks of the inverse of the full block-tridiagonal information matrix (all
    measurements of the mission), by the Rauch-Tung-Striebel backward recursion.

    Parameters
    ----------
    problem, H
        As in `pcrb_filter`.

    Returns
    -------
    np.ndarray (K, n, n)
        State units squared.
    """
    s, phi, pf, pp = _forward(problem, H)
    ps = pf.copy()
    for k in range(problem.n_epochs - 2, -1, -1):
        g = np.linalg.solve(pp[k + 1], phi[k] @ pf[k]).T        # P_f Phi^T P_pred^-1 (P_pred symmetric)
        ps[k] = pf[k] + g @ (ps[k + 1] - pp[k + 1]) @ g.T
        ps[k] = 0.5 * (ps[k] + ps[k].T)
    return ps * np.outer(s, s)[None]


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


def pcrb_smoother_spatial(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray
                          ) -> np.ndarray:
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

    Returns
    -------
    np.ndarray (K, n, n)
        State units squared.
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
    m = tree_marginals(bt, list(range(K)), lambda k: n if k < K else 1)
    return np.array([m[k] for k in range(K)]) * np.outer(nz.s, nz.s)[None]


def pcrb_filter_spatial(problem: FusionProblem, H: np.ndarray, node_ids: np.ndarray, H_n: np.ndarray
                        ) -> np.ndarray:
    """Filtering PCRB of the spatial model: the covariance-form recursion over the epoch states and the nodes met
    so far (`estimation.forward`).

    Parameters
    ----------
    problem, H, node_ids, H_n
        The problem with map-error nodes and its rows at the true track, as in `pcrb_smoother_spatial`.

    Returns
    -------
    np.ndarray (K, n, n)
        The bound at each epoch given the measurements up to it, state units squared.
    """
    from rapins_grav.estimation.forward import filtered_covariance

    return filtered_covariance(problem, H, node_ids, H_n)
