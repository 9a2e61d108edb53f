"""Recorded tracks from files: the reader chosen by the file's suffix, and the CSV and NetCDF layouts.

`read_recorded_track(path)`: `.m77t` is MGD77T (`rapins_grav.gravity.mgd77t`), `.csv` the CSV layout, `.nc` the
NetCDF layout below. Every reader applies the bad-data rules of `rapins_grav.gravity.recorded`.

CSV layout (comma-separated, UTF-8 or ASCII): lines starting with "#" are comments; the first other line names the
columns (any order; other columns are ignored); then one record per line, an empty field being missing.

    time_utc       ISO-8601 UTC, e.g. 2021-03-04T05:06:07.5Z (a trailing Z or none)   } one of the two
    time_s         seconds since the epoch stated by a comment `# epoch_utc: <ISO-8601>`  } (no comment: none)
    lat_deg        geodetic latitude, degrees north
    lon_deg        longitude, degrees east
    faa_mgal       free-air anomaly, mGal                                               } at least one of the two
    gobs_mgal      observed gravity, mGal (the anomaly is g_obs - WGS84 normal gravity)   }
    eotvos_mgal    the Eotvos correction applied, mGal (optional)
    depth_m        vehicle depth below the sea surface, m, positive down (optional)
    water_depth_m  bathymetry, m (optional)
    heading_deg    true heading, degrees clockwise from north (optional)
    speed_m_s      speed over ground, m/s (optional)

NetCDF layout: one dimension along the records; variables named as the CSV columns without their unit suffix
(time, lat, lon, faa, gobs, eotvos, depth, water_depth, heading, speed; `latitude`/`longitude` also accepted).
`time` is CF time ("seconds since 2021-03-04T00:00:00", decoded to UTC) or plain seconds with units "s"; gravity
variables carry a units attribute (mGal, or m/s^2 / um/s^2, converted); the others are in the CSV units. A NaN or
_FillValue is a missing value. Messages name the record by its 1-based number.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.files import check_readable, read_bytes
from rapins_grav.gravity.recorded import (DEFAULT_MAX_GAP_S, DEFAULT_MAX_SPEED_M_S, RawRecords, RecordedTrack,
                                          finish_records)
from rapins_grav.gravity.text_columns import field_bounds, field_text, numeric_column, split_table

OPTIONAL = ("gobs_mgal", "eotvos_mgal", "depth_m", "water_depth_m", "heading_deg", "speed_m_s")
_NEEDS = "a recorded track needs time_utc or time_s, lat_deg, lon_deg, and faa_mgal or gobs_mgal"
SUFFIXES = {".m77t": "MGD77T", ".csv": "CSV", ".nc": "NetCDF"}


def read_recorded_track(path, *, max_gap_s: float = DEFAULT_MAX_GAP_S,
                        max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S) -> RecordedTrack:
    """Read a recorded track, the format chosen by the suffix (.m77t, .csv, .nc); see the module docstring.

    max_gap_s: a longer time between kept records is a gap, s; max_speed_m_s: a faster jump is a bad file, m/s."""
    suffix = Path(path).suffix.lower()
    if suffix == ".m77t":
        from rapins_grav.gravity.mgd77t import parse_mgd77t

        raw = parse_mgd77t(read_bytes(path, "MGD77T file"), str(path))
    elif suffix == ".csv":
        raw = parse_track_csv(read_bytes(path, "CSV track"), str(path))
    elif suffix == ".nc":
        raw = read_track_netcdf_raw(path)
    else:
        raise InputError(f"has the suffix {suffix or '(none)'!r}; a recorded track is one of "
                         f"{', '.join(f'{k} ({v})' for k, v in SUFFIXES.items())}.", file=str(path))
    return finish_records(raw, max_gap_s=max_gap_s, max_speed_m_s=max_speed_m_s)


# ---- CSV


def _epoch_comment(data: bytes) -> str | None:
    for line in data.split(b"\n", 200)[:200]:
        s = line.decode("utf-8", "replace").strip()
        if s.startswith("#") and s[1:].strip().lower().startswith("epoch_utc"):
            return s[1:].split(":", 1)[1].strip() if ":" in s else ""
    return None


def _iso_times(values: list[str], t, source: str) -> tuple[np.ndarray, str | None]:
    """ISO-8601 UTC strings -> seconds since the first one's midnight; '' -> NaN."""
    clean = [v.strip().removesuffix("Z") for v in values]
    try:
        stamps = np.array([v if v else "NaT" for v in clean], dtype="M8[us]")
    except ValueError:
        for i, v in enumerate(clean):
            try:
                np.datetime64(v or "NaT", "us")
            except ValueError:
                raise InputError(f"line {t.line[i]}: column time_utc: {values[i]!r} is not an ISO-8601 time.",
                                 file=source) from None
        raise
    have = ~np.isnat(stamps)
    if not have.any():
        return np.full(len(values), np.nan), None
    day0 = stamps[have][0].astype("M8[D]")
    sec = (stamps - day0).astype("m8[us]").astype(np.int64) * 1e-6
    return np.where(have, sec, np.nan), str(day0) + "T00:00:00"


def _text_column(t, k: int) -> list[str]:
    lo, hi = field_bounds(t, k)
    data = t.buf.tobytes()
    return [data[a:b].decode("utf-8", "replace") for a, b in zip(lo.tolist(), hi.tolist())]


