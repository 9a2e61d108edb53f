"""`rapins-grav bench` (`make bench`): the hot paths as rates, each beside a reference measured in the same call.

Not a test: numbers, not pass/fail. A shared or loaded machine slows everything down by a common factor, so every
row carries a reference timed in the same call (the navigator against the same loop in plain Python, the batched
error-model discretization against one matrix exponential per epoch, the online and the batch smoother against
the engine on the same graphs -- every update or linear solve they handed to GTSAM, replayed bare, the online one
reading the newest key's marginal each epoch as an online solution must, the batch one with the marginals the batch
reports (the cheaper of GTSAM's per-key route and one pass over the Bayes tree), both in CPU time --, the sweep against one
mission in this process): the ratios can be compared across commits and machines, the absolute figures only on the
same quiet machine. The load average is printed with the table.

`rapins-grav bench --memory [--scenario S] [--set k=v ...] [--limit-gb G]` runs one mission in a fresh subprocess
and reports its peak resident memory (resource.getrusage of that process: ru_maxrss), e.g. for a 30-day transit.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from rapins_grav.studies.bench_memory import memory_main
from rapins_grav.studies.bench_solvers import (Captured, bench_batch, bench_demo, bench_fixed_lag, bench_gtsam_floor,
                                               best_of)

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"


def _si(x: float, unit: str = "") -> str:
    """1234567 -> '1.23 M' (engineering prefix, 3 significant digits)."""
    for f, p in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= f:
            return f"{x / f:.3g} {p}{unit}"
    return f"{x:.3g} {unit}".rstrip()


def _xrt(x: float) -> str:
    return f"{x:,.0f} x real time"


# ---- the hot paths

def bench_navigator(hours: float = 24.0, repeats: int = 3, ref_steps: int = 300) -> dict:
    """The RAPINS navigator (numba kernel) on the paper's damped scenario, and the same per-step loop as plain
    Python (the kernel's py_func) over `ref_steps` steps."""
    from rapins_grav.ins import navigator_kernel
    from rapins_grav.ins.rapins import damping_gains, navigate
    from rapins_grav.ins.sensors import realize_sensor_errors
    from rapins_grav.ins.trajectory import sample_plan, sample_times
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.scenario import parse_scenario

    def setup(h):
        # the reference is a few steps long: a 1 s output interval (its 1 s step) keeps it a valid scenario
        sc = parse_scenario(load_scenario(SCENARIOS / "paper_damped.toml",
                                          [f"duration_h={h}", "simulation.output_interval_s=1"]))
        traj = sample_plan(sc.route.plan, sample_times(sc.step_s, h * 3600.0))
        sens = realize_sensor_errors(sc.sensors, traj.time_s, -traj.h_m, 20.0, 1)
        return sc, traj, sens, damping_gains(sc.damping, float(traj.lat_rad[0]))

    sc, traj, sens, gains = setup(hours)
    nav = navigate(traj, sens, sc.initial_errors, gains)  # JIT warm-up (cached on disk after the first call)
    t = best_of(lambda: navigate(traj, sens, sc.initial_errors, gains), repeats)
    steps = int(traj.time_s.size)
    rsc, rtraj, rsens, rgains = setup(ref_steps * sc.step_s / 3600.0)
    kernel = navigator_kernel.navigate_steps
    navigator_kernel.navigate_steps = kernel.py_func
    try:
        t_ref = best_of(lambda: navigate(rtraj, rsens, rsc.initial_errors, rgains), 2)  # 1st: helpers compile
    finally:
        navigator_kernel.navigate_steps = kernel
    return {"hours": hours, "steps": steps, "seconds": t, "steps_per_s": steps / t, "x_real_time": hours * 3600 / t,
            "ref_steps": int(rtraj.time_s.size), "ref_steps_per_s": rtraj.time_s.size / t_ref,
            "scenario": sc, "nav": nav, "gains": gains}


def bench_error_model(sc, nav, gains, *, epoch_s: float = 60.0, ref_epochs: int = 60) -> dict:
    """The error model's discretization (Van Loan, batched matrix exponentials) of every fusion epoch along the
    navigator's track of scenario `sc` (mission.scenario.Scenario), against one exponential per epoch in a Python
    loop over `ref_epochs` epochs."""
    import scipy.linalg

    from rapins_grav.ins import error_model as em

    params = em.params_from_config(sc.sensors, gains, 20.0, 0.0, step_s=sc.step_s)
    track = em.track_from_navigator(nav)
    step = int(round(epoch_s / sc.step_s))
    idx = np.arange(0, nav.time_s.size, step)
    t = best_of(lambda: em.epoch_transitions(params, track, idx, substeps=1), 2)
    epochs = idx.size - 1
    # reference: the same exact discretization, one epoch at a time (scipy expm of one 2n x 2n matrix each)
    sub = em.Track(*(getattr(track, f)[idx[:ref_epochs]] for f in em.Track.__dataclass_fields__))
    F, Q = em.continuous_model(params, sub)
    n = F.shape[1]

    def one_by_one():
        for i in range(ref_epochs):
            M = np.zeros((2 * n, 2 * n))
            M[:n, :n], M[:n, n:], M[n:, n:] = -F[i] * epoch_s, Q[i] * epoch_s, F[i].T * epoch_s
            scipy.linalg.expm(M)

    t_ref = best_of(one_by_one, 1)
    return {"epochs": epochs, "seconds": t, "epochs_per_s": epochs / t,
            "x_real_time": (nav.time_s[idx[-1]] - nav.time_s[0]) / t, "ref_epochs_per_s": ref_epochs / t_ref,
            "states": n}


def bench_map_lookups(n: int = 1_000_000) -> dict:
    """Map look-ups with value and both gradients (bicubic, numba), against scipy's RectBivariateSpline (value and
    the two derivatives) on the same 1' grid."""
    import scipy.interpolate

    from rapins_grav.gravity.interp import benchmark_interp

    t = benchmark_interp(n)
    rng = np.random.default_rng(0)
    lat, lon = np.linspace(10.0, 20.0, 601), np.linspace(125.0, 135.0, 601)
    spl = scipy.interpolate.RectBivariateSpline(lat, lon, rng.normal(0.0, 30.0, (601, 601)), kx=3, ky=3)
    m = max(n // 10, 1000)
    qa, qo = rng.uniform(10.0, 20.0, m), rng.uniform(125.0, 135.0, m)
    t_ref = best_of(lambda: (spl.ev(qa, qo), spl.ev(qa, qo, dx=1), spl.ev(qa, qo, dy=1)), 2)
    return {"points": n, "seconds": t, "per_s": n / t, "ref_per_s": m / t_ref}


def bench_mission(scenario: str = "survey_lawnmower.toml", hours: float | None = None) -> dict:
    """`rapins-grav run` end to end in this process (simulation, every estimator, outputs, figures), with the
    stage timing of its summary.json and the problems its smoothers solved (``calls``: {function name: (problem,
    keyword arguments)}, for `bench_batch` and `bench_fixed_lag`)."""
    from rapins_grav.mission.outputs import run_to_folder

    overrides = [f"duration_h={hours}"] if hours else []
    with tempfile.TemporaryDirectory() as tmp, Captured() as cap:
        t0 = time.perf_counter()
        res, _ = run_to_folder(SCENARIOS / scenario, tmp, overrides=overrides)
        t = time.perf_counter() - t0
    s = res.summary
    ts = s["timing_s"]
    epochs = res.dataset.sizes.get("epoch_time", 0)
    return {"scenario": s["scenario"], "hours": s["duration_h"], "seconds": t, "timing": ts, "epochs": int(epochs),
            "batch_iterations": (s.get("batch") or {}).get("iterations"), "calls": cap.calls}


def bench_model_grid(region=(20.0, 30.0, 126.0, 136.0), spacing_arcmin: float = 2.0, *, cold: bool = False,
                     workers: int | None = None, max_degree: int = 360) -> dict:
    """`map make --model egm96` of a 10 x 10 deg grid at 2' (degree 360): seconds with the cached coefficients and,
    with `cold`, from nothing (the coefficient recovery in a fresh temporary cache, `workers` processes)."""
    from rapins_grav.gravity import models
    from rapins_grav.gravity import model_grids, model_recovery

    req = models.GridRequest("egm96", region, spacing_arcmin, "anomaly", max_degree)
    out = {}
    if cold:
        old = os.environ.get("RAPINS_GRAV_CACHE_DIR")
        with tempfile.TemporaryDirectory() as tmp:
            os.environ["RAPINS_GRAV_CACHE_DIR"] = tmp
            try:
                t0, c0 = time.perf_counter(), os.times()
                model_grids.model_grid(req, workers=workers)
                out["cold_s"] = time.perf_counter() - t0
                c1 = os.times()   # the worker processes' CPU (reaped when the pool closes) and this process's
                out["cold_cpu_s"] = (c1.children_user + c1.children_system + c1.user + c1.system
                                     - c0.children_user - c0.children_system - c0.user - c0.system)
                out["cold_workers"] = workers or model_recovery.default_workers()
            finally:
                if old is None:
                    os.environ.pop("RAPINS_GRAV_CACHE_DIR", None)
                else:
                    os.environ["RAPINS_GRAV_CACHE_DIR"] = old
    models.coefficients("egm96", max_degree, workers=workers, progress=True)      # warm the cache if needed
    t0 = time.perf_counter()
    ds = model_grids.model_grid(req)
    out["warm_s"] = time.perf_counter() - t0
    out["nodes"] = int(ds.sizes["lat"] * ds.sizes["lon"])
    out["synthesis_s"] = float(ds.attrs["timing_synthesis_s"])
    return out


def bench_residual(scenario: str = "real_egm96_philippine_sea.toml", repeats: int = 3) -> dict:
    """The residual of a real-data scenario over its route's corridor (gravity.residual), as a run makes it: best
    wall time and the peak of memory allocated during the synthesis (tracemalloc, which numpy reports to)."""
    import tracemalloc

    from rapins_grav.gravity import residual as res_mod
    from rapins_grav.ins.trajectory import sample_plan, sample_times
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.scenario import parse_scenario

    sc = parse_scenario(load_scenario(REPO / "scenarios" / scenario))
    gc = sc.gravity
    traj = sample_plan(sc.route.plan, sample_times(sc.step_s, sc.duration_s, sc.source), sc.source)
    n = gc.model.max_degree if gc.model is not None else None
    spec = res_mod.ResidualSpec("tscherning_rapp", gc.residual_sigma_mgal or None, None, n) \
        if gc.residual_model == "tscherning_rapp" else \
        res_mod.ResidualSpec("markov2", gc.residual_sigma_mgal, gc.residual_corr_km)
    best, peak, stats = float("inf"), 0, None
    for k in range(repeats):
        tracemalloc.start()
        t0 = time.perf_counter()
        _, stats = res_mod.synthesize_residual(spec, traj.lat_rad, traj.lon_rad, seed=k)
        best = min(best, time.perf_counter() - t0)
        peak = max(peak, tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    return {"hours": sc.duration_h, "seconds": best, "peak_mb": peak / 1e6, "nodes": stats.nodes,
            "sigma_mgal": stats.sigma_mgal, "half_value_km": stats.half_value_km}


def main_real(args=None) -> int:
    """`rapins-grav bench --real [--cold]`: the real-field figures (model grid, residual)."""
    rows = []
    g = bench_model_grid(cold=bool(getattr(args, "cold", False)))
    rows.append((f"EGM96 to 360, 10 x 10 deg at 2' ({g['nodes']} nodes), cached coefficients",
                 f"{g['warm_s']:.2f} s  (synthesis {g['synthesis_s']:.2f} s)"))
    if "cold_s" in g:
        w = g["cold_workers"]
        rows.append((f"  the same from nothing (coefficient recovery, {w} process{'es' if w > 1 else ''})",
                     f"{g['cold_s']:.1f} s wall, {g['cold_cpu_s']:.1f} s CPU (on {w} idle cores: "
                     f"~{g['cold_cpu_s'] / w:.0f} s)"))
    r = bench_residual()
    rows.append((f"residual of real_egm96_philippine_sea ({r['hours']:g} h route, {r['nodes']} FFT nodes)",
                 f"{r['seconds']:.2f} s, peak {r['peak_mb']:.0f} MB  (sigma {r['sigma_mgal']:.2f} mGal, "
                 f"half-value {r['half_value_km']:.1f} km)"))
    w = max(len(k) for k, _ in rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(f"rapins-grav real-field benchmark on {os.cpu_count()} cores, load average {load:.1f} (best of repeats, "
          "wall clock)")
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
    return 0


def bench_sweep(n_points: int = 2, runs: int = 2, hours: float = 2.0, workers: int | None = None) -> dict:
    """Missions per minute of a small sweep (the resolution sweep's missions: survey, all six estimators) on the
    local worker processes, against one such mission run in this process first."""
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.run import run_scenario
    from rapins_grav.mission import estimators as registry
    from rapins_grav.studies.sweep import load_sweep, run_sweep

    estimators = json.dumps(list(registry.names()))     # every registered estimator (a TOML array)
    res_values = [1.0, 2.0, 0.5, 5.0, 0.25][:n_points]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench_sweep.toml"
        path.write_text(f'name = "bench_sweep"\nbase = "{SCENARIOS / "survey_lawnmower.toml"}"\nruns = {runs}\n'
                        f'seed = 1\n[grid]\n"gravity.map_resolution_arcmin" = {res_values}\n'
                        f'[set]\nduration_h = {hours}\n"fusion.estimators" = {estimators}\n')
        cfg = load_scenario(SCENARIOS / "survey_lawnmower.toml",
                            [f"duration_h={hours}", f"fusion.estimators={estimators}"])
        import contextlib
        import io

        with contextlib.redirect_stderr(io.StringIO()):  # the baselines' warnings
            run_scenario(cfg, seed=12345)                # warm-up: the area's field and map, compiled kernels
            t0 = time.perf_counter()
            run_scenario(cfg, seed=12346)
            t_one = time.perf_counter() - t0
        oc = run_sweep(load_sweep(path), Path(tmp) / "out", workers=workers, progress=False)
    n = oc.n_ran
    workers = workers or os.cpu_count() or 1
    return {"missions": n, "hours": hours, "seconds": oc.elapsed_s, "per_min": 60.0 * n / oc.elapsed_s,
            "one_per_min": 60.0 / t_one, "workers": min(workers, n), "failed": oc.n_failed}


W0, W1 = 54, 50     # widths of the first two columns of the table (a longer cell still stands apart)

_TOTALS = ("total_run", "run_and_outputs", "outputs", "startup", "command", "imports", "result_nc", "figures",
           "outputs_overlap", "breakdown")   # timing_s keys that are not stages


def table_row(cells) -> str:
    """One row of the table as it is measured (the table streams, so widths cannot adapt): the first two columns
    padded to W0, W1 and the cells always separated by " | ", so that a cell longer than its column stands apart."""
    a, b, c = cells
    return f"  {a:<{W0}} | {b:<{W1}} | {c}"


def mission_stages(timing: dict, seconds: float, *, min_s: float = 0.05) -> str:
    """The parts of a mission's `seconds` (its wall time, as bench_mission measures it) from its summary's
    timing_s: the run's stages of at least `min_s` each, the smaller ones together, the rest of the run, loading
    and checking the scenario, the outputs and what is left: the listed numbers add up to `seconds`."""
    stages = {k: v for k, v in timing.items() if k not in _TOTALS}
    big = [(k, v) for k, v in stages.items() if v >= min_s]
    small = sum(v for v in stages.values() if v < min_s)
    parts = big + [(f"{len(stages) - len(big)} stages < {min_s:g} s", small)] * (len(big) < len(stages))
    run = timing.get("total_run", sum(stages.values()))
    parts.append(("rest of the run", run - sum(stages.values())))
    parts += [("load and check", timing.get("startup", 0.0)), ("outputs", timing.get("outputs", 0.0))]
    parts.append(("other", seconds - run - timing.get("startup", 0.0) - timing.get("outputs", 0.0)))
    return ", ".join(f"{k} {v:.2f}" for k, v in parts if abs(v) >= 0.005) + f" = {seconds:.2f} s"


def demo_row(dm: dict, fl: dict, floor: dict, load: float) -> tuple[str, str, str]:
    """The `make demo` row: its wall time against the two references of the same call, named so that neither can
    be taken for the other -- the synthetic chain's bare IncrementalFixedLagSmoother loop (issue 18's "bare loop",
    `bench_gtsam_floor`: one 24-state process factor and one scalar factor per epoch, the newest key's marginal
    read) and the online solver's engine floor on the demo's own graph (its updates replayed bare with the
    marginal, `bench_fixed_lag`) --, each over the demo's epochs, and the timing_s breakdown of its summary.

    Parameters
    ----------
    dm : dict
        `bench_demo`'s result: seconds (wall, s), epochs, loop_seconds (the chain loop over them, s), breakdown.
    fl : dict
        `bench_fixed_lag`'s result on the same scenario: bare_ms_per_epoch (ms) and updates.
    floor : dict
        `bench_gtsam_floor`'s result: ms_per_epoch (ms).
    load : float
        The 1-minute load average when the demo ended.

    Returns
    -------
    (str, str, str)
        The table's three cells.
    """
    K = dm["epochs"]
    own_s = fl["bare_ms_per_epoch"] * K / 1e3
    return (f"make demo end to end (rapins-grav run, {K} epochs)", f"{dm['seconds']:.2f} s wall, load {load:.1f}",
            f"demo / synthetic-chain bare loop {dm['seconds'] / dm['loop_seconds']:.1f} "
            f"({floor['ms_per_epoch']:.2f} ms/epoch x {K} = {dm['loop_seconds']:.2f} s); "
            f"demo / online solver's engine floor on the demo's own graph {dm['seconds'] / own_s:.1f} "
            f"({fl['updates']} updates replayed bare: {fl['bare_ms_per_epoch']:.2f} ms/epoch x {K} = {own_s:.2f} s); "
            + ", ".join(f"{k} {v:.2f}" for k, v in dm["breakdown"].items()))


def main(args=None) -> int:
    if getattr(args, "memory", False):
        return memory_main(args)
    if getattr(args, "real", False):
        return main_real(args)
    quick = bool(getattr(args, "quick", False))
    from threadpoolctl import threadpool_limits

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    rows: list[tuple[str, str, str]] = []
    t_all = time.perf_counter()

    def show(row):
        rows.append(row)
        print(table_row(row), flush=True)

    print(f"rapins-grav bench: {os.cpu_count()} cores, load average {load:.1f} (on a loaded machine every figure is "
          "slower by a common factor: compare the reference column)")
    print(table_row(("hot path", "rate", "reference measured in the same call")))
    with threadpool_limits(limits=1, user_api="blas"):  # as in a run
        nav = bench_navigator(12.0 if quick else 24.0)
        show((f"navigator, {nav['hours']:g} h at 1 s ({nav['steps']:,} steps)",
              f"{_si(nav['steps_per_s'], 'steps/s')}, {_xrt(nav['x_real_time'])}",
              f"plain Python loop ({nav['ref_steps']} steps): {_si(nav['ref_steps_per_s'], 'steps/s')} -> numba "
              f"{nav['steps_per_s'] / nav['ref_steps_per_s']:.0f} x"))
        em = bench_error_model(nav["scenario"], nav["nav"], nav["gains"])
        show((f"error-model discretization, {em['epochs']} epochs of 60 s",
              f"{_si(em['epochs_per_s'], 'epochs/s')}, {_xrt(em['x_real_time'])}",
              f"one {2 * em['states']}x{2 * em['states']} expm per epoch: {_si(em['ref_epochs_per_s'], 'epochs/s')} "
              f"-> batched {em['epochs_per_s'] / em['ref_epochs_per_s']:.1f} x"))
        mp = bench_map_lookups(200_000 if quick else 1_000_000)
        show((f"map look-ups with gradients, {mp['points']:,} points", f"{_si(mp['per_s'], 'points/s')}",
              f"scipy RectBivariateSpline (value + 2 gradients): {_si(mp['ref_per_s'], 'points/s')} -> "
              f"{mp['per_s'] / mp['ref_per_s']:.1f} x"))
        ms = bench_mission(hours=8.0 if quick else None)
        ts, K, T = ms["timing"], max(ms["epochs"], 1), ms["hours"] * 3600.0
        if "smooth_batch" in ms["calls"]:
            bt = bench_batch(*ms["calls"]["smooth_batch"])
            show((f"batch smoother ({K} epochs, {ms['hours']:g} h), CPU time",
                  f"{bt['ms_per_epoch']:.2f} ms/epoch, {_xrt(T / bt['seconds'])}",
                  f"the same {bt['solves']} linear solves bare in GTSAM {bt['solves_ms_per_epoch']:.2f} ms/epoch "
                  f"+ the marginals it reports, the cheaper of GTSAM's per-key "
                  f"{bt['marginals_gtsam_ms_per_epoch']:.2f} and one pass over the Bayes tree "
                  f"{bt['marginals_tree_ms_per_epoch']:.2f}: {bt['bare_ms_per_epoch']:.2f} ms/epoch -> batch / bare "
                  f"{bt['ratio']:.2f} (/ solves alone {bt['ratio_solves']:.2f})"))
        if "smooth_fixed_lag" in ms["calls"]:
            fl = bench_fixed_lag(*ms["calls"]["smooth_fixed_lag"])
            show((f"online (fixed-lag) smoother ({K} epochs), CPU time",
                  f"{fl['ms_per_epoch']:.2f} ms/epoch, {_xrt(T / fl['seconds'])}",
                  f"its {fl['updates']} updates replayed bare, newest key's marginal each epoch: "
                  f"{fl['bare_ms_per_epoch']:.2f} ms/epoch ({fl['bare_no_marginal_ms_per_epoch']:.2f} without) "
                  f"-> online / bare {fl['ratio']:.2f}"))
            n = ms["calls"]["smooth_fixed_lag"][0].n_states
            floor = bench_gtsam_floor(K, n=n)
            show((f"  synthetic chain: bare IncrementalFixedLagSmoother", f"{floor['ms_per_epoch']:.2f} ms/epoch "
                  f"({n}-state process + 1 scalar factor, marginal read)",
                  f"online / chain {fl['ms_per_epoch'] / floor['ms_per_epoch']:.2f}"))
            if not quick:                                  # `make demo`: the command, in a subprocess
                dm = bench_demo(SCENARIOS / "survey_lawnmower.toml", floor["ms_per_epoch"])
                show(demo_row(dm, fl, floor, os.getloadavg()[0]))
        show((f"mission end to end: {ms['scenario']} {ms['hours']:g} h", f"{ms['seconds']:.2f} s, "
              f"{_xrt(T / ms['seconds'])}, {ms['seconds'] / ms['hours']:.2f} s per mission hour",
              "stages: " + mission_stages(ts, ms["seconds"])))
    sw = bench_sweep(n_points=2, runs=1 if quick else 3, hours=2.0)
    show((f"small sweep: {sw['missions']} missions of {sw['hours']:g} h, 6 estimators",
          f"{sw['per_min']:.1f} missions/min on {sw['workers']} workers ({1000 / sw['per_min']:.0f} min per 1000)",
          f"one mission in this process: {sw['one_per_min']:.1f} /min -> {sw['per_min'] / sw['one_per_min']:.2f} x"))
    print(f"  (bench total {time.perf_counter() - t_all:.0f} s; load average now {os.getloadavg()[0]:.1f})")
    return 0


def scatter(calls: int = 5, scenario: str = "survey_lawnmower.toml") -> list[dict]:
    """The solver rows of `rapins-grav bench` called `calls` times on one mission's problems (captured from one run
    of `scenario` under scenarios/, the demo's by default): how much their ratios scatter between calls at the
    machine's load (``python -m rapins_grav.studies.benchmark [calls]``). Returns per call the 1-minute load
    average before it and the batch / bare (and / solves alone) and online / bare ratios."""
    problems = bench_mission(scenario)["calls"]
    out = []
    for _ in range(calls):
        load = os.getloadavg()[0]
        bt = bench_batch(*problems["smooth_batch"])
        fl = bench_fixed_lag(*problems["smooth_fixed_lag"])
        out.append({"load": load, "batch": bt["ratio"], "batch_solves": bt["ratio_solves"], "online": fl["ratio"]})
    return out


if __name__ == "__main__":
    import sys

    for r in scatter(int(sys.argv[1]) if len(sys.argv) > 1 else 5):
        print(f"load {r['load']:.1f}: batch / bare {r['batch']:.2f} (/ solves alone {r['batch_solves']:.2f}), "
              f"online / bare {r['online']:.2f}", flush=True)
