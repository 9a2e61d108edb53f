"""The post-mission batch smoother on a FusionProblem: robust Gauss-Newton over the whole mission with GTSAM's
sparse elimination.

Why it runs its own Gauss-Newton loop: with gtsam 4.3.0 from Python, GTSAM's C++ optimizers hand every Python
``CustomFactor`` callback a *copy* of the whole ``Values`` (docs/gtsam.md), so the cost of each callback grows with
the graph. Here each iteration makes ONE vectorized map call for all M measurements, builds a ``GaussianFactorGraph``
(the prior, process and node-prior factors are linear, built once in absolute form; only the gravity rows are
rebuilt), applies the robust kernel as IRLS weights on the whitened residuals, and solves with GTSAM's sparse
elimination. The marginal covariances come from the Bayes tree of the final linear system.

Unknowns are normalized (`estimation.graph.Normalized`); results are converted back. A mission longer than
`windowed_batch.WINDOWED_ABOVE` windows (``window_h``, `fusion.batch_window_h`) is solved by the windowed engine
instead (`estimation.windowed_batch`, docs/long_missions.md); `_WholeEngine` is the one-system engine.
"""

from __future__ import annotations

import copy
import sys
import time
from dataclasses import dataclass, replace
from typing import Callable

import gtsam
import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.estimation.graph import Normalized, tree_marginals
from rapins_grav.estimation.forward import ForwardFilter, retirement
from rapins_grav.estimation.map_error import model_of
from rapins_grav.estimation.measurement_model import gradient_term_variance
from rapins_grav.estimation.monitor import Monitor, MonitorConfig, alert_step, run_monitor
from rapins_grav.estimation.node_posterior import joint_from_graph

MONITOR_ROUNDS = 3      # the batch's test-adapt-solve rounds at most (estimation.monitor)
BATCH_WINDOW_H = 24.0   # the windowed batch's window, h (fusion.batch_window_h; docs/long_missions.md)
from rapins_grav.estimation.problem import (
    FusionProblem,
    true_position,
    FusionSolution,
    propagate_mean,
    robust_loss,
    robust_weight,
)


@dataclass(frozen=True)
class _Rows:
    """Gravity rows linearized at (y, yn): whitened residuals r = (h - z)/sigma, normalized Jacobian rows on the
    epoch states `a` and on the stencil nodes `an` at `ids` (M, S; S = 0 without map-error nodes), and the inside
    mask."""

    r: np.ndarray
    a: np.ndarray
    inside: np.ndarray
    ids: np.ndarray
    an: np.ndarray


def _gravity_eval(nz: Normalized, y: np.ndarray, yn: np.ndarray) -> _Rows:
    """One map call for all measurements at the normalized unknowns (y, yn)."""
    p = nz.p
    x_meas = y[p.meas_epoch] * nz.s
    h, jac, ids, jn, inside = model_of(p).evaluate(p, x_meas, yn * nz.s_node)
    an = jn * nz.s_node / p.meas_sigma_mgal[:, None]
    r = (h - p.meas_value_mgal) / p.meas_sigma_mgal
    a = jac * nz.s[None, :] / p.meas_sigma_mgal[:, None]
    return _Rows(r, a, inside, ids, an)


def _cost(nz: Normalized, y: np.ndarray, yn: np.ndarray, rows: _Rows) -> float:
    p = nz.p
    c = nz.linear_cost(y) + float(np.sum(robust_loss(rows.r[rows.inside], p.robust, p.robust_k)))
    c = c + (nz.node_prior_cost(yn) if nz.n_nodes else 0.0)
    carried = getattr(nz, "carried_cost", None)        # a window's prior carried from the previous window
    return c if carried is None else c + carried(y, yn)


def _gravity_factors(nz: Normalized, y, yn, rows: _Rows, graph: gtsam.GaussianFactorGraph):
    """Add the gravity rows linearized at (y, yn), IRLS-weighted, in absolute form:
    sqrt(w) (r + A (u' - u)) -> A' = sqrt(w) A, b' = sqrt(w) (A u - r), as the map-error model's factors
    (`estimation.map_error`: temporal, one JacobianFactor per epoch; spatial, one factor per measurement on its epoch
    and its stencil nodes)."""
    p = nz.p
    inside = rows.inside
    r = np.where(inside, rows.r, 0.0)
    sw = np.sqrt(robust_weight(r, p.robust, p.robust_k)) * inside
    aw = rows.a * sw[:, None]
    bw = sw * (np.einsum("mi,mi->m", rows.a, y[p.meas_epoch]) - r)
    anw = rows.an * sw[:, None]
    bw = bw + sw * np.sum(rows.an * yn[rows.ids], axis=1)
    model_of(p).batch_factors(nz, graph, aw, bw, rows.ids, anw)


