"""The recorded-track mission: `[route] kind = "recorded"`, a real (or exported) cruise as the truth.

    [route]
    kind = "recorded"
    file = "data/cruise.m77t"   # .m77t, .csv or .nc (gravity.track_files); relative to the scenario file's folder
    speed_m_s = 5.0             # the nominal cruise speed, m/s: the current model's and the estimators' V
    depth_m = 100.0             # the vehicle's constant depth, m (default 100 as for every route; a record has none)
    cutoff_period_s = 120.0     # optional: the trajectory filter's cut-off period, s (ins.recorded_motion)
    max_gap_s = 600.0           # optional: a longer time between records is a gap, s (gravity.recorded)
    max_speed_m_s = 25.0        # optional: a faster jump between records is a bad file, m/s

What differs from a simulated route (everything else, the estimators and the outputs, is the same):

* Truth trajectory: `ins.recorded_motion.motion_from_fixes` through the records, time 0 at the first record, to
  `duration_h` (at most the record's length). The records after duration_h still shape the spline.
* Truth gravity along the track: the record's free-air anomaly, linear in time between records (`RecordSampler`
  takes the place of the field in the environment); the recorded anomaly is used as it is, not continued to the
  vehicle's depth. The gravimeter reading is that truth plus the platform gravimeter's errors and the processing
  errors from the INS state, as for a simulated route.
* Gaps: the truth over a gap is unknown. The trajectory bridges it (flagged), the linear bridge of the anomaly
  forces the INS there, and every gravimeter measurement whose filter window (the start-up settling time before
  its input instant) touches a gap is dropped, so the fusion bridges the gap on the INS alone.
* Deflections of the vertical: those of the environment's field (an area's truth or the map grid's FFT deflections,
  as `gravity.environment` makes them): an approximation, since they are not the recorded field's.
* The navigator's map: whatever the `[gravity]` table names (an area, `map_file`, a model grid); every record the
  mission uses must be on it (InputError naming the track file and the record's line otherwise).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.units import DEG, HOUR

KIND = "recorded"
KEYS = {"kind", "file", "speed_m_s", "depth_m", "cutoff_period_s", "max_gap_s", "max_speed_m_s"}


@dataclass(frozen=True)
class RecordedRoute:
    """The `[route]` table of a recorded-track mission, validated (module docstring).

    path: the track file; speed_m_s: the nominal cruise speed, m/s; depth_m: the vehicle's depth, m;
    cutoff_period_s (None: the default), max_gap_s, max_speed_m_s: the filter's and the reader's limits; track: the
    gravity.recorded.RecordedTrack read from the file (None until `parse_recorded_route` reads it); table: the
    table as written."""

    path: str
    speed_m_s: float
    depth_m: float
    cutoff_period_s: float | None
    max_gap_s: float
    max_speed_m_s: float
    track: object = field(default=None, repr=False, compare=False)
    table: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def lat0_rad(self) -> float:
        """The latitude of the first record, rad (the start of the mission)."""
        return math.radians(float(self.track.lat_deg[0]))


def is_recorded(route) -> bool:
    return isinstance(route, dict) and route.get("kind") == KIND


def _number(route, key, source, default, lo, hi):
    val = route.get(key, default)
    if val is None:
        return None
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or not lo < val <= hi:
        raise InputError(f"expected a number in ({lo:g}, {hi:g}], got {val!r}.", file=source, key=f"route.{key}")
    return float(val)


def recorded_route(route: dict, source: str) -> RecordedRoute:
    """Validate a recorded route table; the track file is taken relative to the scenario file `source`."""
    from rapins_grav.gravity.recorded import DEFAULT_MAX_GAP_S, DEFAULT_MAX_SPEED_M_S

    for key in route:
        if key not in KEYS:
            raise InputError(f"unknown key for a recorded route; expected one of {', '.join(sorted(KEYS))}.",
                             file=source, key=f"route.{key}")
    f = route.get("file")
    if not isinstance(f, str) or not f.strip():
        raise InputError("expected the recorded track's file name (.m77t, .csv or .nc).", file=source,
                         key="route.file")
    if "speed_m_s" not in route:
        raise InputError("is required for a recorded route: the nominal cruise speed (m/s) of the current model "
                         "and the estimators.", file=source, key="route.speed_m_s")
    path = Path(f)
    if not path.is_absolute():
        path = Path(source).resolve().parent / path
    return RecordedRoute(path=str(path), speed_m_s=_number(route, "speed_m_s", source, None, 0.0, 100.0),
                         depth_m=_number(route, "depth_m", source, 100.0, -1e-9, 11000.0),
                         cutoff_period_s=_number(route, "cutoff_period_s", source, None, 0.0, 1e5),
                         max_gap_s=_number(route, "max_gap_s", source, DEFAULT_MAX_GAP_S, 0.0, 1e7),
                         max_speed_m_s=_number(route, "max_speed_m_s", source, DEFAULT_MAX_SPEED_M_S, 0.0, 1e3),
                         table=route)


def parse_recorded_route(route: dict, source: str, duration_s: float) -> RecordedRoute:
    """The RecordedRoute of a `[route]` table with its track read (bad files: InputError naming the line) and the
    mission's duration checked against the record's length."""
    rr = recorded_route(route, source)
    track = load_track(rr)
    check_duration(track, duration_s, source)
    return dataclasses.replace(rr, track=track)


@functools.lru_cache(maxsize=4)
def _read(path: str, mtime_ns: int, max_gap_s: float, max_speed_m_s: float):
    from rapins_grav.gravity.track_files import read_recorded_track

    return read_recorded_track(path, max_gap_s=max_gap_s, max_speed_m_s=max_speed_m_s)


def load_track(rr: RecordedRoute):
    """The RecordedTrack of the route (read once per file version in a process)."""
    from rapins_grav.files import check_readable

    p = check_readable(rr.path, "recorded track")
    return _read(rr.path, p.stat().st_mtime_ns, rr.max_gap_s, rr.max_speed_m_s)


def check_duration(track, duration_s: float, source: str) -> None:
    if duration_s > track.duration_s + 1e-6:
        raise InputError(f"expected at most the recorded track's length ({track.duration_s / HOUR:.4g} h of "
                         f"{track.source}), got {duration_s / HOUR:g} h.", file=source, key="duration_h")


def _mission_records(track, duration_s: float, cutoff_s: float) -> np.ndarray:
    """Records the mission uses: up to duration_s plus two cut-off periods (the spline's end support)."""
    return track.time_s <= duration_s + 2.0 * cutoff_s


def check_on_map(gc, track, duration_s: float, source: str) -> None:
    """InputError naming the track file and the first record (line) of the mission off the navigator's map."""
    from rapins_grav.gravity.environment import check_track_on_map

    use = np.flatnonzero(track.time_s <= duration_s)
    lat, lon, t = track.lat_deg[use] * DEG, track.lon_deg[use] * DEG, track.time_s[use]
    try:
        check_track_on_map(gc, lat, lon, t, source)
    except InputError as exc:
        lo, hi = 0, use.size   # the shortest prefix that fails: its last record is the first off the map
        while hi - lo > 1:
            mid = (lo + hi) // 2
            try:
                check_track_on_map(gc, lat[:mid], lon[:mid], t[:mid], source)
                lo = mid
            except InputError:
                hi = mid
        k = use[hi - 1]
        raise InputError(f"line {int(track.line[k])}: the record at t = {track.time_s[k]:.0f} s (lat "
                         f"{track.lat_deg[k]:.5f}, lon {track.lon_deg[k]:.5f} deg) is off the navigator's map "
                         f"({exc.key} of {source}), which is never extrapolated.", file=track.source) from None


def truth_motion(rr: RecordedRoute, *, dt_s: float, duration_s: float):
    """The RecordedMotion (truth trajectory and bridged flags) of the mission through the route's records."""
    from rapins_grav.ins.recorded_motion import default_cutoff_period_s, motion_from_fixes

    track = rr.track
    tc = rr.cutoff_period_s if rr.cutoff_period_s is not None else default_cutoff_period_s(track.time_s)
    use = _mission_records(track, duration_s, tc)
    gaps = [(a, b) for a, b in zip(track.gap_start_s, track.gap_end_s) if a < duration_s]
    return motion_from_fixes(track.time_s[use], track.lat_deg[use] * DEG, track.lon_deg[use] * DEG, dt_s=dt_s,
                             depth_m=rr.depth_m, cutoff_period_s=tc, gaps_s=gaps, end_s=duration_s,
                             source=track.source)


def route_trajectory(sc):
    """(truth trajectory, RecordedMotion or None) of the Scenario `sc` over its duration: its motion plan sampled
    at the step for a planned route, `truth_motion` through the records for a recorded one."""
    if not isinstance(sc.route, RecordedRoute):
        from rapins_grav.ins.trajectory import sample_plan, sample_times

        return sample_plan(sc.route.plan, sample_times(sc.step_s, sc.duration_s, sc.source), sc.source), None
    motion = truth_motion(sc.route, dt_s=sc.step_s, duration_s=sc.duration_s)
    return motion.trajectory, motion


class RecordSampler:
    """The recorded anomaly in the place of a field sampler: `sample(lat, lon, times_s=t)` returns (dg mGal,) at
    the times t, linear in time between records (the positions are not used: the record is along its own track)."""

    def __init__(self, track):
        self.track = track
        self.name = f"{track.source} (recorded anomaly)"

    def sample(self, lat_rad, lon_rad, *, times_s=None, outside=None):
        if times_s is None:
            raise ValueError("the recorded anomaly is sampled by time (times_s)")
        return (self.track.anomaly_at(times_s),)


def with_recorded_truth(env, track):
    """The environment with the record's anomaly as the truth (the map and the deflections unchanged)."""
    return dataclasses.replace(env, truth_dg=RecordSampler(track),
                               description=f"{env.description}; truth: recorded anomaly of {Path(track.source).name}")


def drop_gap_measurements(meas, track, settle_s: float):
    """The measurements whose filter window [t + delay - settle_s, t + delay] misses every gap of the record;
    returns (measurements, number dropped)."""
    if not track.n_gaps:
        return meas, 0
    end = meas.time_s + meas.filter_delay_s
    start = end - settle_s
    hit = np.zeros(meas.time_s.size, dtype=bool)
    for a, b in zip(track.gap_start_s, track.gap_end_s):
        hit |= (end > a) & (start < b)
    keep = ~hit
    return dataclasses.replace(meas, time_s=meas.time_s[keep], dg_mgal=meas.dg_mgal[keep]), int(hit.sum())


def summary_block(track, motion, duration_s: float, dropped: int) -> dict:
    """The summary's `recorded_track` block: the file, its records, skips and gaps, the filter, what was dropped."""
    gaps = [[float(a), float(b)] for a, b in zip(track.gap_start_s, track.gap_end_s) if a < duration_s]
    dt = float(motion.trajectory.time_s[1] - motion.trajectory.time_s[0]) if motion.trajectory.time_s.size > 1 \
        else 0.0
    return {"file": track.source, "format": track.format, "survey_id": track.survey_id, "epoch_utc": track.epoch_utc,
            "records": track.n_records, "record_duration_h": track.duration_s / HOUR,
            "skipped": track.skipped.as_dict(), "max_gap_s": track.max_gap_s, "gaps_s": gaps, "n_gaps": len(gaps),
            "bridged_s": float(np.count_nonzero(motion.bridged) * dt),
            "cutoff_period_s": motion.cutoff_period_s, "fix_residual_rms_m": motion.residual_rms_m,
            "measurements_dropped_in_gaps": dropped}


def track_of_run(ds, *, epoch_utc: str = "2000-01-01T00:00:00Z", survey_id: str = "SIM", source: str = "<run>",
                 leave_out_s: tuple[float, float] | None = None):
    """A run's truth track and truth gravity (result.nc: time, lat_true, lon_true, dg_true, vel_*_true) as a
    RecordedTrack for `write_mgd77t`. The epoch is stated (a simulated run has no date); EOTVOS is the correction of
    the true velocity (ins.earth.eotvos), GRA_OBS the anomaly plus WGS84 normal gravity on the ellipsoid.
    leave_out_s: (start, end) s: the records strictly between are left out (a data gap)."""
    from rapins_grav.gravity.recorded import track_from_arrays
    from rapins_grav.ins.earth import eotvos
    from rapins_grav.units import MGAL

    need = ("lat_true", "lon_true", "dg_true", "vel_e_true", "vel_n_true")
    missing = [v for v in need if v not in ds]
    if missing:
        raise InputError(f"has no {', '.join(missing)}; exporting a run needs its truth track and a [gravity] "
                         f"table (dg_true).", file=source)
    t = ds["time"].values
    keep = np.ones(t.size, dtype=bool) if leave_out_s is None else ~((t > leave_out_s[0]) & (t < leave_out_s[1]))
    lat = ds["lat_true"].values[keep]
    eot = eotvos(lat * DEG, ds["vel_e_true"].values[keep], ds["vel_n_true"].values[keep]) / MGAL
    return track_from_arrays(t[keep], lat, ds["lon_true"].values[keep], ds["dg_true"].values[keep], source=source,
                             survey_id=survey_id, epoch_utc=epoch_utc, eotvos_mgal=eot)
