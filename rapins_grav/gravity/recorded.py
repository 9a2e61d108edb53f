"""A recorded track: time, position and gravity of a real (or exported) cruise, as read from a file.

Every reader (MGD77T in `gravity.mgd77t`, the CSV and NetCDF layouts in `gravity.track_files`) turns its file into
`RawRecords` (one entry per record of the file, NaN where a field is blank) and calls `finish_records`, which
applies the same rules to every format:

* Skipped and counted (`Skipped`), in this order of precedence: no time; no position; a navigation quality code of
  4 (bad), 5 or 6 (suspected by the institution or the data centre); no gravity (neither the free-air anomaly nor
  observed gravity); a gravity quality code of 4, 5 or 6; a time equal to the previous kept record's.
* Bad files (one InputError naming the file and the line, nothing returned): a latitude outside [-90, 90] or a
  longitude outside [-180, 360] degrees; a time earlier than the previous kept record's; consecutive kept records
  further apart than `max_speed_m_s` allows (default 25 m/s, about 49 knots: no surface ship or submarine moves
  faster, and a navigation blunder of a few kilometres between one-minute records exceeds it).
* Gaps: consecutive kept records more than `max_gap_s` apart (default 600 s) are a gap, reported by its first and
  last times; nothing is interpolated across it here (the truth trajectory bridges it and flags it, see
  `rapins_grav.ins.recorded_motion`).

Conventions of `RecordedTrack`: time_s is seconds since `epoch_utc` (ISO-8601 UTC, the first kept record, so
time_s[0] = 0; None when the file states no absolute time); latitude and longitude geodetic WGS84 degrees (longitude
unwrapped along the track, so a track across the antimeridian is continuous); gravity in mGal; the free-air
anomaly is the file's, or observed gravity minus WGS84 normal gravity on the ellipsoid where only observed gravity
is given (the reference formula a cruise header may name is not read).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.ins.earth import normal_gravity_ellipsoid, radii
from rapins_grav.units import DEG, MGAL

DEFAULT_MAX_GAP_S = 600.0
DEFAULT_MAX_SPEED_M_S = 25.0
BAD_QUALITY_CODES = (4, 5, 6)


@dataclass(frozen=True)
class Skipped:
    """Records skipped, by reason (see the module docstring)."""

    no_time: int = 0               # DATE or TIME (time_utc, time) blank
    no_position: int = 0           # latitude or longitude blank
    navigation_quality: int = 0    # NAV_QUALCO 4, 5 or 6
    no_gravity: int = 0            # neither the free-air anomaly nor observed gravity
    gravity_quality: int = 0       # GRA_QUALCO 4, 5 or 6
    repeated_time: int = 0         # the time of the previous kept record

    @property
    def total(self) -> int:
        """All skipped records, every reason counted."""
        return sum(getattr(self, f.name) for f in fields(self))

    def as_dict(self) -> dict[str, int]:
        """The counts by reason, as written to summary.json's `recorded_track` block."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class RawRecords:
    """What a format reader hands to `finish_records`: every record of the file, NaN where a field is blank.

    time_s: seconds since `ref_utc` (ISO-8601 UTC; None if the file states no absolute time); line: the record's
    line number (or 1-based record number) for messages; nav_bad, gravity_bad: quality codes 4-6; gobs_mgal,
    eotvos_mgal, depth_m (vehicle depth below the sea surface), water_depth_m (bathymetry), heading_deg, speed_m_s:
    None when the file has no such field. names: how the file calls time, latitude, longitude and gravity."""

    source: str
    format: str
    survey_id: str
    ref_utc: str | None
    line: np.ndarray
    time_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    faa_mgal: np.ndarray
    gobs_mgal: np.ndarray | None = None
    eotvos_mgal: np.ndarray | None = None
    depth_m: np.ndarray | None = None
    water_depth_m: np.ndarray | None = None
    heading_deg: np.ndarray | None = None
    speed_m_s: np.ndarray | None = None
    nav_bad: np.ndarray | None = None
    gravity_bad: np.ndarray | None = None
    names: tuple[str, str, str, str] = ("time", "latitude", "longitude", "gravity")
    where: str = "line"