def _eliminate(nz: Normalized, graph: gtsam.GaussianFactorGraph, what: str):
    """optimize() or eliminateMultifrontal() of the linear system, in the map-error model's ordering and
    factorization (`estimation.map_error`)."""
    call = graph.optimize if what == "optimize" else graph.eliminateMultifrontal
    keep = getattr(nz, "factorization", None)         # a window: QR from its first failed Cholesky on
    return model_of(nz.p).eliminate(nz, graph, call if keep is None else keep(call))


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
                 initial_offset=None, basin_kwargs: dict | None = None, progress: Callable | None = None,
                 cost_rtol: float | None = None, monitor: MonitorConfig | None = None, start=None,
                 passes: int = 2, node_posterior: bool = False, window_h: float | None = None,
                 windowed_above_h: float | None = None) -> FusionSolution:
    """Post-mission MAP smoother over the whole mission: robust Gauss-Newton (IRLS) with GTSAM sparse elimination.

    With map-error nodes or a gradient variance (``meas_grad_var``) the problem is solved in `passes` passes, each
    reading the nodes at the previous pass's estimate of the true track and adding the gradient term's variance from
    its filtered position covariance. A step that raises the robust cost is halved (up to 6 times); a solver that
    fails returns its current estimate with ``converged=False`` and a message.

    Parameters
    ----------
    problem : FusionProblem
    max_iterations, tol : int, float
        Gauss-Newton iterations per solve at most; converged when the largest step of any normalized state (state /
        prior sigma) is below `tol`.
    init : str
        "prior" starts from the propagated prior mean; "basin" first runs ``ambiguity.basin_search`` (with
        ``basin_kwargs``; defaults: prior and search sigma from prior_cov, 1800 s window, step = sigma / 20) and
        starts from its best offset.
    initial_offset : (north_m, east_m), optional
        A given horizontal offset at epoch 0 instead, m.
    basin_kwargs : dict, optional
    progress : callable, optional
        ``progress(iteration, cost)`` after each iteration.
    cost_rtol : float, optional
        Also converged when an iteration lowers the cost by less than this fraction (IRLS with Huber weights
        converges linearly: the cost flattens long before the largest normalized step drops below ``tol``).
    monitor : MonitorConfig, optional
        The consistency monitor's settings (`estimation.monitor`, `_monitor_rounds`; None: none).
    start : (x (K, n), nodes (N,) mGal), optional
        The state to start from (state units).
    passes : int
        Passes with map-error nodes or a gradient variance.
    node_posterior : bool
        Also return the nodes' joint posterior (`estimation.node_posterior`, ``FusionSolution.node_posterior``).
    window_h, windowed_above_h : float, optional
        The window, h (None: BATCH_WINDOW_H; 0: never), and the mission length above which the mission is solved in
        windows, h (None: ``windowed_batch.WINDOWED_ABOVE`` windows): `estimation.windowed_batch`.

    Returns
    -------
    FusionSolution : mean and marginal covariances (GTSAM's Bayes tree); with nodes their means and sigmas, mGal.
    """
    t_start = time.perf_counter()
    p = problem
    eng = _engine(p, BATCH_WINDOW_H if window_h is None else float(window_h), windowed_above_h)
    nz = eng.normalized(p)
    y, yn, note = _start_state(p, nz, start, init, initial_offset, basin_kwargs)
    opts = dict(max_iterations=max_iterations, tol=tol, cost_rtol=cost_rtol, progress=progress)
    messages = [note] if note else []
    iterations = 0
    two_stage = nz.n_nodes > 0 or p.meas_grad_var > 0
    pos_cov, fwd = None, None
    n_pass = max(1, passes) if two_stage else 1
    for i in range(n_pass):
        q = _pass_problem(p, nz, y, pos_cov, eng.amend)
        nzq = eng.renormalized(q, nz)
        y, yn, rows, it, converged, msg = eng.solve(nzq, y, yn, first=i == 0 and start is None, **opts)
        iterations += it
        if two_stage and (i < n_pass - 1 or monitor is not None):
            fwd = eng.forward(nzq, y, yn, rows)
            pos_cov = fwd[2]
    q, nzq, y, yn, rows, it, converged, msg, mon, lam = _monitor_rounds(q, nzq, y, yn, rows, fwd, monitor, opts,
                                                                        converged, msg, eng)
    iterations += it
    messages += [m for m in msg if m]
    var_y, pos_y, node_var, err = eng.marginals(nzq, y, yn, rows)
    messages += [f"GTSAM failed computing the marginals: {err}"] if err else []
    messages += [m for m in [_outside_note(q, rows.inside)] if m]
    sol = _solution_of(q, nzq.s, y, var_y, pos_y, iterations, converged and not err, "; ".join(messages),
                       time.perf_counter() - t_start)
    if nzq.n_nodes:
        sol = eng.with_nodes(sol, nzq, y, yn, rows, node_var, node_posterior)
    if mon is not None:
        sol = _with_monitor(sol, mon, np.interp(q.epoch_time_s, q.meas_time_s, lam) if q.n_meas else
                            np.ones(q.n_epochs))
    return sol


