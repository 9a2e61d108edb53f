"""The fusion stage of a run: build the FusionProblem, run the factor graph's solvers and the baselines, evaluate.

`run_fusion` is called by `mission.run.run_scenario` when a scenario has a `[fusion]` table (see
`mission.fusion_config`). It builds a `FusionProblem` from what the navigator knows (`mission.measurement`), runs
the batch smoother (post-mission) and the fixed-lag smoother (online) and the baselines asked for, and evaluates
them against the truth (`mission.evaluate`). The model, the noise budget and the measured diagnoses are in
docs/fusion.md.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace

import numpy as np
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.estimation.ambiguity import basin_search
from rapins_grav.estimation.problem import FusionProblem, FusionSolution
from rapins_grav.estimation.batch import smooth_batch
from rapins_grav.estimation.fixed_lag import smooth_fixed_lag
from rapins_grav.mission.evaluate import evaluate_fusion
from rapins_grav.mission.fusion_config import ESTIMATORS, SOLVERS, FusionConfig
from rapins_grav.mission.measurement import I_E, I_N, ProblemParts, build_problem
from rapins_grav.mission.scenario import Scenario


@dataclass(frozen=True)
class FusedRun:
    """What the run merges: the epoch-wise Dataset, the summary blocks and the timing (s)."""

    dataset: xr.Dataset
    summary: dict
    timing: dict


def _basin(parts: ProblemParts, fc: FusionConfig):
    """Run the basin search if asked; returns (BasinResult | None, offset, posterior sigma of the offset, m).
    It searches the initial offset on the temporal twin (the map error as correlated noise in its window)."""
    p = parts.temporal
    run = fc.basin_search is True or (fc.basin_search == "auto"
                                      and parts.prior_position_sigma_m > fc.basin_auto_fraction
                                      * parts.field_length_m)
    if not run:
        return None, None, None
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


def run_baseline(name: str, parts: ProblemParts):
    """One classical baseline on the run's data with the defaults of docs/fusion.md ("Baselines"). The baselines
    model the map error as a state in time (the temporal twin of the problem)."""
    p = parts.temporal
    n = parts.noise
    if name == "tercom":
        from rapins_grav.estimation.baselines.tercom import tercom

        radius = max(3000.0, 3.0 * parts.prior_position_sigma_m)
        step = 100.0 if radius <= 6000.0 else radius / 60.0        # at most ~121 x 121 offsets
        return tercom(p, window_s=3600.0, search_radius_m=radius, grid_step_m=step, track=True,
                      model_sigma_mgal=n["map_error_state_sigma_mgal"])
    if name == "iccp":
        from rapins_grav.estimation.baselines.iccp import iccp

        return iccp(p, window_s=1800.0)
    if name == "pmf":
        from rapins_grav.estimation.baselines.pmf import pmf

        return pmf(p)
    if name == "ekf":
        from rapins_grav.estimation.baselines.ekf import ekf

        return ekf(p)
    raise InputError(f"unknown estimator {name!r} (known: {', '.join(ESTIMATORS)})", key="fusion.estimators")


def run_fusion(sc: Scenario, *, traj, nav, gains, env, meas, progress=None, faults=None) -> FusedRun:
    """Fuse the run of scenario `sc`: build the problem from what the navigator knows (`nav`, `meas`, the map of
    `env`, the route's cruise speed), run the estimators of `[fusion].estimators`, evaluate them against the truth
    `traj` (the only use of the truth here, after the estimators).

    Dataset (dimension `epoch_time`, s) and summary blocks: see `mission.evaluate.evaluate_fusion`; timing keys
    fusion_problem, fusion_batch, fusion_online, estimator_<name>, fusion_eval (s). `faults`: the injected faults
    (run.Simulation.faults), for the evaluation of the blunder screen.
    """
    fc = sc.fusion
    step = (lambda label: progress.step(label)) if progress is not None else (lambda label: None)
    timing = {}
    t0 = time.perf_counter()
    parts = build_problem(sc, nav=nav, env=env, meas=meas, gains=gains)
    timing["fusion_problem"] = time.perf_counter() - t0
    sols, amb, unchecked = _solve(parts, fc, timing, step, progress)
    t0 = time.perf_counter()
    dsv, summary = evaluate_fusion(parts, fc, sols, amb, traj=traj, nav=nav, env=env, timing=timing,
                                   faults=faults, unchecked=unchecked)
    timing["fusion_eval"] = time.perf_counter() - t0
    step("fusion: evaluation")
    return FusedRun(dsv, summary, timing)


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
    return check_integrity(p, parts.temporal, sol, map_cov=parts.map_error_cov, nuisance_states=nuis,
                           nuisance_sigma_mgal=float(parts.noise.get("gravimeter_bias_prior_mgal", 0.0)),
                           cfg=fc.integrity_config(causal), verify_window_s=fc.integrity_verify_window_s,
                           cache=cache)


def _solve(parts: ProblemParts, fc: FusionConfig, timing: dict, step, progress=None
           ) -> tuple[dict, dict | None, dict]:
    """Run the estimators; a failing one is recorded with its message, the others go on. Returns (solutions by
    estimator name, the basin-search summary or None, the factor-graph solutions before the false-fix check).
    `progress`: the run's bar (mission.progress.Progress), advanced within the smoothers' stages by their per-epoch
    / per-iteration callbacks."""
    p = parts.problem
    online_cb = batch_cb = None
    if progress is not None and progress.enabled:
        online_cb = lambda k, n: progress.within("fusion: fixed-lag smoother", (k + 1) / max(n, 1))  # noqa: E731
        calls = [0]

        def batch_cb(iteration, cost):  # the number of iterations is not known ahead: approach the end
            calls[0] += 1
            progress.within("fusion: batch smoother", calls[0] / (calls[0] + 8.0))
    # batch (with the basin search, if any)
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
    sols, unchecked = {}, {}
    if "batch" in fc.solvers:
        try:
            sols["batch"] = smooth_batch(p, initial_offset=offset, max_iterations=40, cost_rtol=1e-9,
                                          monitor=fc.monitor_config(), progress=batch_cb)
        except Exception as exc:  # noqa: BLE001 - a solver failure must not lose the run
            sols["batch"] = _failed_solution(p, f"batch smoother failed: {type(exc).__name__}: {exc}")
    timing["fusion_batch"] = time.perf_counter() - t0
    step("fusion: batch smoother")

    # online: the fixed-lag smoother; after a basin search it starts from the chosen basin
    t0 = time.perf_counter()
    if "online" in fc.solvers:
        p_on = p
        if offset is not None and not basin.ambiguous:
            x0 = p.prior_mean.copy()
            x0[I_N] += offset[0]
            x0[I_E] += offset[1]
            p0 = p.prior_cov.copy()
            p0[I_N, :] = p0[:, I_N] = 0.0
            p0[I_E, :] = p0[:, I_E] = 0.0
            p0[I_N, I_N] = p0[I_E, I_E] = post_sigma ** 2
            p_on = replace(p, prior_mean=x0, prior_cov=p0)
        try:
            sols["online"] = smooth_fixed_lag(p_on, lag_s=fc.lag_s, monitor=fc.monitor_config(), progress=online_cb)
        except Exception as exc:  # noqa: BLE001
            sols["online"] = _failed_solution(p, f"fixed-lag smoother failed: {type(exc).__name__}: {exc}")
    timing["fusion_online"] = time.perf_counter() - t0
    step("fusion: fixed-lag smoother")
    if fc.integrity:
        t0 = time.perf_counter()
        cache = {}
        for name in [n for n in SOLVERS if n in sols]:
            unchecked[name] = sols[name]
            sols[name] = _checked(parts, sols[name], fc, causal=name == "online", cache=cache)
        timing["fusion_integrity"] = time.perf_counter() - t0

    # classical baselines on the same problem
    for name in fc.estimators:
        if name in SOLVERS:
            continue
        t0 = time.perf_counter()
        try:
            sols[name] = run_baseline(name, parts)
        except Exception as exc:  # noqa: BLE001 - a baseline failure must not lose the run
            sols[name] = _failed_solution(p, f"{name} failed: {type(exc).__name__}: {exc}")
        timing[f"estimator_{name}"] = time.perf_counter() - t0
        step(f"estimator {name}")

    return sols, amb, unchecked