@dataclass(frozen=True)
class RecordedTrack:
    """A recorded track after the bad-data rules (module docstring). Arrays over the kept records.

    source, format ("mgd77t" | "csv" | "netcdf"), survey_id; epoch_utc (ISO-8601 UTC of time_s = 0, or None);
    time_s (s), lat_deg, lon_deg (deg), faa_mgal (free-air anomaly, mGal); optional (None if the file lacks them):
    gobs_mgal (observed gravity), eotvos_mgal (the Eotvos correction applied), depth_m (vehicle depth, m, positive
    down), water_depth_m (bathymetry, m), heading_deg, speed_m_s; line: each record's line (record) number;
    skipped: counts by reason; gap_start_s, gap_end_s: the kept records on either side of each gap; max_gap_s,
    max_speed_m_s: the limits applied."""

    source: str
    format: str
    survey_id: str
    epoch_utc: str | None
    time_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    faa_mgal: np.ndarray
    gobs_mgal: np.ndarray | None
    eotvos_mgal: np.ndarray | None
    depth_m: np.ndarray | None
    water_depth_m: np.ndarray | None
    heading_deg: np.ndarray | None
    speed_m_s: np.ndarray | None
    line: np.ndarray
    skipped: Skipped
    gap_start_s: np.ndarray
    gap_end_s: np.ndarray
    max_gap_s: float = DEFAULT_MAX_GAP_S
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S

    @property
    def n_records(self) -> int:
        """The number of records kept."""
        return int(self.time_s.size)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last kept record, s."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def n_gaps(self) -> int:
        """The number of gaps longer than the reader's gap limit."""
        return int(self.gap_start_s.size)

    def anomaly_at(self, t_s) -> np.ndarray:
        """The free-air anomaly at the times `t_s` (s since the epoch), mGal: linear between records (also across a
        gap, where the truth is unknown: callers flag or drop what comes from there, see `in_gap`)."""
        return np.interp(np.asarray(t_s, dtype=float), self.time_s, self.faa_mgal)

    def in_gap(self, t_s) -> np.ndarray:
        """True where the times `t_s` (s since the epoch) fall strictly inside a gap."""
        t = np.asarray(t_s, dtype=float)
        k = np.searchsorted(self.gap_start_s, t, side="right") - 1
        ok = k >= 0
        kk = np.maximum(k, 0)
        return ok & (t > self.gap_start_s[kk]) & (t < self.gap_end_s[kk]) if self.n_gaps else np.zeros(t.shape, bool)


def track_from_arrays(time_s, lat_deg, lon_deg, faa_mgal, *, source: str = "<arrays>", survey_id: str = "SIM",
                      epoch_utc: str | None = "2000-01-01T00:00:00", gobs_mgal=None, eotvos_mgal=None,
                      depth_m=None, water_depth_m=None, heading_deg=None, speed_m_s=None,
                      max_gap_s: float = DEFAULT_MAX_GAP_S, max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
                      ) -> RecordedTrack:
    """A RecordedTrack from arrays (a simulated run's truth, for `write_mgd77t`), through the same rules as a file.

    time_s: seconds since `epoch_utc`; lat_deg, lon_deg: degrees; faa_mgal: the anomaly along the track, mGal."""
    t = np.asarray(time_s, dtype=float)

    def opt(a):
        return None if a is None else np.asarray(a, dtype=float)

    raw = RawRecords(source=source, format="arrays", survey_id=survey_id, ref_utc=epoch_utc,
                     line=np.arange(1, t.size + 1), time_s=t, lat_deg=np.asarray(lat_deg, float),
                     lon_deg=np.asarray(lon_deg, float), faa_mgal=np.asarray(faa_mgal, float),
                     gobs_mgal=opt(gobs_mgal), eotvos_mgal=opt(eotvos_mgal), depth_m=opt(depth_m),
                     water_depth_m=opt(water_depth_m), heading_deg=opt(heading_deg), speed_m_s=opt(speed_m_s),
                     where="record")
    return finish_records(raw, max_gap_s=max_gap_s, max_speed_m_s=max_speed_m_s)