def _start_state(p, nz, start, init, initial_offset, basin_kwargs):
    """The normalized (y, yn) to start from and a note: `start` if given, else `_initial_trajectory`."""
    if start is not None:
        return start[0] / nz.s, np.asarray(start[1], float) / nz.s_node, ""
    x_init, note = _initial_trajectory(p, init, initial_offset, basin_kwargs)
    return x_init / nz.s, np.zeros(nz.n_nodes), note


def _monitor_rounds(q, nzq, y, yn, rows, fwd, monitor, opts, converged, msg, eng):
    """The consistency monitor's test-adapt-solve rounds (at most MONITOR_ROUNDS; none without `monitor`) after the
    last pass: test the innovations of the forward filter over the linearization (`fwd` if given), scale the
    variances of the measurements in the alerts' spans and solve again (with the engine `eng`). Returns the final
    (problem, its Normalized, y, yn, rows, iterations, converged, messages) and (the first test's Monitor or None,
    the variance factors (M,))."""
    mon, iterations = None, 0
    lam = np.ones(q.n_meas)
    for _ in range(MONITOR_ROUNDS if monitor is not None else 0):
        nu, s, _ = fwd if fwd is not None else eng.forward(nzq, y, yn, rows)
        fwd = None
        ok = np.isfinite(nu)
        m = run_monitor(q.meas_time_s[ok], nu[ok], s[ok], monitor, t0=float(q.epoch_time_s[0]))
        mon = mon or m                                   # the alerts reported are the first test's
        if not (m.alerts and monitor.adapt):
            break
        step = alert_step(m, q.meas_time_s)
        lam *= step
        q = eng.amend(q, meas_sigma_mgal=q.meas_sigma_mgal * np.sqrt(step))
        nzq = eng.renormalized(q, nzq)
        y, yn, rows, it, converged, msg = eng.solve(nzq, y, yn, **opts)
        iterations += it
    return q, nzq, y, yn, rows, iterations, converged, msg, mon, lam


class _WholeEngine:
    """The whole mission as one GTSAM system: the operations `smooth_batch` asks of its engine (the windowed one is
    `windowed_batch.WindowedEngine`)."""

    normalized = staticmethod(Normalized)
    amend = staticmethod(replace)

    @staticmethod
    def forward(nz, y, yn, rows):
        return _forward(nz, y, yn, rows)

    @staticmethod
    def renormalized(q, like):
        return _normalized(q, like)

    @staticmethod
    def solve(nz, y, yn, *, first=False, **opts):
        return _gauss_newton(nz, y, yn, **opts)

    @staticmethod
    def marginals(nz, y, yn, rows):
        cov, var, err = _marginals(nz, y, yn, rows)
        ij = [nz.p.i_north, nz.p.i_east]
        return np.einsum("kii->ki", cov), cov[:, ij][:, :, ij], var, err

    @staticmethod
    def with_nodes(sol, nz, y, yn, rows, node_var, posterior: bool) -> FusionSolution:
        sol = _with_nodes(sol, yn * nz.s_node, np.sqrt(node_var) * nz.s_node)
        return _with_posterior(sol, nz, y, yn, rows) if posterior else sol


