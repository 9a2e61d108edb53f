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


def main(args=None) -> int:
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
