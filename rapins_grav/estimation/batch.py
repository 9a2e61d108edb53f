"""The post-mission batch smoother on a FusionProblem: robust Gauss-Newton over the whole mission with GTSAM's
sparse elimination.

Why it runs its own Gauss-Newton loop: with gtsam 4.3.0 from Python, GTSAM's C++ optimizers hand every Python
``CustomFactor`` callback a *copy* of the whole ``Values`` (docs/gtsam.md), so the cost of each callback grows with
the graph. Here each iteration makes ONE vectorized map call for all M measurements, builds a ``GaussianFactorGraph``
(the prior, process and node-prior factors are linear, built once in absolute form; only the gravity rows are
rebuilt), applies the robust kernel as IRLS weights on the whitened residuals, and solves with GTSAM's sparse
elimination. The marginal covariances come from the Bayes tree of the final linear system.

Unknowns are normalized (`estimation.graph.Normalized`); results are converted back.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.graph import Normalized, linear_factors
from rapins_grav.estimation.problem import (
    FusionProblem,
    FusionSolution,
    predict_measurements,
    predict_spatial,
    propagate_mean,
    robust_loss,
    robust_weight,
)


@dataclass(frozen=True)
class _Rows:
    """Gravity rows linearized at (y, yn): whitened residuals r = (h - z)/sigma, normalized Jacobian rows on the
    epoch states `a` and (spatial model) on the stencil nodes `an` at `ids`, and the inside mask."""

    r: np.ndarray
    a: np.ndarray
    inside: np.ndarray
    ids: np.ndarray | None = None
    an: np.ndarray | None = None


def _gravity_eval(nz: Normalized, y: np.ndarray, yn: np.ndarray) -> _Rows:
    """One map call for all measurements at the normalized unknowns (y, yn)."""
    p = nz.p
    x_meas = y[p.meas_epoch] * nz.s
    if p.map_field is None:
        h, jac, inside = predict_measurements(p, x_meas)
        ids = an = None
    else:
        h, jac, ids, jn, inside = predict_spatial(p, x_meas, yn * nz.s_node)
        an = jn * nz.s_node / p.meas_sigma_mgal[:, None]
    r = (h - p.meas_value_mgal) / p.meas_sigma_mgal
    a = jac * nz.s[None, :] / p.meas_sigma_mgal[:, None]
    return _Rows(r, a, inside, ids, an)


def _cost(nz: Normalized, y: np.ndarray, yn: np.ndarray, rows: _Rows) -> float:
    p = nz.p
    c = nz.linear_cost(y) + float(np.sum(robust_loss(rows.r[rows.inside], p.robust, p.robust_k)))
    return c + (nz.node_prior_cost(yn) if nz.n_nodes else 0.0)


def _gravity_factors(nz: Normalized, y, yn, rows: _Rows, graph: gtsam.GaussianFactorGraph):
    """Add the gravity rows linearized at (y, yn), IRLS-weighted, in absolute form:
    sqrt(w) (r + A (u' - u)) -> A' = sqrt(w) A, b' = sqrt(w) (A u - r). Temporal model: one JacobianFactor per
    epoch; spatial model: one factor per measurement on its epoch and its 4 stencil nodes."""
    p = nz.p
    inside = rows.inside
    r = np.where(inside, rows.r, 0.0)
    sw = np.sqrt(robust_weight(r, p.robust, p.robust_k)) * inside
    aw = rows.a * sw[:, None]
    bw = sw * (np.einsum("mi,mi->m", rows.a, y[p.meas_epoch]) - r)
    if rows.ids is None:
        b = nz.bounds
        for k in np.flatnonzero(np.diff(b)):
            lo, hi = b[k], b[k + 1]
            graph.add(gtsam.JacobianFactor(int(k), aw[lo:hi], bw[lo:hi], gtsam.noiseModel.Unit.Create(int(hi - lo))))
        return
    anw = rows.an * sw[:, None]
    bw = bw + sw * np.sum(rows.an * yn[rows.ids], axis=1)
    out = []
    for j in np.flatnonzero(inside):
        keys = [int(p.meas_epoch[j])] + [int(nz.node_keys[i]) for i in rows.ids[j]]
        blocks = [aw[j][None, :]] + [np.array([[v]]) for v in anw[j]]
        out.append((keys, blocks, bw[j:j + 1]))
    graph.push_back(linear_factors(out, nz.zero_values()))


def _ordering(nz: Normalized, graph: gtsam.GaussianFactorGraph) -> gtsam.Ordering:
    """The epoch chain's natural order for the temporal model (its fill-in is minimal); COLAMD with map nodes."""
    return nz.ordering if nz.n_nodes == 0 else gtsam.Ordering.ColamdGaussianFactorGraph(graph)


def _unpack(nz: Normalized, vv: gtsam.VectorValues) -> tuple[np.ndarray, np.ndarray]:
    K, n = nz.p.n_epochs, nz.p.n_states
    y = vv.vector(list(range(K))).reshape(K, n)
    yn = vv.vector([int(k) for k in nz.node_keys]) if nz.n_nodes else np.zeros(0)
    return y, yn


def _outside_note(p: FusionProblem, inside: np.ndarray) -> str:
    if np.all(inside):
        return ""
    j = int(np.argmin(inside))
    return (f"{int(np.sum(~inside))} gravity measurement(s) fell outside the map and were not used (first at epoch "
            f"{int(p.meas_epoch[j])}, t = {p.meas_time_s[j]:.0f} s)")


def _initial_trajectory(p: FusionProblem, init: str, initial_offset, basin_kwargs) -> tuple[np.ndarray, str]:
    """Starting error trajectory (K, n): the prior mean propagated, plus a horizontal offset at epoch 0 propagated
    through the transition (an offset is an initial-position error, it moves with the error dynamics)."""
    note = ""
    if initial_offset is None and init == "basin":
        from rapins_grav.estimation.ambiguity import basin_search

        kw = dict(basin_kwargs or {})
        pn = float(np.sqrt(0.5 * (p.prior_cov[p.i_north, p.i_north] + p.prior_cov[p.i_east, p.i_east])))
        kw.setdefault("prior_sigma_m", pn)
        kw.setdefault("search_sigma_m", kw["prior_sigma_m"])
        kw.setdefault("window_s", 1800.0)
        kw.setdefault("grid_step_m", kw["search_sigma_m"] / 20.0)
        res = basin_search(p, **kw)
        initial_offset = (res.offset_north_m, res.offset_east_m)
        if res.ambiguous:
            note = (f"basin search was ambiguous (figure of merit {res.figure_of_merit:.2f}); started from its best "
                    f"offset ({res.offset_north_m:.0f} m N, {res.offset_east_m:.0f} m E) anyway")
    elif init not in ("prior", "basin"):
        raise InputError(f"init must be 'prior' or 'basin', got {init!r}.", key="init")
    x0 = p.prior_mean.copy()
    if initial_offset is not None:
        off = np.asarray(initial_offset, dtype=float)
        if off.shape != (2,) or not np.all(np.isfinite(off)):
            raise InputError("initial_offset must be two finite numbers (north_m, east_m).", key="initial_offset")
        x0[p.i_north] += off[0]
        x0[p.i_east] += off[1]
    return propagate_mean(p, x0), note


def smooth_batch(problem: FusionProblem, *, max_iterations: int = 20, tol: float = 1e-4, init: str = "prior",
                 initial_offset=None, basin_kwargs: dict | None = None,
                 progress: Callable | None = None, cost_rtol: float | None = None) -> FusionSolution:
    """Post-mission MAP smoother over the whole mission: robust Gauss-Newton (IRLS) with GTSAM sparse elimination.

    init: "prior" starts from the propagated prior mean; "basin" first runs ``ambiguity.basin_search`` (with
    ``basin_kwargs``; defaults: prior and search sigma from prior_cov, 1800 s window, step = sigma/20) and starts
    from its best offset. ``initial_offset=(north_m, east_m)`` adds a given offset at epoch 0 instead.
    Convergence: the largest step of any normalized state (state / prior sigma) is below ``tol``. A step that
    raises the robust cost is halved (up to 6 times). ``progress(iteration, cost)`` is called after each iteration.
    ``cost_rtol``: also converged when an iteration lowers the cost by less than this fraction (IRLS with Huber
    weights converges linearly: on the 72 h transit the cost is flat to 1e-9 after 15 iterations while the largest
    normalized step, in units of a 10 m prior sigma, still exceeds 1e-4 until iteration 30).
    A solver that fails returns its current estimate with ``converged=False`` and a message.
    """
    t_start = time.perf_counter()
    p = problem
    nz = Normalized(p)
    K, n = p.n_epochs, p.n_states
    x_init, note = _initial_trajectory(p, init, initial_offset, basin_kwargs)
    y = x_init / nz.s
    yn = np.zeros(nz.n_nodes)
    base = nz.base_graph()
    rows = _gravity_eval(nz, y, yn)
    cost = _cost(nz, y, yn, rows)
    converged = False
    it = 0
    messages = [note] if note else []
    node_cov = None
    try:
        for it in range(1, max_iterations + 1):
            g = gtsam.GaussianFactorGraph()
            g.push_back(base)
            _gravity_factors(nz, y, yn, rows, g)
            y_gn, yn_gn = _unpack(nz, g.optimize(_ordering(nz, g), gtsam.EliminateQR))
            step, step_n = y_gn - y, yn_gn - yn
            alpha = 1.0
            for _ in range(7):
                y_c, yn_c = y + alpha * step, yn + alpha * step_n
                rows_c = _gravity_eval(nz, y_c, yn_c)
                cost_c = _cost(nz, y_c, yn_c, rows_c)
                if np.sum(~rows_c.inside) <= np.sum(~rows.inside) and cost_c <= cost * (1 + 1e-12) + 1e-12:
                    break
                alpha *= 0.5
            else:
                # No decrease along the Gauss-Newton direction: at the minimum to numerical precision if the step is
                # tiny, else a genuine failure.
                converged = bool(max(np.max(np.abs(step)), np.max(np.abs(step_n), initial=0.0)) < 10 * tol)
                if not converged:
                    messages.append(f"Gauss-Newton step did not reduce the cost at iteration {it}")
                break
            dmax = float(max(np.max(np.abs(y_c - y)), np.max(np.abs(yn_c - yn), initial=0.0)))
            small_gain = cost_rtol is not None and (cost - cost_c) <= cost_rtol * abs(cost)
            y, yn, rows, cost = y_c, yn_c, rows_c, cost_c
            if progress is not None:
                progress(it, cost)
            if dmax < tol or small_gain:
                converged = True
                break
        else:
            messages.append(f"not converged after {max_iterations} iterations")
        # Marginals of the final (IRLS-weighted) linear system.
        g = gtsam.GaussianFactorGraph()
        g.push_back(base)
        _gravity_factors(nz, y, yn, rows, g)
        bt = g.eliminateMultifrontal(_ordering(nz, g), gtsam.EliminateQR)
        cov_y = np.array([bt.marginalCovariance(k) for k in range(K)])
        if nz.n_nodes:
            node_cov = np.array([bt.marginalCovariance(int(k))[0, 0] for k in nz.node_keys])
    except RuntimeError as exc:  # GTSAM indeterminant system etc.
        messages.append(f"GTSAM failed at iteration {it}: {exc}")
        cov_y = np.full((K, n, n), np.nan)
    out_note = _outside_note(p, rows.inside)
    if out_note:
        messages.append(out_note)
    sol = _solution(p, nz.s, y, cov_y, it, converged, "; ".join(messages), time.perf_counter() - t_start)
    if nz.n_nodes:
        sd = np.sqrt(node_cov) * nz.s_node if node_cov is not None else np.full(nz.n_nodes, np.nan)
        sol = _with_nodes(sol, yn * nz.s_node, sd)
    return sol


def _with_nodes(sol: FusionSolution, node_mean, node_sd) -> FusionSolution:
    from dataclasses import replace

    return replace(sol, node_mean_mgal=np.asarray(node_mean, float), node_sd_mgal=np.asarray(node_sd, float))


def _solution(p, s, y, cov_y, iterations, converged, message, timing, update_time=None) -> FusionSolution:
    mean = y * s
    var = np.einsum("kii->ki", cov_y) * s**2
    ij = [p.i_north, p.i_east]
    pos_cov = cov_y[:, ij][:, :, ij] * np.outer(s[ij], s[ij])
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=mean, pos_cov=pos_cov, var=var,
                          iterations=int(iterations), converged=bool(converged), message=message,
                          timing_s=float(timing), update_time_s=update_time)


