"""The checks of a resolved scenario that need no simulation (`check_scenario`), kept apart from the simulator so
that a bad scenario is refused at once: this module and what it imports at module level need numpy only (no numba,
scipy.signal, xarray, gtsam or matplotlib); a [gravity] table with a map file reads that file (xarray, netCDF4)
to check that the route stays on it.
"""

from __future__ import annotations

import math

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.ins.damping import damping_gains
from rapins_grav.ins.trajectory import MAX_SAMPLES, plan_route, sample_plan
from rapins_grav.mission import recorded_route as rec
from rapins_grav.units import HOUR, MGAL_LIMIT

MAX_CHECK_POINTS = 50_000  # positions of the planned route that the coverage check samples (<= 13 s apart for 72 h)


def check_scenario(cfg: dict) -> None:
    """Every check of a resolved scenario that needs no simulation, by the user's keys (one InputError naming the
    file and the key): the number of navigator steps, the output interval, loops no faster than a step, the
    [faults] fractions (0..1) and sizes, the route, the damped period against the Schuler period at the start, the
    [gravity] table (map resolution, gravimeter times, the area or map file, and that the map covers the planned
    route), the [fusion] table. `simulate` makes them before anything else; a sweep makes them for every grid point
    before its first run."""
    src = cfg["_source"]
    dt = cfg["simulation"]["step_s"]
    out_dt = cfg["simulation"]["output_interval_s"]
    duration_s = cfg["duration_h"] * HOUR
    n_steps = duration_s / dt
    if not n_steps >= 1.0:
        raise InputError(f"expected a mission of at least one navigator step (simulation.step_s = {dt:g} s), got "
                         f"{cfg['duration_h']:g} h", file=src, key="duration_h")
    if not n_steps <= MAX_SAMPLES:  # before the trajectory's own check, which names its arguments
        raise InputError(f"{cfg['duration_h']:g} h at a {dt:g} s step is {n_steps:.3g} navigator steps, more than "
                         f"{MAX_SAMPLES:.0e}; use a larger simulation.step_s or a shorter duration_h", file=src,
                         key="simulation.step_s" if dt < 1.0 else "duration_h")
    if out_dt < dt or abs(out_dt / dt - round(out_dt / dt)) > 1e-9:
        raise InputError(f"expected a multiple of simulation.step_s ({dt:g} s), got {out_dt:g} s", file=src,
                         key="simulation.output_interval_s")
    if out_dt > duration_s:
        raise InputError(f"expected at most the mission duration ({duration_s:g} s), got {out_dt:g} s", file=src,
                         key="simulation.output_interval_s")
    for key, value, unit_s in (("depth_gauge.loop_period_s", cfg["depth_gauge"]["loop_period_s"], 1.0),
                               ("damping.natural_period_min", cfg["damping"]["natural_period_min"], 60.0),
                               ("damping.azimuth_time_constant_h", cfg["damping"]["azimuth_time_constant_h"], HOUR)):
        if not value * unit_s >= dt:  # a loop faster than the navigator step cannot be integrated (and overflows)
            raise InputError(f"expected at least one navigator step (simulation.step_s = {dt:g} s), got {value:g} "
                             f"({value * unit_s:g} s)", file=src, key=key)
    for key in ("map_blunder_fraction", "gravimeter_outlier_fraction"):  # (>= 0: the schema)
        if cfg["faults"][key] > 1.0:
            raise InputError(f"expected a fraction from 0 to 1, got {cfg['faults'][key]!r}", file=src,
                             key=f"faults.{key}")
    for key in ("map_blunder_mgal", "gravimeter_outlier_mgal"):
        if cfg["faults"][key] > MGAL_LIMIT:
            raise InputError(f"expected at most {MGAL_LIMIT:g} mGal, got {cfg['faults'][key]!r}", file=src,
                             key=f"faults.{key}")
    lat0, plan, recorded = _route(cfg, duration_s, src)
    damping_gains(cfg["damping"], lat0, src)
    if "fusion" in cfg and "gravity" not in cfg:
        raise InputError("a [fusion] table needs a [gravity] table (the map and the gravimeter)", file=src,
                         key="fusion")
    if "gravity" not in cfg:
        return
    from rapins_grav.gravity.environment import check_track_on_map, gravity_config
    from rapins_grav.gravity.maps import MAX_RESOLUTION_ARCMIN, MIN_RESOLUTION_ARCMIN

    gc = gravity_config(cfg["gravity"], src)
    res = gc.map_resolution_arcmin
    if gc.area is not None and not MIN_RESOLUTION_ARCMIN <= res <= MAX_RESOLUTION_ARCMIN:
        raise InputError(f"expected a map resolution in {MIN_RESOLUTION_ARCMIN:g}..{MAX_RESOLUTION_ARCMIN:g} "
                         f"arcmin, got {res:g}", file=src, key="gravity.map_resolution_arcmin")
    for name in ("measurement_interval_s", "filter_time_constant_s"):
        v = getattr(gc.gravimeter, name)
        if not dt <= v <= duration_s:
            raise InputError(f"expected a time from one navigator step ({dt:g} s) to the mission duration "
                             f"({duration_s:g} s), got {v:g} s", file=src, key=f"gravity.gravimeter.{name}")
    if gc.area is not None:
        from rapins_grav.gravity.area import load_area

        load_area(gc.area)
    elif gc.map_file is not None:
        from rapins_grav.files import check_readable

        check_readable(gc.map_file, "NetCDF gravity grid")
    if "fusion" in cfg:
        from rapins_grav.mission.fusion_config import fusion_config

        fusion_config(cfg["fusion"], src, step_s=dt, gravimeter_interval_s=gc.gravimeter.measurement_interval_s,
                      duration_s=duration_s)
    if recorded is not None:   # its records on the map, by line
        return rec.check_on_map(gc, recorded, duration_s, src)
    n_end = int(math.floor(duration_s / dt + 1e-9))  # the last navigator step
    times = np.linspace(0.0, n_end * dt, min(n_end, MAX_CHECK_POINTS) + 1)
    track = sample_plan(plan, times, src)
    check_track_on_map(gc, track.lat_rad, track.lon_rad, times, src)


def _route(cfg: dict, duration_s: float, src: str):
    """(start latitude rad, the motion plan or None, the recorded track or None) of the scenario's route; a
    recorded track's file is read and checked here."""
    if rec.is_recorded(cfg["route"]):
        rr = rec.parse_recorded_route(cfg["route"], src, duration_s)
        return rr.lat0_rad, None, rr.track
    plan = plan_route(cfg["route"], duration_s=duration_s, source=src)
    return float(plan.lat0), plan, None
