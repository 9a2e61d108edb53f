"""MGD77T, the tab-separated marine geophysical exchange format of NCEI: read a cruise, write one.

The record (NCEI's MGD77T description, as also implemented by GMT's mgd77 supplement): 26 tab-separated fields
in this order (`FIELDS`), optionally preceded by one line of these names. The fields used here:

    SURVEY_ID   text        the cruise identifier
    TIMEZONE    hours       added to DATE/TIME gives UTC (0 when the time is UTC); blank is taken as 0
    DATE        yyyymmdd    e.g. 19720530
    TIME        hhmm.xxx    hours * 100 + decimal minutes (23:59:40 is 2359.6667)
    LAT, LON    degrees     geodetic, north and east positive
    NAV_QUALCO  code        navigation quality: 1 good, 2 fair, 3 poor, 4 bad, 5/6 suspected, blank unspecified
    CORR_DEPTH  m           corrected water depth (bathymetry, positive down; not the vehicle's depth)
    GRA_OBS     mGal        observed gravity, corrected for Eotvos, drift and tares
    EOTVOS      mGal        the Eotvos correction that was applied
    FREEAIR     mGal        free-air anomaly = observed minus theoretical gravity
    GRA_QUALCO  code        gravity quality, as NAV_QUALCO

The other fields (magnetics, bathymetric codes, line and point ids) are read past. Numbers are text, so their
resolution is what the writer printed: `write_mgd77t` prints positions to 1e-8 degree (1 mm), gravity to 0.001 mGal
and TIME to 1e-6 minute (60 us), so a written track reads back within those. (The older fixed-width MGD77 stored
gravity in 0.1 mGal units; MGD77T has no fixed resolution.)

Reading (`read_mgd77t`): blank fields are missing; GMT's writer drops trailing empty fields, so a record may end
after FREEAIR (23 fields); a record with fewer fields is a truncated record (InputError naming its line), as is one
with more than 26. A non-number in a numeric field, an impossible DATE/TIME/TIMEZONE, and the rules of
`rapins_grav.gravity.recorded` (skips, times going backwards, speed limit, gaps) give the same one-sentence errors.
The reader works on the whole byte string with numpy (`rapins_grav.gravity.text_columns`); `benchmark_read` measures
its rate.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write
from rapins_grav.errors import InputError
from rapins_grav.files import read_bytes
from rapins_grav.gravity.recorded import (BAD_QUALITY_CODES, DEFAULT_MAX_GAP_S, DEFAULT_MAX_SPEED_M_S, RawRecords,
                                          RecordedTrack, finish_records, observed_from_free_air, track_from_arrays)
from rapins_grav.gravity.text_columns import field_text, numeric_column, split_table

FIELDS = ("SURVEY_ID", "TIMEZONE", "DATE", "TIME", "LAT", "LON", "POS_TYPE", "NAV_QUALCO", "BAT_TTIME", "CORR_DEPTH",
          "BAT_CPCO", "BAT_TYPCO", "BAT_QUALCO", "MAG_TOT", "MAG_TOT2", "MAG_RES", "MAG_RESSEN", "MAG_DICORR",
          "MAG_SDEPTH", "MAG_QUALCO", "GRA_OBS", "EOTVOS", "FREEAIR", "GRA_QUALCO", "LINEID", "POINTID")
COL = {name: k for k, name in enumerate(FIELDS)}
MIN_FIELDS = COL["FREEAIR"] + 1
_DAY_S = 86400.0


def _check_fields(t) -> None:
    short = np.flatnonzero(t.n_sep + 1 < MIN_FIELDS)
    if short.size:
        i = short[0]
        raise InputError(f"line {t.line[i]}: the record has {t.n_sep[i] + 1} of the {len(FIELDS)} MGD77T fields "
                         f"(it is truncated: at least SURVEY_ID to FREEAIR, {MIN_FIELDS} fields, are expected).",
                         file=t.source)
    long = np.flatnonzero(t.n_sep + 1 > len(FIELDS))
    if long.size:
        i = long[0]
        raise InputError(f"line {t.line[i]}: the record has {t.n_sep[i] + 1} fields, more than MGD77T's "
                         f"{len(FIELDS)}.", file=t.source)


def _header(t):
    """The table without its column-name line (if any); InputError if that line names other columns."""
    if not t.n_records or field_text(t, 0, 0) != "SURVEY_ID":
        return t
    names = [field_text(t, k, 0) for k in range(min(int(t.n_sep[0]) + 1, len(FIELDS)))]
    if names[:MIN_FIELDS] != list(FIELDS[:MIN_FIELDS]):
        bad = next(k for k, (a, b) in enumerate(zip(names, FIELDS)) if a != b) if len(names) >= MIN_FIELDS else None
        what = (f"column {bad + 1} is {names[bad]!r}, expected {FIELDS[bad]!r}" if bad is not None
                else f"it has {len(names)} names, expected {len(FIELDS)}")
        raise InputError(f"line {t.line[0]}: the header is not MGD77T's ({what}).", file=t.source)
    return t.subset(np.arange(t.n_records) > 0)


def _bad_value(t, i, name, value, expected) -> InputError:
    return InputError(f"line {t.line[i]}: {name} {value!r} is invalid; expected {expected}.", file=t.source)


def _times(t, cols) -> tuple[np.ndarray, str | None]:
    """Seconds since midnight UTC of the first dated record's day, and that day (ISO-8601); NaN without a time."""
    tz, date, hhmm = cols["TIMEZONE"], cols["DATE"], cols["TIME"]
    bad = np.flatnonzero(np.isfinite(tz) & ((tz < -13) | (tz > 14)))
    if bad.size:
        raise _bad_value(t, bad[0], "TIMEZONE", tz[bad[0]], "hours from -13 to 14")
    have = np.isfinite(date) & np.isfinite(hhmm)
    d = np.where(have, date, 19700101.0)
    y, md = np.divmod(d, 10000.0)
    m, day = np.divmod(md, 100.0)
    days = ((y - 1970).astype("int64").astype("M8[Y]").astype("M8[M]") + (m - 1).astype("int64")
            ).astype("M8[D]") + (day - 1).astype("int64")
    ok = (d == np.floor(d)) & (m >= 1) & (m <= 12) & (day >= 1) & (day <= 31) & (y >= 1000)
    with np.errstate(invalid="ignore"):
        ok &= days.astype("M8[M]") == ((y - 1970).astype("int64").astype("M8[Y]").astype("M8[M]")
                                       + (m - 1).astype("int64"))
    bad = np.flatnonzero(have & ~ok)
    if bad.size:
        raise _bad_value(t, bad[0], "DATE", date[bad[0]], "a calendar date yyyymmdd")
    hh = np.floor(np.where(have, hhmm, 0.0) / 100.0)
    minutes = np.where(have, hhmm, 0.0) - 100.0 * hh
    bad = np.flatnonzero(have & ((hh < 0) | (hh > 23) | (minutes >= 60.0)))
    if bad.size:
        raise _bad_value(t, bad[0], "TIME", hhmm[bad[0]], "hhmm.xxx with hours 0-23 and minutes below 60")
    if not have.any():
        return np.full(t.n_records, np.nan), None
    day0 = days[np.argmax(have)]
    sec = ((days - day0).astype("int64") * _DAY_S + (hh + np.nan_to_num(tz)) * 3600.0 + minutes * 60.0)
    return np.where(have, sec, np.nan), str(day0) + "T00:00:00"


