"""A scenario parsed once into typed, frozen objects, one per section (`parse_scenario`).

`mission.config.load_scenario` reads the TOML, applies the `--set` overrides (dotted keys) and checks every key of
the sections config.SCHEMA knows (type, range, default); the result is a plain dict, so that sweeps and overrides
keep working on the dotted keys. `parse_scenario` turns it into a `Scenario`: the settings of every stage as the
typed object of the layer that uses it (`ins.specs`, `ins.damping.DampingSpec`, `ins.route_plan.RouteSpec` and
its MotionPlan, `gravity.environment.GravityConfig`, `gravity.faults.FaultConfig`, `mission.fusion_config.
FusionConfig`), after the checks that join keys of several sections (a loop no faster than a navigator step, the
output interval a multiple of the step, the damped period against the Schuler period at the start, the fusion epoch
against the step and the gravimeter). Every error is one InputError naming the file and the dotted key. The stages
below `mission/` read these objects, never the dict; the file name travels as `Scenario.source`.

This module and what it imports at module level need numpy only (no numba, scipy.signal, xarray, gtsam or
matplotlib), so that a bad scenario is refused at once; a [gravity] table reads its area file, and
`check_coverage` (the map covers the planned route) reads the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.gravity.faults import FaultConfig
from rapins_grav.ins.damping import DampingSpec, check_damping
from rapins_grav.ins.specs import (AccelerometerSpec, DepthGaugeSpec, GyroSpec, InitialErrors, LogSpec,
                                   SensorSpec)
from rapins_grav.ins.route_plan import RouteSpec, plan_route
from rapins_grav.ins.trajectory import MAX_SAMPLES, MotionPlan, sample_plan
from rapins_grav.mission import recorded_route
from rapins_grav.mission.route_table import route_spec
from rapins_grav.units import HOUR, MGAL_LIMIT

MAX_CHECK_POINTS = 50_000  # positions of the planned route that the coverage check samples (<= 13 s apart for 72 h)


@dataclass(frozen=True)
class SimulationSpec:
    """The `[simulation]` table: the navigator step `step_s` (s), the sampling `output_interval_s` of result.nc
    (s) and the default run `seed`."""

    step_s: float = 1.0
    output_interval_s: float = 60.0
    seed: int = 0


@dataclass(frozen=True)
class PlannedRoute:
    """The `[route]` table: the validated route and its motion plan over the mission.

    Attributes
    ----------
    spec : ins.route_plan.RouteSpec
        The route (mission.route_table).
    plan : ins.trajectory.MotionPlan
        Its segment plan covering [0, duration]; the truth trajectory is it sampled at the step.
    table : dict
        The table as written (the planner's route writers, the run's `configuration_toml`).
    """

    spec: RouteSpec
    plan: MotionPlan
    table: dict = field(repr=False, compare=False)

    @property
    def speed_m_s(self) -> float:
        """The route's cruise speed, m/s: the V of the current's correlation time L / V, in the simulator and in the
        estimators alike (a property of the route, not of the truth track or of the mission's length)."""
        return self.spec.speed_m_s

    @property
    def depth_m(self) -> float:
        """The route's depth, m."""
        return self.spec.depth_m


@dataclass(frozen=True)
class OutputSpec:
    """The `[output]` table: `figures`, write the run's figures; `map_posterior`, write map_posterior.nc (the map
    corrected by the fused run's map-error nodes, mission.map_posterior)."""

    figures: bool = True
    map_posterior: bool = False


@dataclass(frozen=True)
class Scenario:
    """A scenario parsed and validated: one typed object per section (see the module docstring).

    `gravity` and `fusion` are None when the scenario has no such table. `table` is the resolved configuration
    (defaults filled, without the file name), written into result.nc as `configuration_toml`.
    """

    source: str
    name: str
    description: str
    duration_h: float
    simulation: SimulationSpec
    route: Any                   # PlannedRoute, or mission.recorded_route.RecordedRoute
    initial_errors: InitialErrors
    sensors: SensorSpec
    damping: DampingSpec
    faults: FaultConfig
    output: OutputSpec
    gravity: Any = None          # gravity.environment.GravityConfig | None
    fusion: Any = None           # mission.fusion_config.FusionConfig | None
    table: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def duration_s(self) -> float:
        """The mission's duration, s."""
        return self.duration_h * HOUR

    @property
    def step_s(self) -> float:
        """The navigator step, s."""
        return self.simulation.step_s


def _per_axis(value, n: int, key: str, source: str) -> tuple[float, ...]:
    """A per-axis setting as n floats (a scalar applies to every axis); InputError naming `key` otherwise."""
    if isinstance(value, list):
        if len(value) != n:
            raise InputError(f"expected {n} values, got {len(value)}", file=source, key=key)
        return tuple(float(v) for v in value)
    return (float(value),) * n


def _spec(cls, table: dict, prefix: str, source: str, axes: int = 0):
    """`cls` (a frozen dataclass whose fields are the table's keys) from a resolved table; the per-axis keys
    (tuple fields) expanded to `axes` values."""
    values = {}
    for f in fields(cls):
        v = table[f.name]
        values[f.name] = _per_axis(v, axes, prefix + f.name, source) if axes and "tuple" in str(f.type) else v
    return cls(**values)


def sensor_spec(cfg: dict, source: str) -> SensorSpec:
    """The SensorSpec of the resolved sections [gyro.level], [gyro.rate], [accelerometer], [log], [depth_gauge]."""
    return SensorSpec(gyro_level=_spec(GyroSpec, cfg["gyro"]["level"], "gyro.level.", source, 2),
                      gyro_rate=_spec(GyroSpec, cfg["gyro"]["rate"], "gyro.rate.", source, 1),
                      accelerometer=_spec(AccelerometerSpec, cfg["accelerometer"], "accelerometer.", source, 3),
                      log=_spec(LogSpec, cfg["log"], "log.", source),
                      depth_gauge=_spec(DepthGaugeSpec, cfg["depth_gauge"], "depth_gauge.", source))


def _check_times(cfg: dict, source: str) -> None:
    """The number of navigator steps, the output interval, and loops no faster than a step."""
    dt = cfg["simulation"]["step_s"]
    out_dt = cfg["simulation"]["output_interval_s"]
    duration_s = cfg["duration_h"] * HOUR
    n_steps = duration_s / dt
    if not n_steps >= 1.0:
        raise InputError(f"expected a mission of at least one navigator step (simulation.step_s = {dt:g} s), got "
                         f"{cfg['duration_h']:g} h", file=source, key="duration_h")
    if not n_steps <= MAX_SAMPLES:  # before the trajectory's own check, which names its arguments
        raise InputError(f"{cfg['duration_h']:g} h at a {dt:g} s step is {n_steps:.3g} navigator steps, more than "
                         f"{MAX_SAMPLES:.0e}; use a larger simulation.step_s or a shorter duration_h", file=source,
                         key="simulation.step_s" if dt < 1.0 else "duration_h")
    if out_dt < dt or abs(out_dt / dt - round(out_dt / dt)) > 1e-9:
        raise InputError(f"expected a multiple of simulation.step_s ({dt:g} s), got {out_dt:g} s", file=source,
                         key="simulation.output_interval_s")
    if out_dt > duration_s:
        raise InputError(f"expected at most the mission duration ({duration_s:g} s), got {out_dt:g} s", file=source,
                         key="simulation.output_interval_s")
    for key, value, unit_s in (("depth_gauge.loop_period_s", cfg["depth_gauge"]["loop_period_s"], 1.0),
                               ("damping.natural_period_min", cfg["damping"]["natural_period_min"], 60.0),
                               ("damping.azimuth_time_constant_h", cfg["damping"]["azimuth_time_constant_h"], HOUR)):
        if not value * unit_s >= dt:  # a loop faster than the navigator step cannot be integrated (and overflows)
            raise InputError(f"expected at least one navigator step (simulation.step_s = {dt:g} s), got {value:g} "
                             f"({value * unit_s:g} s)", file=source, key=key)


def _faults(table: dict, source: str) -> FaultConfig:
    """The FaultConfig of the resolved [faults] table: fractions at most 1, sizes at most MGAL_LIMIT (>= 0: the
    schema)."""
    for key in ("map_blunder_fraction", "gravimeter_outlier_fraction"):
        if table[key] > 1.0:
            raise InputError(f"expected a fraction from 0 to 1, got {table[key]!r}", file=source, key=f"faults.{key}")
    for key in ("map_blunder_mgal", "gravimeter_outlier_mgal"):
        if table[key] > MGAL_LIMIT:
            raise InputError(f"expected at most {MGAL_LIMIT:g} mGal, got {table[key]!r}", file=source,
                             key=f"faults.{key}")
    return FaultConfig(**table)


def _gravity(cfg: dict, source: str, dt: float, duration_s: float):
    """The GravityConfig of the [gravity] table (its area read, its map file readable), its gravimeter times
    within the mission."""
    from rapins_grav.gravity.environment import gravity_config

    gc = gravity_config(cfg["gravity"], source)
    for name in ("measurement_interval_s", "filter_time_constant_s"):
        v = getattr(gc.gravimeter, name)
        if not dt <= v <= duration_s:
            raise InputError(f"expected a time from one navigator step ({dt:g} s) to the mission duration "
                             f"({duration_s:g} s), got {v:g} s", file=source, key=f"gravity.gravimeter.{name}")
    if gc.area is not None:
        from rapins_grav.gravity.area import load_area

        load_area(gc.area)
    elif gc.map_file is not None:
        from rapins_grav.files import check_readable

        check_readable(gc.map_file, "NetCDF gravity grid")
    return gc


def _route(table: dict, source: str, duration_s: float):
    """The PlannedRoute (spec and motion plan) of a `[route]` table, or the RecordedRoute (its track read and
    checked) of a `kind = "recorded"` one (mission.recorded_route)."""
    if recorded_route.is_recorded(table):
        return recorded_route.parse_recorded_route(table, source, duration_s)
    spec = route_spec(table, source)
    return PlannedRoute(spec=spec, plan=plan_route(spec, duration_s=duration_s, source=source), table=table)


def parse_scenario(cfg: dict | Scenario) -> Scenario:
    """The Scenario of a configuration resolved by `mission.config.load_scenario` (a Scenario is returned as is).

    Checks, in this order, with one InputError naming the file and the key: the number of navigator steps, the
    output interval, loops no faster than a step, the sensors' per-axis lists, the [faults] fractions (0..1) and
    sizes, the route, the damped period against the Schuler period at the start, the [gravity] table (its keys
    by gravity.environment.GRAVITY_SCHEMA and gravity_config, the gravimeter times, the area or the map file), the
    [fusion] table. The map's coverage of the route is
    `check_coverage`.
    """
    if isinstance(cfg, Scenario):
        return cfg
    src = cfg.get("_source", "<scenario>")
    _check_times(cfg, src)
    dt = float(cfg["simulation"]["step_s"])
    duration_s = cfg["duration_h"] * HOUR
    sensors = sensor_spec(cfg, src)
    faults = _faults(cfg["faults"], src)
    route = _route(cfg["route"], src, duration_s)
    damping = DampingSpec(**cfg["damping"])
    check_damping(damping, route.plan.lat0 if isinstance(route, PlannedRoute) else route.lat0_rad, src)
    if "fusion" in cfg and "gravity" not in cfg:
        raise InputError("a [fusion] table needs a [gravity] table (the map and the gravimeter)", file=src,
                         key="fusion")
    gc = _gravity(cfg, src, dt, duration_s) if "gravity" in cfg else None
    fc = None
    if "fusion" in cfg:
        from rapins_grav.mission.fusion_config import fusion_config

        fc = fusion_config(cfg["fusion"], src, step_s=dt, gravimeter_interval_s=gc.gravimeter.measurement_interval_s,
                           duration_s=duration_s)
    _check_map_posterior(bool(cfg["output"].get("map_posterior")), fc, src)
    return Scenario(source=src, name=cfg["name"], description=cfg["description"], duration_h=cfg["duration_h"],
                    simulation=SimulationSpec(**cfg["simulation"]), route=route,
                    initial_errors=InitialErrors(**cfg["initial_errors"]), sensors=sensors, damping=damping,
                    faults=faults, output=OutputSpec(**cfg["output"]), gravity=gc, fusion=fc,
                    table={k: v for k, v in cfg.items() if not k.startswith("_")})


def _check_map_posterior(wanted: bool, fc, src: str) -> None:
    """output.map_posterior needs map-error nodes: a [fusion] table (`fc`, its FusionConfig, or None) with the
    spatial map-error model."""
    if not wanted:
        return
    if fc is None:
        raise InputError("the posterior map needs a [fusion] table (its map-error nodes)", file=src,
                         key="output.map_posterior")
    if fc.map_error_model != "spatial":
        raise InputError("the posterior map needs fusion.map_error_model = \"spatial\" (map-error nodes), got "
                         f"{fc.map_error_model!r}", file=src, key="output.map_posterior")


def check_coverage(sc: Scenario) -> None:
    """InputError naming the gravity key when the navigator's map does not cover the planned route (sampled at
    up to MAX_CHECK_POINTS positions over the mission); nothing without a [gravity] table."""
    if sc.gravity is None:
        return
    from rapins_grav.gravity.environment import check_track_on_map

    if isinstance(sc.route, recorded_route.RecordedRoute):   # the records on the map, by line
        return recorded_route.check_on_map(sc.gravity, sc.route.track, sc.duration_s, sc.source)
    dt = sc.simulation.step_s
    n_end = int(math.floor(sc.duration_s / dt + 1e-9))  # the last navigator step
    times = np.linspace(0.0, n_end * dt, min(n_end, MAX_CHECK_POINTS) + 1)
    track = sample_plan(sc.route.plan, times, sc.source)
    check_track_on_map(sc.gravity, track.lat_rad, track.lon_rad, times, sc.source)
