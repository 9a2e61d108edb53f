"""The fusion stage of a run: build the FusionProblem, run the factor graph's solvers and the baselines, evaluate.

`run_fusion` is called by `mission.run.run_scenario` when a scenario has a `[fusion]` table (see
`mission.fusion_config`). It builds a `FusionProblem` from what the navigator knows (`mission.measurement`), runs
the batch smoother (post-mission) and the fixed-lag smoother (online) and the baselines asked for, and evaluates
them against the truth (`mission.evaluate`). The model, the noise budget and the diagnoses are in
docs/fusion.md.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.estimation.ambiguity import basin_search
from rapins_grav.estimation.problem import FusionProblem, FusionSolution
from rapins_grav.mission.evaluate import evaluate_fusion, position_bounds
from rapins_grav.mission import estimators as registry
from rapins_grav.mission.estimators import BasinStart, EstimatorInput
from rapins_grav.mission.forked import two_cores
from rapins_grav.mission.fusion_config import FusionConfig
from rapins_grav.mission.measurement import ProblemParts, build_problem
from rapins_grav.mission.scenario import Scenario


# The longest problem (fusion epochs) whose solvers run in two processes: the child holds the batch smoother's
# memory beside the online smoother's (sequentially they take turns), so a long mission runs them one after the
# other and keeps one solver's peak (issue 18: a 30-day mission in 2 GB). 10,000 epochs: a week at 60 s.
PARALLEL_MAX_EPOCHS = 10_000


@dataclass(frozen=True)
class FusedRun:
    """What the run merges: the epoch-wise Dataset, the summary blocks and the timing (s); `products`: further
    files of the run by name (map_posterior.nc with output.map_posterior)."""

    dataset: xr.Dataset
    summary: dict
    timing: dict
    products: dict = field(default_factory=dict)


def _basin(parts: ProblemParts, fc: FusionConfig):
    """Run the basin search if asked; returns (BasinResult | None, offset, posterior sigma of the offset, m).
    It searches the initial offset on the temporal twin (the map error as correlated noise in its window)."""
    run = fc.basin_search is True or (fc.basin_search == "auto"
                                      and parts.prior_position_sigma_m > fc.basin_auto_fraction
                                      * parts.field_length_m)
    if not run:
        return None, None, None
    p = parts.temporal   # (built here, on first use: a run without the search does not hold it)
    sig = parts.prior_position_sigma_m
    step = min(sig / 20.0, parts.field_length_m / 3.0)
    step = max(step, 6 * sig / 400)     # at most ~400 x 400 offsets
    n = parts.noise
    # the map-error state is correlated over tau: as white noise in a window its weight must drop by tau / Delta
    model = n["map_error_state_sigma_mgal"] * math.sqrt(max(1.0, n["map_error_state_tau_s"]
                                                            / fc.measurement_interval_s))
    # Capture radius L/2: neighbouring minima of a misfit surface with length scale L lie ~L apart, and
    # Gauss-Newton started within L/2 of the true minimum descends into it.
    res = basin_search(p, window_s=fc.basin_window_s, search_sigma_m=sig, grid_step_m=step, prior_sigma_m=sig,
                       model_sigma_mgal=model, capture_radius_m=0.5 * parts.field_length_m)
    # spread of the posterior inside the chosen basin, for the online solver's prior
    on, oe = np.meshgrid(res.grid_north_m, res.grid_east_m, indexing="ij")
    w = np.exp(res.log_posterior)
    near = (on - res.offset_north_m) ** 2 + (oe - res.offset_east_m) ** 2 <= (0.5 * parts.field_length_m) ** 2
    w = np.where(near, w, 0.0)
    w /= w.sum()
    var = float(np.sum(w * ((on - res.offset_north_m) ** 2 + (oe - res.offset_east_m) ** 2)) / 2)
    post_sigma = max(math.sqrt(var), step)
    return res, (res.offset_north_m, res.offset_east_m), post_sigma


def _failed_solution(p: FusionProblem, message: str) -> FusionSolution:
    K, n = p.n_epochs, p.n_states
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=np.full((K, n), np.nan),
                          pos_cov=np.full((K, 2, 2), np.nan), var=np.full((K, n), np.nan), iterations=0,
                          converged=False, message=message, timing_s=0.0)


def run_fusion(sc: Scenario, *, traj, nav, gains, env, meas, progress=None, faults=None,
               parallel: bool = False) -> FusedRun:
    """Fuse the run of scenario `sc`: build the problem from what the navigator knows (`nav`, `meas`, the map of
    `env`, the route's cruise speed), run the estimators of `[fusion].estimators`, evaluate them against the truth
    `traj` (the only use of the truth here, after the estimators).

    Dataset (dimension `epoch_time`, s) and summary blocks: see `mission.evaluate.evaluate_fusion`; timing keys
    fusion_problem, fusion_batch, fusion_online, estimator_<name>, fusion_eval (s). `faults`: the injected faults
    (run.Simulation.faults), for the evaluation of the blunder screen. `parallel`: the factor graph's first solver
    (the batch smoother) and its false-fix check run in a forked process beside the others when the process may
    use two cores (`mission.forked`); the same numbers, and timing gets ``fusion_overlap``, the seconds the two
    ran at once.
    """
    fc = sc.fusion
    step = (lambda label: progress.step(label)) if progress is not None else (lambda label: None)
    want_posterior = sc.output.map_posterior
    timing = {}
    t0 = time.perf_counter()
    parts = build_problem(sc, nav=nav, env=env, meas=meas, gains=gains)
    timing["fusion_problem"] = time.perf_counter() - t0
    if want_posterior and parts.problem.map_field is None:
        raise InputError("the posterior map needs map-error nodes, and this map has no correlated error to model "
                         "(gravity.map_error_mgal = 0)", file=sc.source, key="output.map_posterior")
    extra = {}
    if parallel:     # the bounds need no solution (only the estimators' names): the forked child computes them
        names = {e.name: None for e in registry.run_order(fc.estimators)}
        extra["bounds"] = lambda: position_bounds(parts, names, traj, env, fc.batch_window_h)
    sols, amb, unchecked = _solve(parts, fc, timing, step, progress, node_posterior=want_posterior,
                                  parallel=parallel, extra=extra)
    t0 = time.perf_counter()
    dsv, summary = evaluate_fusion(parts, fc, sols, amb, traj=traj, nav=nav, env=env, timing=timing,
                                   faults=faults, unchecked=unchecked, bounds=extra.get("bounds"))
    timing["fusion_eval"] = time.perf_counter() - t0
    step("fusion: evaluation")
    products = _map_posterior(parts, env, {**sols, **unchecked}, timing) if want_posterior else {}
    return FusedRun(dsv, summary, timing, products)


def _map_posterior(parts: ProblemParts, env, solutions: dict, timing: dict) -> dict:
    """{"map_posterior.nc": Dataset} from the solvers' node posteriors (before the false-fix check: the solvers'
    own), its time (s) into timing["map_posterior"]."""
    from rapins_grav.mission.map_posterior import FILE_NAME, map_posterior_dataset

    t0 = time.perf_counter()
    ds = map_posterior_dataset(parts, env, solutions, {e.name: e.output for e in registry.registered()})
    timing["map_posterior"] = time.perf_counter() - t0
    return {} if ds is None else {FILE_NAME: ds}


def _checked(parts: ProblemParts, sol: FusionSolution, fc: FusionConfig, *, causal: bool, cache: dict
             ) -> FusionSolution:
    """The solution after the false-fix checks (estimation.integrity): the gravimeter bias and a temporal map-error
    state are marginalized in the grid check (the bias by its prior sigma, the map error by its spatial covariance),
    and the departure from the INS is verified on the temporal problem."""
    from rapins_grav.estimation.integrity import check_integrity

    p = parts.problem
    if not sol.mean.size or not np.all(np.isfinite(sol.mean)):
        return sol
    nuis = [i for i, name in enumerate(p.state_names) if name in ("bgrav", "emap")]
    return check_integrity(p, parts.temporal_streamed, sol, map_cov=parts.map_error_cov, nuisance_states=nuis,
                           nuisance_sigma_mgal=float(parts.noise.get("gravimeter_bias_prior_mgal", 0.0)),
                           cfg=fc.integrity_config(causal), verify_window_s=fc.integrity_verify_window_s,
                           cache=cache)


def _solve(parts: ProblemParts, fc: FusionConfig, timing: dict, step, progress=None, node_posterior: bool = False,
           parallel: bool = False, extra: dict | None = None) -> tuple[dict, dict | None, dict]:
    """Run the estimators; a failing one is recorded with its message, the others go on. Returns (solutions by
    estimator name, the basin-search summary or None, the factor-graph solutions before the false-fix check).
    `progress`: the run's bar (mission.progress.Progress), advanced within the smoothers' stages by their per-epoch
    / per-iteration callbacks. node_posterior: the factor graph's solvers also return the nodes' posterior.
    parallel: the first factor-graph solver in a forked process (`_solve_graph_forked`) on a second core, for a
    problem of at most PARALLEL_MAX_EPOCHS epochs;
    `extra`: {name: function of nothing} for that process to run too, each replaced by its result (in place; run
    here after the solvers when there is no such process), its time in timing["fusion_<name>"]."""
    # the basin search (if any): its time counts in the first estimator's stage (the batch smoother it starts)
    t0 = time.perf_counter()
    basin, offset, post_sigma = (None, None, None)
    amb = None
    try:
        basin, offset, post_sigma = _basin(parts, fc)
    except InputError as exc:
        print(f"warning: basin search failed: {exc}", file=sys.stderr)
        amb = {"ran": True, "failed": str(exc)}
    if basin is not None:
        amb = {"figure_of_merit": basin.figure_of_merit, "ambiguous": basin.ambiguous,
               "offset_north_m": basin.offset_north_m, "offset_east_m": basin.offset_east_m,
               "posterior_sigma_m": post_sigma, "window_s": fc.basin_window_s,
               "n_measurements": basin.n_measurements, "merit_threshold": basin.merit_threshold}
    start = None if basin is None else BasinStart(offset[0], offset[1], post_sigma, bool(basin.ambiguous))
    sols, unchecked = {}, {}
    order = registry.run_order(fc.estimators)
    graph = [e for e in order if e.graph]
    inp = EstimatorInput(parts, fc, start, node_posterior=node_posterior)
    # the factor graph's solvers, their false-fix checks, then the others (baselines) on the same problem
    extra = {} if extra is None else extra
    if parallel and len(graph) > 1 and parts.problem.n_epochs <= PARALLEL_MAX_EPOCHS and two_cores():
        _solve_graph_forked(graph, inp, sols, unchecked, timing, step, progress, t0, extra)
    else:
        for entry in graph:
            _run_entry(entry, inp, sols, timing, step, progress, None if sols else t0)
        _check_all(parts, fc, sols, unchecked, timing)
        _run_extra(extra, timing)
    for entry in order[len(graph):]:
        _run_entry(entry, inp, sols, timing, step, progress, None if sols else t0)
    return sols, amb, unchecked


def _run_entry(entry: registry.Estimator, inp: EstimatorInput, sols: dict, timing: dict, step, progress,
               t0: float | None) -> None:
    """Run one registered estimator into `sols` (a failure recorded as a failed solution with its message), its
    time (s, from `t0` when given: the basin search before the first one) into `timing`, and finish its stage."""
    t0 = time.perf_counter() if t0 is None else t0
    if progress is not None and progress.enabled:
        inp = replace(inp, progress=lambda f: progress.within(entry.stage, f))
    try:
        sols[entry.name] = entry.runner(inp)
    except Exception as exc:  # noqa: BLE001 - an estimator's failure must not lose the run
        sols[entry.name] = _failed_solution(inp.parts.problem, f"{entry.description} failed: "
                                                              f"{type(exc).__name__}: {exc}")
    timing[entry.timing_key] = time.perf_counter() - t0
    step(entry.stage)


def _check_all(parts: ProblemParts, fc: FusionConfig, sols: dict, unchecked: dict, timing: dict) -> None:
    """The false-fix checks of the factor graph's solutions in `sols` (when fusion.integrity), in place; the
    solutions before them into `unchecked`, their time (s) added to timing["fusion_integrity"]."""
    if not fc.integrity:
        return
    t0 = time.perf_counter()
    cache = {}
    for entry in registry.registered():
        if entry.graph and entry.name in sols:
            unchecked[entry.name] = sols[entry.name]
            sols[entry.name] = _checked(parts, sols[entry.name], fc, causal=entry.causal, cache=cache)
    timing["fusion_integrity"] = timing.get("fusion_integrity", 0.0) + time.perf_counter() - t0


def _run_extra(extra: dict, timing: dict) -> None:
    """Each function of `extra` ({name: function of nothing}) replaced by its result, its time (s) in
    timing["fusion_<name>"]."""
    for name, fn in list(extra.items()):
        t0 = time.perf_counter()
        extra[name] = fn()
        timing[f"fusion_{name}"] = time.perf_counter() - t0


def _solve_graph_forked(graph: list, inp: EstimatorInput, sols: dict, unchecked: dict, timing: dict, step, progress,
                        t0: float, extra: dict) -> None:
    """The factor graph's solvers and their false-fix checks on two cores: the first solver (with the basin search's
    time `t0`), its check and the `extra` functions (`_run_extra`) in a forked child, which sends back (solutions,
    unchecked solutions, timing, extra results) pickled, the others and their checks here meanwhile. The solvers and
    checks are independent given the problem (each check computes what its cache would have shared: the same
    numbers), so the results are those of the sequential order, filled into `sols` and `unchecked` in it. timing
    gets each stage's own time and ``fusion_overlap``, the sum of the stages' times minus the wall time from `t0`
    to the join: the seconds gained. A child that fails to deliver (killed, an unpicklable result) is run again
    here."""
    from rapins_grav.mission.forked import Forked

    first, rest = graph[:1], graph[1:]
    parts, fc = inp.parts, inp.fc

    def child():                                       # no bar in the child
        c_sols, c_unchecked, c_timing = {}, {}, {}
        for entry in first:
            _run_entry(entry, replace(inp, progress=None), c_sols, c_timing, lambda label: None, None, t0)
        _check_all(parts, fc, c_sols, c_unchecked, c_timing)
        _run_extra(extra, c_timing)
        return c_sols, c_unchecked, c_timing, extra

    job = Forked(child)
    p_sols, p_unchecked, p_timing = {}, {}, {}
    try:
        for entry in rest:
            _run_entry(entry, inp, p_sols, p_timing, step, progress, None)
        _check_all(parts, fc, p_sols, p_unchecked, p_timing)
        ok, got = job.result()
    finally:
        job.cancel()                                   # an exception here (an interrupt): end the child too
    if ok:
        c_sols, c_unchecked, c_timing, c_extra = got
        extra.update(c_extra)
        for entry in first:
            step(entry.stage)
    else:                                              # the child did not deliver: its work here
        c_sols, c_unchecked, c_timing = {}, {}, {}
        for entry in first:
            _run_entry(entry, inp, c_sols, c_timing, step, progress, None)
        _check_all(parts, fc, c_sols, c_unchecked, c_timing)
        _run_extra(extra, c_timing)
    wall = time.perf_counter() - t0
    stages = sum(c_timing.values()) + sum(p_timing.values())
    for e in graph:
        src_s, src_u = (c_sols, c_unchecked) if e in first else (p_sols, p_unchecked)
        sols[e.name] = src_s[e.name]
        if e.name in src_u:
            unchecked[e.name] = src_u[e.name]
    for t in (c_timing, p_timing):
        for k, v in t.items():
            timing[k] = timing.get(k, 0.0) + v
    timing["fusion_overlap"] = max(stages - wall, 0.0)