def parse_mgd77t(data: bytes, source: str) -> RawRecords:
    """The records of an MGD77T text (see the module docstring) before the bad-data rules."""
    t = _header(split_table(data, b"\t", source))
    if not t.n_records:
        raise InputError("has no MGD77T data records.", file=source)
    _check_fields(t)
    wanted = ("TIMEZONE", "DATE", "TIME", "LAT", "LON", "NAV_QUALCO", "CORR_DEPTH", "GRA_OBS", "EOTVOS", "FREEAIR",
              "GRA_QUALCO")
    cols = {name: numeric_column(t, COL[name], name) for name in wanted}
    time_s, ref = _times(t, cols)
    return RawRecords(
        source=source, format="mgd77t", survey_id=field_text(t, 0, 0), ref_utc=ref, line=t.line, time_s=time_s,
        lat_deg=cols["LAT"], lon_deg=cols["LON"], faa_mgal=cols["FREEAIR"], gobs_mgal=cols["GRA_OBS"],
        eotvos_mgal=cols["EOTVOS"], water_depth_m=cols["CORR_DEPTH"],
        nav_bad=np.isin(cols["NAV_QUALCO"], BAD_QUALITY_CODES),
        gravity_bad=np.isin(cols["GRA_QUALCO"], BAD_QUALITY_CODES),
        names=("DATE/TIME", "LAT", "LON", "FREEAIR and GRA_OBS"))


def read_mgd77t(path, *, max_gap_s: float = DEFAULT_MAX_GAP_S,
                max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S) -> RecordedTrack:
    """Read an MGD77T file (`.m77t`) into a RecordedTrack (module docstring; the limits of
    `rapins_grav.gravity.recorded`). InputError naming the file and line for a bad file."""
    return finish_records(parse_mgd77t(read_bytes(path, "MGD77T file"), str(path)), max_gap_s=max_gap_s,
                          max_speed_m_s=max_speed_m_s)


# ---- writing


def _fmt(values, spec: str) -> list[str]:
    """Numbers formatted with `spec`; NaN (or None) as an empty field."""
    if values is None:
        return None
    return [("" if not math.isfinite(v) else format(v, spec)) for v in np.asarray(values, dtype=float).tolist()]


