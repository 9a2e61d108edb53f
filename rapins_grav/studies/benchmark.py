"""`rapins-grav bench`: time the hot paths on this machine and print the figures.

Not a test: numbers, not pass/fail. Each item reports the best of a few repeats (wall clock).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[2]


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_navigator(hours: float = 48.0, repeats: int = 3) -> dict:
    """The RAPINS navigator alone (numba loop) on the paper's damped scenario."""
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.ins.rapins import damping_gains, navigate
    from rapins_grav.ins.sensors import realize_sensor_errors
    from rapins_grav.ins.trajectory import build_trajectory

    cfg = load_scenario(REPO / "scenarios" / "paper_damped.toml", [f"duration_h={hours}"])
    traj = build_trajectory(cfg["route"], dt_s=cfg["simulation"]["step_s"], duration_s=hours * 3600.0)
    sens = realize_sensor_errors(cfg, traj.time_s, -traj.h_m, 20.0, 1)
    gains = damping_gains(cfg["damping"], float(traj.lat_rad[0]))
    navigate(traj, sens, cfg["initial_errors"], gains)  # JIT warm-up (cached on disk after the first call)
    t = _best(lambda: navigate(traj, sens, cfg["initial_errors"], gains), repeats)
    return {"hours": hours, "steps": int(traj.time_s.size), "seconds": t, "us_per_step": 1e6 * t / traj.time_s.size,
            "x_real_time": hours * 3600.0 / t}


def bench_cli_run(scenario: str, repeats: int = 1) -> float:
    """`rapins-grav run SCENARIO` end to end (simulation, outputs, figures) in this process."""
    from rapins_grav.mission.outputs import run_to_folder

    with tempfile.TemporaryDirectory() as tmp:
        return _best(lambda: run_to_folder(REPO / "scenarios" / scenario, tmp), repeats)


def bench_model_grid(region=(20.0, 30.0, 126.0, 136.0), spacing_arcmin: float = 2.0, *, cold: bool = False,
                     workers: int | None = None) -> dict:
    """`map make --model egm96` of a 10 x 10 deg grid at 2' (degree 360): seconds with the cached coefficients and,
    with `cold`, from nothing (the coefficient recovery in a fresh temporary cache, `workers` processes)."""
    from rapins_grav.gravity import models

    req = models.GridRequest("egm96", region, spacing_arcmin, "anomaly", 360)
    out = {}
    if cold:
        old = os.environ.get("RAPINS_GRAV_CACHE_DIR")
        with tempfile.TemporaryDirectory() as tmp:
            os.environ["RAPINS_GRAV_CACHE_DIR"] = tmp
            try:
                t0 = time.perf_counter()
                models.model_grid(req, workers=workers)
                out["cold_s"] = time.perf_counter() - t0
            finally:
                if old is None:
                    os.environ.pop("RAPINS_GRAV_CACHE_DIR", None)
                else:
                    os.environ["RAPINS_GRAV_CACHE_DIR"] = old
    models.coefficients("egm96", 360, workers=workers, progress=True)      # warm the cache if needed
    t0 = time.perf_counter()
    ds = models.model_grid(req)
    out["warm_s"] = time.perf_counter() - t0
    out["nodes"] = int(ds.sizes["lat"] * ds.sizes["lon"])
    out["synthesis_s"] = float(ds.attrs["timing_synthesis_s"])
    return out


def bench_residual(scenario: str = "real_egm96_philippine_sea.toml", repeats: int = 3) -> dict:
    """The residual of a real-data scenario over its route's corridor (gravity.residual), as a run makes it: best
    wall time and the peak of memory allocated during the synthesis (tracemalloc, which numpy reports to)."""
    import tracemalloc

    from rapins_grav.gravity import residual as res_mod
    from rapins_grav.gravity.environment import gravity_config
    from rapins_grav.ins.trajectory import build_trajectory
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.units import HOUR

    cfg = load_scenario(REPO / "scenarios" / scenario)
    gc = gravity_config(cfg["gravity"], cfg["_source"])
    traj = build_trajectory(cfg["route"], dt_s=cfg["simulation"]["step_s"], duration_s=cfg["duration_h"] * HOUR)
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
    return {"hours": cfg["duration_h"], "seconds": best, "peak_mb": peak / 1e6, "nodes": stats.nodes,
            "sigma_mgal": stats.sigma_mgal, "half_value_km": stats.half_value_km}


def main_real(args=None) -> int:
    """`rapins-grav bench --real [--cold]`: the real-field figures (model grid, residual)."""
    rows = []
    g = bench_model_grid(cold=bool(getattr(args, "cold", False)))
    rows.append((f"EGM96 to 360, 10 x 10 deg at 2' ({g['nodes']} nodes), cached coefficients",
                 f"{g['warm_s']:.2f} s  (synthesis {g['synthesis_s']:.2f} s)"))
    if "cold_s" in g:
        rows.append(("  the same from nothing (coefficient recovery, 2 processes)", f"{g['cold_s']:.1f} s"))
    r = bench_residual()
    rows.append((f"residual of real_egm96_philippine_sea ({r['hours']:g} h route, {r['nodes']} FFT nodes)",
                 f"{r['seconds']:.2f} s, peak {r['peak_mb']:.0f} MB  (sigma {r['sigma_mgal']:.2f} mGal, "
                 f"half-value {r['half_value_km']:.1f} km)"))
    w = max(len(k) for k, _ in rows)
    print(f"rapins-grav real-field benchmark on {os.cpu_count()} cores (best of repeats, wall clock)")
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
    return 0


def main(args=None) -> int:
    if getattr(args, "real", False):
        return main_real(args)
    quick = bool(getattr(args, "quick", False))
    rows = []
    nav = bench_navigator(24.0 if quick else 48.0)
    rows.append((f"navigator, {nav['hours']:g} h at 1 s ({nav['steps']} steps)",
                 f"{nav['seconds']:.3f} s  ({nav['us_per_step']:.2f} us/step, {nav['x_real_time']:.0f}x real time)"))
    rows.append(("rapins-grav run paper_damped (48 h, outputs + figures)", f"{bench_cli_run('paper_damped.toml'):.2f} s"))
    from rapins_grav.gravity.interp import benchmark_interp
    rows.append(("map look-ups with gradients, 1e6 points", f"{benchmark_interp(1_000_000):.3f} s"))
    from rapins_grav.gravity.field import benchmark_synthesis
    rows.append(("spectral truth 300 km x 300 km at 250 m", f"{benchmark_synthesis():.2f} s"))
    survey = REPO / "scenarios" / "survey_lawnmower.toml"
    if survey.exists():
        from rapins_grav.mission.config import load_scenario
        from rapins_grav.mission.run import run_scenario

        cfg = load_scenario(survey, ["duration_h=6"] if quick else [])
        t0 = time.perf_counter()
        res = run_scenario(cfg)
        total = time.perf_counter() - t0
        ts = res.summary["timing_s"]
        hours = cfg["duration_h"]
        rows.append((f"survey_lawnmower {hours:g} h: whole run", f"{total:.2f} s"))
        for key in ("fusion_batch", "fusion_online"):
            if key in ts:
                rows.append((f"  {key}", f"{ts[key]:.2f} s  ({hours * 3600.0 / max(ts[key], 1e-9):.0f}x real time)"))
        if not quick:
            rows.append(("rapins-grav run survey_lawnmower (end to end)", f"{bench_cli_run('survey_lawnmower.toml'):.2f} s"))
    w = max(len(r[0]) for r in rows)
    print(f"rapins-grav benchmark on {os.cpu_count()} cores (best of repeats, wall clock)")
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
    return 0