def _where(raw: RawRecords, i: int) -> str:
    return f"{raw.where} {int(raw.line[i])}"


def _check_ranges(raw: RawRecords) -> None:
    for values, lo, hi, name in ((raw.lat_deg, -90.0, 90.0, raw.names[1]), (raw.lon_deg, -180.0, 360.0, raw.names[2])):
        bad = np.flatnonzero(np.isfinite(values) & ((values < lo) | (values > hi)))
        if bad.size:
            i = bad[0]
            raise InputError(f"{_where(raw, i)}: {name} {values[i]:g} is outside [{lo:g}, {hi:g}] degrees.",
                             file=raw.source)


def _skip_masks(raw: RawRecords) -> tuple[np.ndarray, dict[str, int]]:
    """Records to keep and the counts of the others by reason (first reason wins)."""
    n = raw.time_s.size
    none = np.zeros(n, dtype=bool)
    reasons = [
        ("no_time", ~np.isfinite(raw.time_s)),
        ("no_position", ~(np.isfinite(raw.lat_deg) & np.isfinite(raw.lon_deg))),
        ("navigation_quality", none if raw.nav_bad is None else raw.nav_bad),
        ("no_gravity", ~np.isfinite(raw.faa_mgal)),
        ("gravity_quality", none if raw.gravity_bad is None else raw.gravity_bad),
    ]
    keep = np.ones(n, dtype=bool)
    counts = {}
    for name, mask in reasons:
        counts[name] = int(np.count_nonzero(keep & mask))
        keep &= ~mask
    return keep, counts


def _check_order(raw: RawRecords, idx: np.ndarray) -> np.ndarray:
    """Kept record indices without repeated times; InputError at the first time that goes backwards."""
    t = raw.time_s[idx]
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0.0)
    if back.size:
        k = back[0]
        raise InputError(f"{_where(raw, idx[k + 1])}: the time goes backwards by {-dt[k]:.3f} s from "
                         f"{_where(raw, idx[k])} (records must be in time order).", file=raw.source)
    return idx[np.concatenate([[True], dt > 0.0])] if idx.size else idx