def _date_time_fields(track: RecordedTrack) -> tuple[list[str], list[str]]:
    """DATE (yyyymmdd) and TIME (hhmm.xxxxxx, minutes to 1e-6) of every record, UTC, from integer micro-minutes."""
    if track.epoch_utc is None:
        raise InputError("has no absolute time (epoch_utc); MGD77T needs dates.", file=track.source)
    epoch = np.datetime64(track.epoch_utc.removesuffix("Z"), "us")
    day0 = epoch.astype("M8[D]")
    into_day_us = (epoch - day0).astype("int64")
    micro_min = np.rint((into_day_us * 1e-6 + track.time_s) / 60.0 * 1e6).astype(np.int64)
    per_day = 1440 * 1_000_000
    day, in_day = np.divmod(micro_min, per_day)
    dates = (day0 + day.astype("m8[D]")).astype(str)
    hh, in_h = np.divmod(in_day, 60 * 1_000_000)
    mm, frac = np.divmod(in_h, 1_000_000)
    date_f = [d.replace("-", "") for d in dates.tolist()]
    time_f = [f"{a:02d}{b:02d}.{c:06d}" for a, b, c in zip(hh.tolist(), mm.tolist(), frac.tolist())]
    return date_f, time_f


def mgd77t_text(track: RecordedTrack, *, survey_id: str | None = None) -> str:
    """The MGD77T text of `track`: the column-name line, then one 26-field record per kept record (UTC, TIMEZONE 0,
    POS_TYPE 1 = observed fix; fields the track lacks are empty)."""
    sid = (survey_id if survey_id is not None else track.survey_id) or "SIM"
    if "\t" in sid or "\n" in sid or len(sid) > 8:
        raise InputError(f"survey id {sid!r} must be at most 8 characters without tabs.", file=track.source)
    n = track.n_records
    date_f, time_f = _date_time_fields(track)
    lon = np.remainder(track.lon_deg + 180.0, 360.0) - 180.0
    cols = {name: [""] * n for name in FIELDS}
    cols.update(SURVEY_ID=[sid] * n, TIMEZONE=["0"] * n, DATE=date_f, TIME=time_f, LAT=_fmt(track.lat_deg, ".8f"),
                LON=_fmt(lon, ".8f"), POS_TYPE=["1"] * n, FREEAIR=_fmt(track.faa_mgal, ".3f"))
    for name, values, spec in (("CORR_DEPTH", track.water_depth_m, ".2f"), ("GRA_OBS", track.gobs_mgal, ".3f"),
                               ("EOTVOS", track.eotvos_mgal, ".3f")):
        if values is not None:
            cols[name] = _fmt(values, spec)
    rows = ["\t".join(r) for r in zip(*(cols[name] for name in FIELDS))]
    return "\t".join(FIELDS) + "\n" + "\n".join(rows) + "\n"


def write_mgd77t(path, track: RecordedTrack, *, survey_id: str | None = None) -> Path:
    """Write `track` as an MGD77T file at `path`, atomically (rapins_grav.atomic); returns the path.

    Observed gravity, when the track has none, is written as the free-air anomaly plus WGS84 normal gravity on the
    ellipsoid (the inverse of the reader's fallback), so the file is complete for other tools."""
    if track.gobs_mgal is None:
        track = replace(track, gobs_mgal=observed_from_free_air(track.faa_mgal, track.lat_deg))
    text = mgd77t_text(track, survey_id=survey_id)

    def w(tmp):
        with open(tmp, "w", encoding="ascii", newline="\n") as fh:
            fh.write(text)
    return atomic_write(path, w)


def benchmark_read(n: int = 1_000_000, folder=None) -> float:
    """Write an n-record MGD77T file (a straight 1 s track) and time `read_mgd77t` on it; prints the wall and CPU
    times and returns the rate in records per CPU second (a measurement, not a test; on a shared machine the wall
    time includes the waits for a core, the CPU time is what an idle core would take)."""
    import tempfile

    t = np.arange(n, dtype=float)
    track = track_from_arrays(t, 20.0 + 5e-5 * t / 60.0, 130.0 + 4e-5 * t / 60.0, 10.0 * np.sin(t / 600.0),
                              eotvos_mgal=np.full(n, 5.0), water_depth_m=np.full(n, 4000.0))
    with tempfile.TemporaryDirectory(dir=folder) as d:
        p = write_mgd77t(Path(d) / "bench.m77t", track)
        size = p.stat().st_size
        t0, c0 = time.perf_counter(), time.process_time()
        back = read_mgd77t(p)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rate = back.n_records / cpu
    print(f"read_mgd77t: {back.n_records} records ({size / 1e6:.0f} MB) in {wall:.2f} s wall, {cpu:.2f} s CPU = "
          f"{rate:.3g} records per CPU second")
    return rate