def parse_track_csv(data: bytes, source: str) -> RawRecords:
    """The records of a CSV track (module docstring) before the bad-data rules."""
    t = split_table(data, b",", source, comment=b"#")
    if not t.n_records:
        raise InputError(f"has no header line; {_NEEDS}.", file=source)
    names = [field_text(t, k, 0) for k in range(int(t.n_sep[0]) + 1)]
    header_line = int(t.line[0])
    t = t.subset(np.arange(t.n_records) > 0)
    width = len(names)
    bad = np.flatnonzero(t.n_sep + 1 != width)
    if bad.size:
        i = bad[0]
        raise InputError(f"line {t.line[i]}: the record has {t.n_sep[i] + 1} fields, the header (line "
                         f"{header_line}) names {width}.", file=source)
    col = {n: k for k, n in enumerate(names)}
    missing = [n for n in ("lat_deg", "lon_deg") if n not in col]
    if "time_utc" not in col and "time_s" not in col:
        missing.insert(0, "time_utc (or time_s)")
    if "faa_mgal" not in col and "gobs_mgal" not in col:
        missing.append("faa_mgal (or gobs_mgal)")
    if missing:
        raise InputError(f"line {header_line}: the header lacks {', '.join(missing)}; {_NEEDS}.", file=source)

    def num(name):
        return numeric_column(t, col[name], name) if name in col else None

    if "time_utc" in col:
        time_s, ref = _iso_times(_text_column(t, col["time_utc"]), t, source)
    else:
        time_s, ref = num("time_s"), _epoch_comment(data)
        if ref is not None:
            try:
                np.datetime64(ref.removesuffix("Z"), "us")
            except ValueError:
                raise InputError(f"the comment epoch_utc: {ref!r} is not an ISO-8601 time.", file=source) from None
    lat, lon = num("lat_deg"), num("lon_deg")
    faa = num("faa_mgal") if "faa_mgal" in col else np.full(t.n_records, np.nan)
    return RawRecords(source=source, format="csv", survey_id=Path(source).stem, ref_utc=ref, line=t.line,
                      time_s=time_s, lat_deg=lat, lon_deg=lon, faa_mgal=faa,
                      **{name: num(name) for name in OPTIONAL},
                      names=("time", "lat_deg", "lon_deg", "faa_mgal and gobs_mgal"))


# ---- NetCDF

_NC_NAMES = {"lat": ("lat", "latitude"), "lon": ("lon", "longitude"), "faa": ("faa",), "gobs": ("gobs",),
             "eotvos": ("eotvos",), "depth": ("depth",), "water_depth": ("water_depth",), "heading": ("heading",),
             "speed": ("speed",)}
_GRAVITY = ("faa", "gobs", "eotvos")


def _nc_var(ds, key: str):
    for name in _NC_NAMES[key]:
        if name in ds.variables:
            return name
    return None


def _nc_time(ds, source: str) -> tuple[np.ndarray, str | None]:
    if "time" not in ds.variables:
        raise InputError(f"has no variable 'time'; {_NEEDS} (as variables time, lat, lon, faa or gobs).",
                         file=source)
    v = ds["time"]
    if np.issubdtype(v.dtype, np.datetime64):
        stamps = v.values.astype("M8[us]")
        have = ~np.isnat(stamps)
        if not have.any():
            return np.full(stamps.size, np.nan), None
        day0 = stamps[have][0].astype("M8[D]")
        sec = (stamps - day0).astype("m8[us]").astype(np.int64) * 1e-6
        return np.where(have, sec, np.nan), str(day0) + "T00:00:00"
    units = str(v.attrs.get("units", "")).strip().lower()
    if units not in ("s", "seconds", "second"):
        raise InputError(f"variable 'time' has units {units or '(none)'!r}; expected CF time "
                         f"('seconds since <ISO-8601>') or seconds ('s').", file=source)
    return np.asarray(v.values, dtype=float), None


def read_track_netcdf_raw(path) -> RawRecords:
    """The records of a NetCDF track (module docstring) before the bad-data rules."""
    import xarray as xr

    from rapins_grav.gravity.grids import mgal_factor

    source = str(check_readable(path, "NetCDF track"))
    try:
        ds = xr.open_dataset(path, decode_times=True)
    except Exception as exc:  # noqa: BLE001 - any reader failure is one sentence for the user
        raise InputError(f"cannot be read as NetCDF ({type(exc).__name__}: {str(exc).splitlines()[0][:120]}).",
                         file=source) from None
    with ds:
        missing = [k for k in ("lat", "lon") if _nc_var(ds, k) is None]
        if _nc_var(ds, "faa") is None and _nc_var(ds, "gobs") is None:
            missing.append("faa (or gobs)")
        if missing:
            raise InputError(f"has no variable {', '.join(missing)}; {_NEEDS} (as variables time, lat, lon, faa or "
                             f"gobs).", file=source)
        time_s, ref = _nc_time(ds, source)
        n = time_s.size
        out = {}
        for key in _NC_NAMES:
            name = _nc_var(ds, key)
            if name is None:
                out[key] = None
                continue
            v = ds[name]
            if v.ndim != 1 or v.size != n:
                raise InputError(f"variable '{name}' has shape {v.shape}, expected ({n},) like 'time'.", file=source)
            scale = mgal_factor(v.attrs.get("units"), file=source, variable=name) if key in _GRAVITY else 1.0
            out[key] = np.asarray(v.values, dtype=float) * scale
    faa = out["faa"] if out["faa"] is not None else np.full(n, np.nan)
    return RawRecords(source=source, format="netcdf", survey_id=Path(source).stem, ref_utc=ref,
                      line=np.arange(1, n + 1), time_s=time_s, lat_deg=out["lat"], lon_deg=out["lon"], faa_mgal=faa,
                      gobs_mgal=out["gobs"], eotvos_mgal=out["eotvos"], depth_m=out["depth"],
                      water_depth_m=out["water_depth"], heading_deg=out["heading"], speed_m_s=out["speed"],
                      names=("time", "lat", "lon", "faa and gobs"), where="record")
