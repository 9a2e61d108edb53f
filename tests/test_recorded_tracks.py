"""Recorded tracks (issue 20): the MGD77T, CSV and NetCDF readers, the MGD77T writer, the bad-data rules and the
truth trajectory through recorded fixes.

Resolution of the round trip: write_mgd77t prints positions to 1e-8 degree, gravity to 0.001 mGal and TIME to
1e-6 minute, so a written track reads back within half of each (5e-9 deg, 0.0005 mGal, 30 us)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rapins_grav.errors import InputError
from rapins_grav.gravity.mgd77t import FIELDS, benchmark_read, read_mgd77t, write_mgd77t
from rapins_grav.gravity.recorded import observed_from_free_air, track_from_arrays
from rapins_grav.gravity.track_files import read_recorded_track
from rapins_grav.ins.earth import radii
from rapins_grav.ins.recorded_motion import motion_from_fixes, noise_gains

LAT_RES_DEG = 0.5e-8
GRAVITY_RES_MGAL = 0.5e-3
TIME_RES_S = 0.5e-6 * 60.0


def analytic_track(n=2000, step_s=10.0, epoch="2021-03-04T23:50:00"):
    """A curving track at 5-8 m/s over a sinusoidal anomaly, crossing midnight (the DATE changes)."""
    t = np.arange(n) * step_s
    lat = 20.0 + 0.03 * np.sin(t / 3000.0) + 2e-5 * t / 60.0
    lon = 130.0 + 4e-5 * t / 60.0
    faa = 25.0 * np.sin(t / 900.0) - 3.21
    eot = 7.5 * np.cos(t / 5000.0)
    return track_from_arrays(t, lat, lon, faa, epoch_utc=epoch, survey_id="TEST01", eotvos_mgal=eot,
                             water_depth_m=np.full(n, 4321.5))


def test_mgd77t_round_trip_within_the_printed_resolution(tmp_path):
    tr = analytic_track()
    back = read_mgd77t(write_mgd77t(tmp_path / "a.m77t", tr))
    assert back.n_records == tr.n_records and back.survey_id == "TEST01" and back.skipped.total == 0
    assert back.epoch_utc == "2021-03-04T23:50:00.000000Z"
    assert np.abs(back.time_s - tr.time_s).max() <= TIME_RES_S
    assert np.abs(back.lat_deg - tr.lat_deg).max() <= LAT_RES_DEG + 1e-12
    assert np.abs(back.lon_deg - tr.lon_deg).max() <= LAT_RES_DEG + 1e-12
    assert np.abs(back.faa_mgal - tr.faa_mgal).max() <= GRAVITY_RES_MGAL + 1e-9
    assert np.abs(back.eotvos_mgal - tr.eotvos_mgal).max() <= GRAVITY_RES_MGAL + 1e-9
    assert np.abs(back.gobs_mgal - observed_from_free_air(tr.faa_mgal, tr.lat_deg)).max() <= GRAVITY_RES_MGAL + 1e-6
    assert np.all(back.water_depth_m == 4321.5) and back.n_gaps == 0
    lines = (tmp_path / "a.m77t").read_text().splitlines()
    assert lines[0].split("\t") == list(FIELDS) and all(len(r.split("\t")) == 26 for r in lines[1:])
    assert lines[1].split("\t")[2:4] == ["20210304", "2350.000000"] and lines[-1].split("\t")[2] == "20210305"


def test_longitude_across_the_antimeridian_stays_continuous(tmp_path):
    t = np.arange(100) * 60.0
    lon = 179.95 + 1e-3 * np.arange(100)   # to 180.049: written as -179.95..., read back unwrapped
    back = read_mgd77t(write_mgd77t(tmp_path / "am.m77t", track_from_arrays(t, np.full(100, 10.0), lon,
                                                                          np.zeros(100))))
    assert np.abs(back.lon_deg - lon).max() < 1e-8


def _records(tmp_path, n=50, step_s=60.0):
    """An MGD77T text as a list of records (lists of 26 fields) and the header, to edit."""
    t = np.arange(n) * step_s
    tr = track_from_arrays(t, 30.0 + 1e-4 * np.arange(n), np.full(n, 140.0), np.linspace(-5, 5, n),
                           epoch_utc="2020-06-01T12:00:00")
    text = (write_mgd77t(tmp_path / "base.m77t", tr)).read_text().splitlines()
    return text[0], [r.split("\t") for r in text[1:]]


def _write(tmp_path, header, rows, name="edit.m77t"):
    p = tmp_path / name
    p.write_text("\n".join([header] + ["\t".join(r) for r in rows]) + "\n")
    return p


@pytest.mark.parametrize("case, line, words", [
    ("truncated", 11, "truncated"),
    ("text", 21, "column GRA_OBS: 'abc' is not a number"),
    ("backwards", 31, "time goes backwards"),
    ("jump", 41, "more than the limit of 25 m/s"),
    ("latitude", 6, "LAT 95 is outside"),
    ("date", 8, "DATE"),
])
def test_bad_files_name_the_line(tmp_path, case, line, words):
    header, rows = _records(tmp_path)
    k = line - 2  # record index of file line `line` (the header is line 1)
    if case == "truncated":
        rows[k] = rows[k][:12]
    elif case == "text":
        rows[k][COL("GRA_OBS")] = "abc"
    elif case == "backwards":
        rows[k][COL("TIME")] = "1100.0"
    elif case == "jump":
        rows[k][COL("LAT")] = f"{float(rows[k][COL('LAT')]) + 0.02:.8f}"   # 2.2 km in 60 s
    elif case == "latitude":
        rows[k][COL("LAT")] = "95"
    elif case == "date":
        rows[k][COL("DATE")] = "20200631"
    with pytest.raises(InputError) as err:
        read_mgd77t(_write(tmp_path, header, rows))
    msg = str(err.value)
    assert msg.startswith(str(tmp_path / "edit.m77t") + ": line ") and f"line {line}:" in msg and words in msg
    assert msg.count("\n") == 0


def COL(name):
    return FIELDS.index(name)


def test_missing_values_are_skipped_and_counted(tmp_path):
    header, rows = _records(tmp_path)
    rows[3][COL("LAT")] = ""
    rows[4][COL("DATE")] = ""
    rows[5][COL("FREEAIR")] = rows[5][COL("GRA_OBS")] = ""
    rows[6][COL("NAV_QUALCO")] = "4"
    rows[7][COL("GRA_QUALCO")] = "6"
    rows[8][COL("FREEAIR")] = ""   # observed gravity only: the anomaly is g_obs - normal gravity
    rows[9][COL("NAV_QUALCO")] = "2"
    rows[10][COL("TIME")] = rows[9][COL("TIME")]   # repeated time
    tr = read_mgd77t(_write(tmp_path, header, rows))
    s = tr.skipped
    assert (s.no_position, s.no_time, s.no_gravity, s.navigation_quality, s.gravity_quality, s.repeated_time) == \
        (1, 1, 1, 1, 1, 1)
    assert tr.n_records == 50 - 6 and list(tr.line[:6]) == [2, 3, 4, 10, 11, 13]   # record k is on line k + 2
    k = list(tr.line).index(10)   # file line 10 = record 8
    assert abs(tr.faa_mgal[k] - float(rows[8][COL("GRA_OBS")]) + observed_from_free_air(0.0, tr.lat_deg[k])) < 1e-6
    assert abs(tr.faa_mgal[k] - np.linspace(-5, 5, 50)[8]) < 1e-3


def test_trailing_empty_fields_may_be_dropped_and_the_header_is_optional(tmp_path):
    header, rows = _records(tmp_path)
    full = read_mgd77t(_write(tmp_path, header, rows, "full.m77t"))
    short = read_mgd77t(_write(tmp_path, header, [r[:23] for r in rows], "short.m77t"))
    bare = (tmp_path / "bare.m77t")
    bare.write_text("\n".join("\t".join(r) for r in rows))   # no header, no final newline
    for other in (short, read_mgd77t(bare)):
        assert np.array_equal(other.time_s, full.time_s) and np.array_equal(other.faa_mgal, full.faa_mgal)


def test_the_time_zone_correction_gives_utc(tmp_path):
    header, rows = _records(tmp_path, n=10)
    utc = read_mgd77t(_write(tmp_path, header, rows, "utc.m77t"))
    for r in rows:   # the same instants written as local time 9 h ahead (Japan): TIMEZONE -9
        hh, rest = int(r[COL("TIME")][:2]), r[COL("TIME")][2:]
        r[COL("TIME")], r[COL("TIMEZONE")] = f"{hh + 9:02d}{rest}", "-9"
    local = read_mgd77t(_write(tmp_path, header, rows, "local.m77t"))
    assert local.epoch_utc == utc.epoch_utc and np.array_equal(local.time_s, utc.time_s)


def test_gaps_are_detected_and_not_filled(tmp_path):
    header, rows = _records(tmp_path, n=100)
    del rows[40:61]          # 22 minutes without records: a gap
    del rows[10:14]          # 5 minutes: shorter than the 10 min limit, not a gap
    tr = read_mgd77t(_write(tmp_path, header, rows))
    assert tr.n_gaps == 1 and tr.gap_start_s[0] == 39 * 60.0 and tr.gap_end_s[0] == 61 * 60.0
    assert tr.n_records == 100 - 25 and not np.any((tr.time_s > 39 * 60.0) & (tr.time_s < 61 * 60.0))
    assert tr.in_gap([39 * 60.0, 50 * 60.0, 61 * 60.0]).tolist() == [False, True, False]
    assert read_mgd77t(_write(tmp_path, header, rows, "b.m77t"), max_gap_s=200.0).n_gaps == 2


def test_csv_and_netcdf_layouts_read_the_same_track(tmp_path):
    import xarray as xr

    tr = analytic_track(n=200)
    stamps = (np.datetime64("2021-03-04T23:50:00", "us") + (tr.time_s * 1e6).astype("m8[us]")).astype(str)
    lines = ["# a recorded track", "lon_deg,time_utc,lat_deg,faa_mgal,extra"]
    lines += [f"{lo:.10f},{s}Z,{la:.10f},{g:.6f},x" for lo, s, la, g in zip(tr.lon_deg, stamps, tr.lat_deg,
                                                                             tr.faa_mgal)]
    (tmp_path / "t.csv").write_text("\n".join(lines) + "\n")
    csv = read_recorded_track(tmp_path / "t.csv")
    ds = xr.Dataset({"lat": ("obs", tr.lat_deg, {"units": "degrees_north"}),
                     "lon": ("obs", tr.lon_deg, {"units": "degrees_east"}),
                     "faa": ("obs", tr.faa_mgal * 1e-5, {"units": "m/s^2"})},
                    coords={"time": ("obs", stamps.astype("M8[ns]"))})
    ds.to_netcdf(tmp_path / "t.nc")
    nc = read_recorded_track(tmp_path / "t.nc")
    for other in (csv, nc):
        assert other.epoch_utc == "2021-03-04T23:50:00.000000Z" and other.n_records == 200
        assert np.abs(other.time_s - tr.time_s).max() < 1e-6
        assert np.abs(other.lat_deg - tr.lat_deg).max() < 1e-9 and np.abs(other.faa_mgal - tr.faa_mgal).max() < 1e-6
    assert csv.format == "csv" and nc.format == "netcdf" and csv.depth_m is None


def test_csv_names_the_columns_a_run_needs(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("time_s,lat_deg,depth_m\n0,10,5\n")
    with pytest.raises(InputError, match=r"bad.csv: line 1: the header lacks lon_deg, faa_mgal \(or gobs_mgal\)"):
        read_recorded_track(p)
    p.write_text("# epoch_utc: 2020-01-01T00:00:00Z\ntime_s,lat_deg,lon_deg,gobs_mgal\n0,10,5,978000\n60,10,5,x\n")
    with pytest.raises(InputError, match=r"line 4: column gobs_mgal: 'x' is not a number"):
        read_recorded_track(p)
    with pytest.raises(InputError, match="suffix '.txt'"):
        read_recorded_track(tmp_path / "track.txt")


def test_a_file_without_gravity_says_so(tmp_path):
    header, rows = _records(tmp_path, n=10)
    for r in rows:
        r[COL("FREEAIR")] = r[COL("GRA_OBS")] = ""
    with pytest.raises(InputError, match="has no gravity in any of its 10 records"):
        read_mgd77t(_write(tmp_path, header, rows))


# ---- the truth trajectory through recorded fixes


def _fixes(t, north_m, east_m, lat0=math.radians(20.0), lon0=math.radians(130.0)):
    r_m, r_n = radii(lat0)
    return lat0 + north_m / r_m, lon0 + east_m / (r_n * math.cos(lat0))


def test_the_filter_recovers_a_turn_within_its_derived_tolerance():
    """A constant turn (5 m/s, radius 600 m: 0.48 deg/s) through 3 m fixes at 1 s. The smoothed circle has the
    exact turn rate and the speed V H(r), H = 1 / (1 + (r / omega_c)^4); the noise is `noise_gains`' (checked
    against the formula here by its size). Tolerance: the bias plus 5 sigma, away from the ends (2 cut-offs)."""
    v, radius, sigma_p = 5.0, 600.0, 3.0
    r = v / radius
    t = np.arange(0.0, 7200.0, 1.0)
    rng = np.random.default_rng(7)
    lat, lon = _fixes(t, radius * np.sin(r * t) + rng.normal(0, sigma_p, t.size),
                      radius * (1 - np.cos(r * t)) + rng.normal(0, sigma_p, t.size))
    m = motion_from_fixes(t, lat, lon, dt_s=1.0, cutoff_period_s=120.0)
    tr = m.trajectory
    inner = slice(240, -240)
    wc = 2 * math.pi / 120.0
    gain = 1.0 / (1.0 + (r / wc) ** 4)
    g_v, g_a = noise_gains(120.0, 1.0)
    assert np.abs(tr.speed[inner] - v * gain).max() < 5 * sigma_p * g_v
    assert np.abs(tr.heading_rate[inner] - r).max() < 5 * sigma_p * g_a / v
    a_c = np.hypot(tr.acc_e, tr.acc_n)[inner]    # the centripetal acceleration v^2 / R
    assert abs(a_c.mean() - v * r * gain) < 5 * sigma_p * g_a / math.sqrt(a_c.size / 120.0)
    assert 0.5 < np.std(tr.speed[inner] - v * gain) / (sigma_p * g_v) < 1.5
    assert abs(m.residual_rms_m - sigma_p * math.sqrt(2)) < 0.5 and not m.bridged.any()


def test_a_gap_is_bridged_continuously_and_flagged():
    """A straight track at 6 m/s heading 030 with a 20 min gap: the spline's least-curvature bridge of a straight
    line is the line itself, so the velocity inside the gap is the true one within the noise."""
    v, psi = 6.0, math.radians(30.0)
    t = np.arange(0.0, 6000.0, 2.0)
    t = t[(t < 2000.0) | (t > 3200.0)]
    rng = np.random.default_rng(3)
    lat, lon = _fixes(t, v * math.cos(psi) * t + rng.normal(0, 2, t.size), v * math.sin(psi) * t +
                      rng.normal(0, 2, t.size))
    m = motion_from_fixes(t, lat, lon, dt_s=1.0, gaps_s=[(2000.0 - 2.0, 3200.0 + 2.0)], depth_m=50.0)
    tr = m.trajectory
    assert m.bridged.sum() == 1203 and m.bridged[2500] and not m.bridged[1990]
    assert tr.time_s[-1] == 5998.0 and np.all(tr.h_m == -50.0) and m.cutoff_period_s == 120.0
    inner = slice(240, -240)
    assert np.abs(tr.speed[inner] - v).max() < 0.05
    assert np.abs(np.degrees(tr.heading_rad[inner]) - 30.0).max() < 0.5
    assert np.all(np.abs(np.diff(tr.lat_rad)) < 2 * v / 6.3e6)   # continuous: no step through the gap


def test_the_default_cutoff_follows_the_record_interval():
    t = np.arange(0.0, 36000.0, 60.0)
    lat, lon = _fixes(t, 5.0 * t, 0.0 * t)
    assert motion_from_fixes(t, lat, lon, dt_s=1.0).cutoff_period_s == 240.0


def benchmark_mgd77t_read(n: int = 1_000_000) -> float:
    """Not a test: prints the read rate of an n-record MGD77T file (see docs/recorded_tracks.md)."""
    return benchmark_read(n)
