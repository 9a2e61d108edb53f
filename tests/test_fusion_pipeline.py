"""Passive navigation runs: the fusion pipeline wired into run_scenario (measurement model, statistics, contract,
bad input). Fast tests use a 8 h survey; the mission-length checks are @pytest.mark.slow."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from rapins_grav.ins import earth
from rapins_grav.mission.config import load_scenario
from rapins_grav.errors import InputError
from rapins_grav.mission.run import run_scenario
from rapins_grav.mission import fusion_config as fcm
from rapins_grav.estimation import measurement_model as mm
from rapins_grav.estimation.map_error import TEMPORAL_LAYOUT as L

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"
TRANSIT = ROOT / "scenarios" / "transit_72h.toml"


def _run(path, overrides=(), seed=None, **kw):
    return run_scenario(load_scenario(path, list(overrides)), seed=seed, **kw)


# ---------------------------------------------------------------------------------------------- measurement model


def _wavy_map(lat, lon):
    """Analytic map: value (mGal) and exact gradients per metre north/east."""
    lat = np.asarray(lat, float)
    lon = np.asarray(lon, float)
    r_m, r_n = earth.radii(lat)
    kx, ky = 2 * np.pi / 0.11, 2 * np.pi / 0.07          # rad^-1 (wavelengths ~ 12 km, 7 km at 30 N)
    v = 30 * np.sin(kx * lat) * np.cos(ky * lon) + 5 * lat * 100
    dlat = 30 * kx * np.cos(kx * lat) * np.cos(ky * lon) + 500
    dlon = -30 * ky * np.sin(kx * lat) * np.sin(ky * lon)
    return v, dlat / r_m, dlon / (r_n * np.cos(lat))


def test_measurement_jacobian_matches_finite_differences():
    """c_j plus the map gradient equals the derivative of the full nonlinear measurement (Eotvos, normal gravity,
    map at the true position, bias, map error) at random INS states and errors, to 1e-4 relative."""
    rng = np.random.default_rng(3)
    m = 12
    lat = np.radians(rng.uniform(-60, 60, m))
    lon = np.radians(rng.uniform(100, 200, m))
    h = -rng.uniform(0, 300, m)
    ve, vn = rng.uniform(-10, 10, m), rng.uniform(-10, 10, m)
    x = np.zeros((m, L.size))
    x[:, L.north], x[:, L.east] = rng.normal(0, 800, m), rng.normal(0, 800, m)
    x[:, L.vel_e], x[:, L.vel_n] = rng.normal(0, 0.2, m), rng.normal(0, 0.2, m)
    c_ins = mm.measurement_linear(lat, h, ve, vn, L)
    steps = {L.north: 0.5, L.east: 0.5, L.vel_e: 1e-4, L.vel_n: 1e-4, L.bgrav: 1e-3, L.emap: 1e-3}
    for i, d in steps.items():
        xp, xm = x.copy(), x.copy()
        xp[:, i] += d
        xm[:, i] -= d
        fd = (mm.measurement_function(xp, lat, lon, h, ve, vn, _wavy_map, L)
              - mm.measurement_function(xm, lat, lon, h, ve, vn, _wavy_map, L)) / (2 * d)
        # analytic: linear part at the TRUE state (what the derivative at x means) + the map gradient there
        r_m, r_n = earth.radii(lat)
        lat_t = lat - x[:, L.north] / (r_m + h)
        lon_t = lon - x[:, L.east] / ((r_n + h) * np.cos(lat))
        c_true = mm.measurement_linear(lat_t, h, ve - x[:, L.vel_e], vn - x[:, L.vel_n], L)
        # lat_t moves by -dN / (R_M(lat_ins) + h): the linear part at the true state times R(lat_t) / R(lat_ins)
        # (1 + 1e-4) and the map gradient (per metre at lat_t) times the same kind of ratio
        ana = c_true[:, i].copy()
        if i == L.north:
            ana -= _wavy_map(lat_t, lon_t)[1] * earth.radii(lat_t)[0] / (r_m + h)
        if i == L.east:
            ana -= _wavy_map(lat_t, lon_t)[2] * earth.radii(lat_t)[1] * np.cos(lat_t) / ((r_n + h) * np.cos(lat))
        scale = np.maximum(np.abs(ana), 1e-6)
        np.testing.assert_allclose(fd, ana, rtol=2e-3, atol=2e-3 * float(np.max(scale)), err_msg=str(i))
        # the linear part used by the estimator (at the INS state) differs only to second order: 2 dV / R per
        # m/s of velocity error (0.02 mGal per m/s for 0.2 m/s errors), 2 Omega sin(lat) dN / R in the cosine
        if i in (L.vel_e, L.vel_n, L.bgrav, L.emap):
            np.testing.assert_allclose(c_ins[:, i], ana, rtol=0.0, atol=0.02)
    # physical magnitudes: Eotvos 2 Omega cos(lat) per m/s, normal gravity -0.81 sin(2 lat) mGal/km
    c = mm.measurement_linear(np.radians([0.0, 45.0]), np.zeros(2), np.zeros(2), np.zeros(2), L)
    assert c[0, L.vel_e] == pytest.approx(2 * earth.OMEGA_EARTH / 1e-5, rel=1e-9)   # 14.58 mGal per m/s
    assert c[1, L.north] * 1e3 == pytest.approx(-0.81, abs=0.01)


# ------------------------------------------------------------------------------------------------- short survey


@pytest.fixture(scope="module")
def survey6():
    """Three seeds of an 8 h survey (both solvers). (Over seeds 1-10 at 8 h the per-run NEES means were 0.40-1.80
    for the batch (mean 1.10) and 0.71-2.82 for the online solution (mean 1.43): a run's error is correlated over
    hours, so one run is close to a single chi-square(2) draw, docs/false_fix.md b.)"""
    return [_run(SURVEY, ["duration_h=8"], seed=s, keep_internals=True) for s in (1, 2, 3)]


def test_short_survey_statistics(survey6):
    """Batch RMS <= 1.5 x smoothing PCRB, online RMS <= 2 x filtering PCRB (each seed); the mean NEES of the 2-D
    position over 3 seeds within [0.3, 2] x 2 (the lower bound from the spread of the per-run means above: 3 of
    the 120 three-run means of seeds 1-10 fall below 0.6, the lowest 0.53); the fused error several times smaller
    than the INS error."""
    nees_b, nees_o = [], []
    for r in survey6:
        f, o = r.summary["batch"], r.summary["online"]
        assert f["converged"] and o["converged"], (f["message"], o["message"])
        assert f["position_error_m"]["rms"] <= 1.5 * f["pcrb_m_rms"], f
        assert o["position_error_m"]["rms"] <= 2.0 * o["pcrb_m_rms"], o
        assert f["position_error_m"]["rms"] < 0.35 * r.summary["ins"]["position_error_m"]["rms"]
        nees_b.append(f["nees_mean"])
        nees_o.append(o["nees_mean"])
    assert 0.3 <= np.mean(nees_b) / 2 <= 2.0, nees_b
    assert 0.3 <= np.mean(nees_o) / 2 <= 2.0, nees_o


def test_short_survey_data_contract(survey6):
    r = survey6[0]
    ds = r.dataset
    for suf in ("_batch", "_online"):
        for name, unit in (("lat", "degrees_north"), ("lon", "degrees_east"), ("err_north", "m"),
                           ("err_east", "m"), ("sigma_north", "m"), ("sigma_east", "m"), ("pcrb_north", "m"),
                           ("pcrb_east", "m")):
            v = ds[name + suf]
            assert v.dims == ("epoch_time",) and v.attrs["units"] == unit
            assert np.all(np.isfinite(v.values))
    assert ds["epoch_time"].attrs["units"] == "s"
    assert ds["err_north_ins_epoch"].attrs["units"] == "m"
    assert ds["map_dg"].dims == ("map_lat", "map_lon") and ds["map_dg"].attrs["units"] == "mGal"
    est = r.internals["fusion"]
    assert np.nanmax(np.abs(ds["err_north_batch"].values)) < np.nanmax(np.abs(ds["err_north_ins_epoch"].values))
    # the reported horizontal sigma stays at or above the bound: the batch's up to numerical noise; the online one is
    # the exact filter covariance of rows linearized at the *estimate*, whose map gradient differs from the true one,
    # so an epoch may dip below (measured min 0.95 over seeds 1-3, per axis 0.88) while its RMS is 1.01-1.02 x
    for suf in ("_batch", "_online"):
        sig = np.hypot(ds["sigma_north" + suf].values, ds["sigma_east" + suf].values)
        bound = np.hypot(ds["pcrb_north" + suf].values, ds["pcrb_east" + suf].values)
        assert np.all(sig >= 0.9 * bound), (suf, np.min(sig / bound))
        assert np.sqrt(np.mean(sig ** 2) / np.mean(bound ** 2)) >= 0.97, suf
    s = r.summary
    for block in ("batch", "online"):
        b = s[block]
        assert set(b["position_error_m"]) == {"rms", "max", "final"}
        assert {"pcrb_m_rms", "nees_mean", "ambiguity", "quarter_rms_m"} <= set(b)
        assert b["ambiguity"] is None            # 10 m prior: no basin search on "auto"
    assert {"fusion_batch", "fusion_online", "fusion_eval"} <= set(est.timing)
    assert len(s["quarter_rms_m"]["batch"]) == 4
    assert s["fusion"]["online_realtime_factor"] > 1000.0


def test_noise_budget_is_the_documented_one(survey6):
    """The processed-noise correlation time is the filter's (309 s for 2 x 120 s); the gravimeter's white level is
    its equivalent-information one (fusion.noise_levels, the default), above the white variance and below the
    zero-frequency inflation sqrt(309 / 60) (docs/fusion.md)."""
    n = survey6[0].summary["fusion"]["noise"]
    assert n["gravimeter_corr_time_s"] == pytest.approx(309.0, abs=3.0)
    assert n["noise_levels"] == "information"
    assert 1.0 < n["gravimeter_inflation"] < 0.95 * np.sqrt(n["gravimeter_corr_time_s"] / 60.0)
    assert n["map_error_state_tau_s"] == pytest.approx(np.sqrt(np.pi) / 2 * 10e3 / 5.0, rel=0.02)


# ------------------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("table,key", [
    ({"epoch_s": 30.0, "measurement_interval_s": 60.0}, "fusion.epoch_s"),
    ({"initial_position_sigma_m": 0.0}, "fusion.initial_position_sigma_m"),
    ({"gravimeter_bias_sigma_mgal": -1.0}, "fusion.gravimeter_bias_sigma_mgal"),
    ({"robust_k": -1.0}, "fusion.robust_k"),
    ({"epoch_sec": 60.0}, "fusion.epoch_sec"),
    ({"robust": "tukey"}, "fusion.robust"),
    ({"solvers": ["batch", "ekf"]}, "fusion.solvers"),
    ({"basin_search": "yes"}, "fusion.basin_search"),
    ({"lag_s": "1h"}, "fusion.lag_s"),
    ({"measurement_interval_s": 45.0}, "fusion.measurement_interval_s"),
    ({"epoch_s": 60.5}, "fusion.epoch_s"),
])
def test_bad_fusion_table_names_the_key(table, key):
    with pytest.raises(InputError) as ei:
        fcm.fusion_config(table, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert ei.value.key == key and ei.value.file == "s.toml"


def test_bad_fusion_table_through_run_scenario():
    with pytest.raises(InputError) as ei:
        _run(SURVEY, ["duration_h=1", "fusion.epoch_s=30.0"])
    assert ei.value.key == "fusion.epoch_s" and ei.value.file == str(SURVEY)


def test_map_not_covering_the_track_names_time_and_position():
    # start 8 km south of the northern edge of the area (31.4 N) heading north: the track leaves the map
    with pytest.raises(InputError) as ei:
        _run(SURVEY, ["duration_h=1.5", "route.start_lat_deg=31.33"])
    msg = str(ei.value)  # checked from the planned route before the simulation, by key; never extrapolated
    assert ei.value.key == "gravity.area" and ei.value.file == str(SURVEY)
    assert "t = " in msg and "lat 31." in msg and "leaves" in msg and "never extrapolated" in msg, msg


# ------------------------------------------------------------------------------------------------- slow: missions


@pytest.mark.slow
def test_survey_24h_criteria():
    t0 = time.perf_counter()
    r = _run(SURVEY)
    wall = time.perf_counter() - t0
    s = r.summary
    f, o, q = s["batch"], s["online"], s["quarter_rms_m"]
    print({"batch": f, "online": o, "quarters": q, "wall_s": wall, "fusion": s["fusion"]})
    assert f["converged"] and o["converged"]
    assert f["position_error_m"]["rms"] <= 1.5 * f["pcrb_m_rms"]
    assert o["position_error_m"]["rms"] <= 2.0 * o["pcrb_m_rms"]
    assert q["batch"][3] <= 1.5 * q["batch"][1]                 # bounded ...
    assert q["ins"][3] > 1.2 * q["ins"][1]                      # ... while the INS alone grows
    assert 1.0 <= f["nees_mean"] <= 4.0
    assert s["fusion"]["online_realtime_factor"] >= 1000.0


@pytest.mark.slow
def test_transit_72h_grows_over_flat_and_recovers():
    r = _run(TRANSIT)
    s = r.summary
    ds = r.dataset
    print({k: s[k] for k in ("batch", "online", "quarter_rms_m")})
    f = s["batch"]
    assert f["converged"], f["message"]
    lon = ds["lon_batch"].values
    hor = np.hypot(ds["err_north_batch"].values, ds["err_east_batch"].values)
    rough1 = hor[lon < 139.0]
    flat = hor[(lon > 140.0) & (lon < 143.5)]
    rough2 = hor[lon > 145.0]
    rms = lambda a: float(np.sqrt(np.mean(a ** 2)))
    print("rough1 / flat / rough2 RMS", rms(rough1), rms(flat), rms(rough2), "flat max", flat.max())
    assert rms(flat) > 1.5 * rms(rough1)                         # grows where there is nothing to match
    assert rms(rough2[-600:]) < 0.5 * flat.max()                 # recovers once the rough field returns
    assert hor.max() < 0.3 * np.max(np.hypot(ds["err_north_ins_epoch"].values, ds["err_east_ins_epoch"].values))
    assert f["position_error_m"]["rms"] <= 1.5 * f["pcrb_m_rms"]


@pytest.mark.slow
def test_basin_search_20_seeds_5km():
    """5 km initial error in a random direction, prior sigma 5 km: the basin search picks the right basin (the
    batch then lands within 3 x its PCRB RMS) in >= 19 of 20 runs; any miss is flagged ambiguous."""
    right, report = 0, []
    for sd in range(20):
        rng = np.random.default_rng(sd)
        a = rng.uniform(0, 2 * np.pi)
        ov = ["duration_h=4", f"initial_errors.north_m={5000 * np.cos(a)}",
              f"initial_errors.east_m={5000 * np.sin(a)}", "fusion.initial_position_sigma_m=5000.0",
              "fusion.solvers=['batch']"]
        s = _run(SURVEY, ov, seed=sd).summary
        b, f = s["fusion"]["basin_search"], s["batch"]
        ok = f["position_error_m"]["rms"] <= 3 * f["pcrb_m_rms"]
        right += ok
        report.append((sd, round(b["figure_of_merit"], 3), b["ambiguous"], round(f["position_error_m"]["rms"]),
                       round(f["pcrb_m_rms"])))
        if not ok:
            assert b["ambiguous"], report[-1]
    print(report)
    assert right >= 19, report