def _engine(p: FusionProblem, window_h: float, above_h: float | None):
    """The whole-mission engine, or the windowed one for a long mission (`windowed_batch.windowed`)."""
    from rapins_grav.estimation import windowed_batch as wb

    return wb.WindowedEngine(p, window_h, sys.modules[__name__]) if wb.windowed(p, window_h, above_h) \
        else _WholeEngine()


def _normalized(q: FusionProblem, like: Normalized) -> Normalized:
    """Normalized(q), sharing `like`'s whitened prior and process factors and its linear base graph (built on
    `like` first, so that every pass and monitor round made from the same `like` shares one) when q differs from
    like.p only in the measurements' noise or node reference, as a pass's or a monitor round's problem does: the
    same numbers without whitening every epoch's process noise and building the base graph again."""
    a, b = q, like.p
    if all(getattr(a, f) is getattr(b, f) for f in ("transition", "process_cov", "prior_cov", "prior_mean",
                                                      "meas_epoch", "epoch_time_s", "map_field")):
        _base_graph(like)
        nz = copy.copy(like)
        nz.p = q
        return nz
    return Normalized(q)


def _base_graph(nz: Normalized) -> gtsam.GaussianFactorGraph:
    """`nz.base_graph()`, built once per Normalized (its prior, process and node-prior factors are linear)."""
    if getattr(nz, "_base", None) is None:
        nz._base = nz.base_graph()
    return nz._base


def _pass_problem(p: FusionProblem, nz: Normalized, y: np.ndarray, pos_cov, amend=replace) -> FusionProblem:
    """The problem of one pass: nodes read at the estimated true track of `y`, and the measurement variance plus
    the map-error gradient term meas_grad_var x trace(P_pos) (from the previous pass's position covariance);
    `amend(p, **fields)` makes it (`dataclasses.replace`)."""
    x_meas = y[p.meas_epoch] * nz.s
    lat, lon = true_position(p.meas_lat_ins_rad, p.meas_lon_ins_rad, x_meas[:, p.i_north], x_meas[:, p.i_east])
    kw = model_of(p).node_reference(lat, lon)
    if pos_cov is not None and p.meas_grad_var > 0:
        tr = np.einsum("kii->k", pos_cov)[p.meas_epoch]
        kw["meas_sigma_mgal"] = np.sqrt(p.meas_sigma_mgal ** 2 + gradient_term_variance(p.meas_grad_var, tr))
    return amend(p, **kw) if kw else p


def _gauss_newton(nz: Normalized, y, yn, *, max_iterations, tol, cost_rtol, progress):
    """Robust Gauss-Newton from (y, yn): returns (y, yn, rows at them, iterations, converged, messages)."""
    base = _base_graph(nz)
    rows = _gravity_eval(nz, y, yn)
    cost = _cost(nz, y, yn, rows)
    converged, it, messages = False, 0, []
    try:
        for it in range(1, max_iterations + 1):
            g = gtsam.GaussianFactorGraph()
            g.push_back(base)
            _gravity_factors(nz, y, yn, rows, g)
            y_gn, yn_gn = _unpack(nz, _eliminate(nz, g, "optimize"))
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
    except RuntimeError as exc:  # GTSAM indeterminant system etc.
        messages.append(f"GTSAM failed at iteration {it}: {exc}")
    return y, yn, rows, it, converged, messages


def _final_graph(nz: Normalized, y, yn, rows: _Rows) -> gtsam.GaussianFactorGraph:
    """The linear system at the final linearization (IRLS weights included)."""
    g = gtsam.GaussianFactorGraph()
    g.push_back(_base_graph(nz))
    _gravity_factors(nz, y, yn, rows, g)
    return g


def _marginals(nz: Normalized, y, yn, rows: _Rows):
    """Marginal covariances (normalized) of the epochs (K, n, n) and node variances (N,) of the final (IRLS-
    weighted) linear system, from GTSAM's Bayes tree (`graph.tree_marginals`); NaN and the error message if the
    elimination fails."""
    return _marginals_of(nz, y, yn, rows, range(nz.p.n_epochs))