def step_speed_m_s(lat_deg: np.ndarray, lon_deg: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """Speed between consecutive positions, m/s: the local ellipsoidal metric at the mid latitude (exact to
    second order in the step; the steps that matter for the limit are a few km)."""
    lat = lat_deg * DEG
    mid = 0.5 * (lat[1:] + lat[:-1])
    r_m, r_n = radii(mid)
    dlon = np.remainder(np.diff(lon_deg) + 180.0, 360.0) - 180.0
    dist = np.hypot(np.diff(lat) * r_m, dlon * DEG * r_n * np.cos(mid))
    return dist / np.diff(time_s)


def _check_speed(raw: RawRecords, idx: np.ndarray, max_speed_m_s: float) -> None:
    if idx.size < 2:
        return
    v = step_speed_m_s(raw.lat_deg[idx], raw.lon_deg[idx], raw.time_s[idx])
    fast = np.flatnonzero(v > max_speed_m_s)
    if fast.size:
        k = fast[0]
        dt = raw.time_s[idx[k + 1]] - raw.time_s[idx[k]]
        raise InputError(f"{_where(raw, idx[k + 1])}: the position jumps {v[k] * dt:.0f} m in {dt:.1f} s from "
                         f"{_where(raw, idx[k])} ({v[k]:.1f} m/s, more than the limit of {max_speed_m_s:g} m/s).",
                         file=raw.source)


def _epoch(ref_utc: str | None, t0_s: float) -> str | None:
    if ref_utc is None:
        return None
    us = np.datetime64(ref_utc.removesuffix("Z"), "us") + np.timedelta64(int(round(t0_s * 1e6)), "us")
    return str(us) + "Z"


def finish_records(raw: RawRecords, *, max_gap_s: float = DEFAULT_MAX_GAP_S,
                   max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S) -> RecordedTrack:
    """Apply the bad-data rules of the module docstring to `raw`; the RecordedTrack of the kept records."""
    for name, val in (("max_gap_s", max_gap_s), ("max_speed_m_s", max_speed_m_s)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise InputError(f"{name} must be a positive number, got {val!r}.", file=raw.source)
    n = raw.time_s.size
    if raw.gobs_mgal is not None:  # the anomaly from observed gravity where the file gives only that
        fill = ~np.isfinite(raw.faa_mgal) & np.isfinite(raw.gobs_mgal) & np.isfinite(raw.lat_deg)
        if fill.any():
            faa = raw.faa_mgal.copy()
            faa[fill] = free_air_from_observed(raw.gobs_mgal[fill], raw.lat_deg[fill])
            raw = replace(raw, faa_mgal=faa)
    if n and not np.isfinite(raw.faa_mgal).any():
        raise InputError(f"has no gravity in any of its {n} records ({raw.names[3]} blank throughout); a recorded "
                         f"track needs the free-air anomaly or observed gravity.", file=raw.source)
    _check_ranges(raw)
    keep, counts = _skip_masks(raw)
    idx = _check_order(raw, np.flatnonzero(keep))
    counts["repeated_time"] = int(np.count_nonzero(keep)) - idx.size
    skipped = Skipped(**counts)
    if idx.size < 2:
        raise InputError(f"has {idx.size} usable records of {n}; a recorded track needs at least 2 "
                         f"(skipped: {', '.join(f'{k} {v}' for k, v in counts.items() if v) or 'none'}).",
                         file=raw.source)
    _check_speed(raw, idx, max_speed_m_s)
    t_abs = raw.time_s[idx]
    t = t_abs - t_abs[0]
    gap = np.flatnonzero(np.diff(t) > max_gap_s)
    lon = raw.lon_deg[idx]
    lon = lon[0] + np.concatenate([[0.0], np.cumsum(np.remainder(np.diff(lon) + 180.0, 360.0) - 180.0)])

    def pick(a):
        return None if a is None else a[idx]

    return RecordedTrack(
        source=raw.source, format=raw.format, survey_id=raw.survey_id, epoch_utc=_epoch(raw.ref_utc, t_abs[0]),
        time_s=t, lat_deg=raw.lat_deg[idx], lon_deg=lon, faa_mgal=raw.faa_mgal[idx], gobs_mgal=pick(raw.gobs_mgal),
        eotvos_mgal=pick(raw.eotvos_mgal), depth_m=pick(raw.depth_m), water_depth_m=pick(raw.water_depth_m),
        heading_deg=pick(raw.heading_deg), speed_m_s=pick(raw.speed_m_s), line=raw.line[idx], skipped=skipped,
        gap_start_s=t[gap], gap_end_s=t[gap + 1], max_gap_s=float(max_gap_s), max_speed_m_s=float(max_speed_m_s))


def free_air_from_observed(gobs_mgal: np.ndarray, lat_deg: np.ndarray) -> np.ndarray:
    """Free-air anomaly at the sea surface from observed gravity, mGal: g_obs - gamma_WGS84(lat) on the ellipsoid."""
    return gobs_mgal - normal_gravity_ellipsoid(np.asarray(lat_deg) * DEG) / MGAL


def observed_from_free_air(faa_mgal: np.ndarray, lat_deg: np.ndarray) -> np.ndarray:
    """Observed gravity at the sea surface from the free-air anomaly, mGal (the inverse of free_air_from_observed)."""
    return faa_mgal + normal_gravity_ellipsoid(np.asarray(lat_deg) * DEG) / MGAL