def _marginals_of(nz: Normalized, y, yn, rows: _Rows, epochs):
    """`_marginals` of the epochs `epochs` (an increasing range of epoch indices) and all nodes."""
    K, n = nz.p.n_epochs, nz.p.n_states
    g = _final_graph(nz, y, yn, rows)
    try:
        bt = _eliminate(nz, g, "eliminate")
        m = tree_marginals(bt, list(epochs) + [int(k) for k in nz.node_keys], lambda k: n if k < K else 1)
    except RuntimeError as exc:
        return np.full((len(epochs), n, n), np.nan), np.full(nz.n_nodes, np.nan), str(exc).strip().splitlines()[0]
    cov = np.array([m[k] for k in epochs])
    var = np.array([m[int(k)][0, 0] for k in nz.node_keys]) if nz.n_nodes else np.zeros(0)
    return cov, var, ""


def _forward(nz: Normalized, y, yn, rows: _Rows, make_filter=ForwardFilter, schedule=retirement):
    """The forward filter over the linearization (y, yn), IRLS weights included: innovations and their variances
    (whitened; NaN off the map) and the filtered position covariance (K, 2, 2), m^2. `make_filter(p)` builds the
    filter (`ForwardFilter`), `schedule` its nodes' retirement (`forward.retirement`)."""
    p = nz.p
    ff = make_filter(p)
    r = np.where(rows.inside, rows.r, 0.0)
    sw = np.sqrt(robust_weight(r, p.robust, p.robust_k)) * rows.inside
    z = sw * (np.einsum("mi,mi->m", rows.a, y[p.meas_epoch]) - r)
    z = z + sw * np.sum(rows.an * yn[rows.ids], axis=1)
    nu = np.full(p.n_meas, np.nan)
    s = np.full(p.n_meas, np.nan)
    ij = [p.i_north, p.i_east]
    pos_ix, pos_scale = np.ix_(ij, ij), np.outer(nz.s[ij], nz.s[ij])
    pos = np.empty((p.n_epochs, 2, 2))
    retire = schedule(p.map_field, rows.ids, rows.inside, nz.bounds)
    aw, anw = sw[:, None] * rows.a, sw[:, None] * rows.an / nz.s_node     # (the same products as row by row)
    bounds, inside = nz.bounds.tolist(), rows.inside.tolist()
    for k in range(p.n_epochs):
        if k:
            ff.predict()
        for j in range(bounds[k], bounds[k + 1]):
            if not inside[j]:
                continue
            ff.add_nodes(rows.ids[j])
            nu[j], s[j] = ff.update(aw[j], rows.ids[j], anw[j], resid=float(z[j]))
        pos[k] = ff.P_x[pos_ix] * pos_scale
        if retire[k].size:
            ff.retire(retire[k])
    return nu, s, pos


def _with_nodes(sol: FusionSolution, node_mean, node_sd) -> FusionSolution:
    return replace(sol, node_mean_mgal=np.asarray(node_mean, float), node_sd_mgal=np.asarray(node_sd, float))


def _with_posterior(sol: FusionSolution, nz: Normalized, y, yn, rows: _Rows) -> FusionSolution:
    """The solution with its nodes' joint posterior from the final linear system (`estimation.node_posterior`)."""
    post = joint_from_graph(_final_graph(nz, y, yn, rows), nz.node_keys, nz.s_node, sol.node_mean_mgal,
                            sol.node_sd_mgal)
    return replace(sol, node_posterior=post)


def _with_monitor(sol: FusionSolution, mon: Monitor, lam_epoch: np.ndarray) -> FusionSolution:
    return replace(sol, monitor=mon.summary(), monitor_flag=mon.epoch_flags(sol.epoch_time_s),
                   monitor_scale=np.asarray(lam_epoch, float))


def _solution_of(p, s, y, var_y, pos_y, iterations, converged, message, timing, update_time=None
                 ) -> FusionSolution:
    """The FusionSolution of normalized means y (K, n), marginal variances var_y (K, n) and position blocks pos_y
    (K, 2, 2)."""
    mean = y * s
    var = var_y * s**2
    ij = [p.i_north, p.i_east]
    pos_cov = pos_y * np.outer(s[ij], s[ij])
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=mean, pos_cov=pos_cov, var=var,
                          iterations=int(iterations), converged=bool(converged), message=message,
                          timing_s=float(timing), update_time_s=update_time)


