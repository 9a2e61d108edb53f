"""Information maps, predicted accuracy without simulation, and route planning (issue 13).

A small synthetic area (rough west of 140.3 E, flat east of it, 1 km truth) keeps the planner's tests quick; the
prediction is checked against a run's own bound on 2 h of the survey; the long validations (the 15-point
comparison against a Monte Carlo, the 20-seed planned transit) are study commands (docs/planning.md), a reduced
planned transit is a slow test."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rapins_grav.cli.main import main
from rapins_grav.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
TRANSIT = ROOT / "scenarios" / "planned_transit.toml"
AREA = """name = "test_rough_flat"
lat_min_deg = 29.6
lat_max_deg = 30.4
lon_min_deg = 139.8
lon_max_deg = 140.9
truth_spacing_m = 1000.0
seed = 11
[field]
kind = "spectral"
model = "markov2"
correlation_length_km = 15.0
transition_km = 10.0
[[field.zones]]
lon_max_deg = 140.3
sigma_mgal = 25.0
[[field.zones]]
sigma_mgal = 3.0
"""
BOUNDARY_LON = 140.3
START, GOAL = (29.75, 140.42), (30.25, 140.42)      # flat ground, 11 km east of the rough zone's edge


@pytest.fixture(scope="module")
def area(tmp_path_factory):
    d = tmp_path_factory.mktemp("area")
    (d / "rough_flat.toml").write_text(AREA)
    from rapins_grav.gravity.area import load_area
    from rapins_grav.gravity.field import synthesize_truth
    from rapins_grav.gravity.maps import make_map, write_map

    truth = synthesize_truth(load_area(str(d / "rough_flat.toml")))
    mp = make_map(truth, resolution_arcmin=1.0, map_error_mgal=2.0, map_error_corr_km=10.0, seed=5)
    write_map(mp, d / "map.nc")
    return d


@pytest.fixture(scope="module")
def transit_cfg(area):
    """planned_transit's sensors on the small area: a 3 h direct route north over the flat zone."""
    from rapins_grav.mission.config import load_scenario

    return load_scenario(TRANSIT, [f'gravity.area="{area / "rough_flat.toml"}"', "duration_h=3.0",
                                   f"route.waypoints=[[{START[0]}, {START[1]}], [{GOAL[0]}, {GOAL[1]}]]",
                                   "output.figures=false"])


@pytest.fixture(scope="module")
def planning(area, transit_cfg):
    from rapins_grav.gravity.maps import read_map
    from rapins_grav.mission.route_planning import plan_on_map

    mp = read_map(area / "map.nc")
    plan, info, model = plan_on_map(mp, START, GOAL, 5.0, cfg=transit_cfg, max_detour=1.3, grid_km=2.0)
    return mp, plan, info, model


# --- the error-free navigator ---------------------------------------------------------------------------------

def test_ideal_output_is_the_error_free_navigator():
    """Along a straight north-going track the ideal output's rate-gyro reading is the ENU up-rate Omega sin(lat)
    (no heading rate), the specific force is -g (plus the Coriolis terms) and the error model built on it equals
    the one built on an error-free navigator run."""
    from rapins_grav.ins import earth, error_model
    from rapins_grav.ins.rapins import ideal_output
    from rapins_grav.ins.route_plan import build_trajectory
    from rapins_grav.mission.route_table import route_spec

    traj = build_trajectory(route_spec({"kind": "legs", "start_lat_deg": 30.0, "start_lon_deg": 140.0,
                                        "speed_m_s": 5.0, "legs": [{"heading_deg": 0.0, "duration_h": 1.0}]}),
                            dt_s=1.0, duration_s=600.0)
    nav = ideal_output(traj)
    lat = traj.lat_rad
    np.testing.assert_allclose(nav.rate_gyro, earth.OMEGA_EARTH * np.sin(lat), rtol=1e-9, atol=1e-12)
    g = earth.normal_gravity(lat, traj.h_m)
    np.testing.assert_allclose(nav.f_meas_enu[:, 2], g, rtol=1e-4)
    tr = error_model.track_from_navigator(nav)
    np.testing.assert_allclose(tr.azimuth, traj.heading_rad)
    np.testing.assert_allclose(tr.vel_n, 5.0, rtol=1e-9)


# --- information maps -----------------------------------------------------------------------------------------

def _plane_wave(wavelength_m=20e3, amp=10.0, angle_deg=0.0, n=161, step_deg=0.01):
    lat = 0.5 + step_deg * np.arange(n)
    lon = 140.0 + step_deg * np.arange(n)
    from rapins_grav.ins.earth import radii

    r_m, r_n = radii(math.radians(lat.mean()))
    y = np.radians(lat - lat[0])[:, None] * float(r_m)
    x = np.radians(lon - lon[0])[None, :] * float(r_n) * math.cos(math.radians(lat.mean()))
    k = 2 * np.pi / wavelength_m
    a = math.radians(angle_deg)
    v = amp * np.sin(k * (math.cos(a) * y + math.sin(a) * x))
    return xr.DataArray(v, dims=("lat", "lon"), coords={"lat": lat, "lon": lon}), k


def test_information_of_a_plane_wave_with_white_noise():
    """<g g^T> / N0 = A^2 k^2 / 2 / N0 along the wave vector, nothing across it, at every heading."""
    from rapins_grav.gravity.information import information_map

    da, k = _plane_wave(angle_deg=0.0)
    n0 = 800.0
    info = information_map(da, white_density_mgal2_m=n0, along_track_cov=None, window_km=20.0)
    inner = dict(lat=slice(0.7, 1.9), lon=slice(140.2, 141.4))
    expect = 10.0 ** 2 * k ** 2 / 2 / n0 * 1e3      # per km of track
    np.testing.assert_allclose(float(info["info_nn"].sel(inner).median()), expect, rtol=0.03)
    assert float(np.abs(info["info_ee"].sel(inner)).max()) < 1e-3 * expect
    assert float(np.abs(info["info_ne"].sel(inner)).max()) < 1e-3 * expect


def test_correlated_map_error_makes_the_heading_matter():
    """With a correlated map error only the along-track wavenumber is whitened: a track crossing the wave (heading
    along its wave vector, 45 deg here) keeps H(k)^2 of the white-noise information, one along the crests gets the
    k = 0 value; the best and worst headings say so."""
    from rapins_grav.gravity.information import along_track_spectrum, information_map

    da, k = _plane_wave(angle_deg=45.0, wavelength_m=15e3)
    n0 = 800.0
    cov = lambda r: 4.0 * np.exp(-(np.asarray(r) / 10e3) ** 2)
    info = information_map(da, white_density_mgal2_m=n0, along_track_cov=cov, window_km=20.0)
    inner = dict(lat=slice(0.8, 1.8), lon=slice(140.3, 141.3))
    assert float(info["best_heading_deg"].sel(inner).median()) == 45.0
    assert float(info["worst_heading_deg"].sel(inner).median()) == 135.0
    s = along_track_spectrum(cov, np.array([k, 0.0]))
    full = 10.0 ** 2 * k ** 2 / 2 / n0 * 1e3
    best = float(info["info_trace_best"].sel(inner).median())
    worst = float(info["info_trace_worst"].sel(inner).median())
    np.testing.assert_allclose(best, full * n0 / (n0 + s[0]), rtol=0.05)
    np.testing.assert_allclose(worst, full * n0 / (n0 + s[1]), rtol=0.05)
    # the spectrum of a Gaussian covariance sigma^2 exp(-(r/L)^2) is sigma^2 sqrt(pi) L exp(-(kL)^2 / 4)
    np.testing.assert_allclose(s, 4.0 * math.sqrt(math.pi) * 10e3 * np.exp(-(np.array([k, 0.0]) * 10e3) ** 2 / 4),
                               rtol=1e-3)


def test_suitability_statistics_of_a_plane_wave():
    """std A / sqrt 2, mean |gradient| 2 A k / pi, roughness A k h / 2 (north differences only, h the node step),
    half-value distance lambda / 4 (the mean of cos(k r) along and 1 across)."""
    from rapins_grav.gravity.information import suitability_statistics

    da, k = _plane_wave(angle_deg=0.0, wavelength_m=20e3)
    st = suitability_statistics(da, window_km=40.0)
    inner = dict(lat=slice(0.9, 1.6), lon=slice(140.4, 141.2))
    h = math.radians(0.01) * 6.34e6
    np.testing.assert_allclose(float(st["std_mgal"].sel(inner).median()), 10 / math.sqrt(2), rtol=0.05)
    np.testing.assert_allclose(float(st["mean_abs_gradient_mgal_per_km"].sel(inner).median()),
                               2 * 10 * k / math.pi * 1e3, rtol=0.03)
    np.testing.assert_allclose(float(st["roughness_mgal"].sel(inner).median()), 10 * k * h / 2, rtol=0.05)
    np.testing.assert_allclose(float(st["correlation_length_km"].sel(inner).median()), 20 / 4, rtol=0.1)


def test_information_dataset_resolution_and_cli(area, tmp_path, capsys):
    """The same area at 1' and 5': the coarse map carries less information (its budget adds the omission error);
    the CLI writes one group per map and the figure."""
    from rapins_grav.gravity.area import load_area
    from rapins_grav.gravity.field import synthesize_truth
    from rapins_grav.gravity.maps import make_map, write_map

    truth = synthesize_truth(load_area(str(area / "rough_flat.toml")))
    write_map(make_map(truth, resolution_arcmin=5.0, map_error_mgal=2.0, seed=5), tmp_path / "m5.nc")
    out = tmp_path / "info.nc"
    assert main(["map", "information", str(area / "map.nc"), str(tmp_path / "m5.nc"), "--speed-m-s", "5",
                 "--scenario", str(TRANSIT), "--out", str(out), "--png"]) == 0
    assert out.is_file() and out.with_suffix(".png").is_file()
    with xr.open_dataset(out, group="map") as a, xr.open_dataset(out, group="m5") as b:
        for v in ("info_nn", "info_ne", "info_ee", "info_heading_nn", "best_heading_deg", "std_mgal",
                  "roughness_mgal", "mean_abs_gradient_mgal_per_km", "correlation_length_km", "dg_navigation"):
            assert v in a and v in b, v
        rough = dict(lon=slice(139.95, 140.2))
        flat = dict(lon=slice(140.45, 140.75))
        assert float(a["info_trace"].sel(rough).median()) > 10 * float(a["info_trace"].sel(flat).median())
        assert float(b["info_trace"].sel(rough).median()) < 0.5 * float(a["info_trace"].sel(rough).median())
        assert a.attrs["map_error_model"] == "spatial"


# --- predicted accuracy --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def survey_pair():
    """A 2 h survey: a full run and the prediction of the same scenario and seed."""
    import rapins_grav as rg
    from rapins_grav.mission.predict import predict_scenario

    cfg = rg.load_scenario(ROOT / "scenarios" / "survey_lawnmower.toml", ["duration_h=2", "output.figures=false"])
    return cfg, rg.run_scenario(cfg).summary, predict_scenario(cfg)


def test_predict_matches_the_runs_own_bound(survey_pair):
    """Linearized along the truth instead of the INS track, the bound is the run's within 2 %."""
    from rapins_grav.mission.predict import prediction_summary

    _, run, pred = survey_pair
    s = prediction_summary(pred)
    for block in ("batch", "online"):
        assert s[block]["pcrb_m_rms"] == pytest.approx(run[block]["pcrb_m_rms"], rel=0.02), block
        assert s[block]["pcrb_m"]["rms"] == s[block]["pcrb_m_rms"]
    assert s["batch"]["pcrb_m"]["final"] == pytest.approx(s["online"]["pcrb_m"]["final"], rel=1e-4)


def test_noise_model_is_build_problems():
    """The budget without a track equals what build_problem gave the problem (same helpers, same region) at the
    zero-frequency white levels, which a budget without a track keeps (the run's default equivalent-information
    levels need the track's map gradient; docs/fusion.md)."""
    import rapins_grav as rg
    from rapins_grav.mission.measurement import noise_model
    from rapins_grav.mission.predict import predict_scenario

    cfg = rg.load_scenario(ROOT / "scenarios" / "survey_lawnmower.toml",
                           ["duration_h=2", "output.figures=false", 'fusion.noise_levels="zero_frequency"'])
    pred = predict_scenario(cfg)
    parts, env, gc = pred.internals["parts"], pred.internals["env"], pred.internals["gc"]
    from rapins_grav.mission.fusion_config import fusion_config

    fc = fusion_config(cfg["fusion"], cfg["_source"], step_s=1.0, gravimeter_interval_s=30.0)
    p = parts.problem
    nm = noise_model(gc, fc, env, float(np.mean(pred.internals["traj"].speed)), p.meas_lat_ins_rad,
                     p.meas_lon_ins_rad)
    assert nm.white_sigma_mgal == pytest.approx(float(p.meas_sigma_mgal[0]), rel=1e-12)
    assert nm.meas_grad_var == pytest.approx(p.meas_grad_var, rel=1e-12)
    assert nm.map_error_model == "spatial"


def test_predict_cli_writes_summary_and_bound(tmp_path, capsys):
    import json

    out = tmp_path / "pred"
    assert main(["predict", str(ROOT / "scenarios" / "survey_lawnmower.toml"), "--set", "duration_h=1",
                 "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["batch"]["pcrb_m"]) == {"rms", "max", "final"} and s["online"]["bound"] == "filtering PCRB"
    with xr.open_dataset(out / "bound.nc") as ds:
        assert ds["pcrb_north_batch"].attrs["units"] == "m"
        assert ds.sizes["epoch_time"] == 61
        assert np.all(ds["pcrb_horizontal_batch"].values <= ds["pcrb_horizontal_online"].values * (1 + 1e-9))
    assert (out / "prediction.png").is_file()


# --- planning -------------------------------------------------------------------------------------------------

def test_planner_sigma_follows_the_full_pcrb(area, transit_cfg, planning):
    """The planner's reduced recursion along the direct route against the filtering PCRB of the full model
    (`predict`) on the same map: RMS and final within 10 % (1 % measured: the planner reads the run's measurement
    rows)."""
    from rapins_grav.gravity.environment import build_environment, gravity_config
    from rapins_grav.mission.planning import predict_path
    from rapins_grav.mission.predict import predict_scenario

    mp, plan, info, model = planning
    gc = gravity_config(transit_cfg["gravity"], transit_cfg["_source"])
    env = build_environment(gc, 5, transit_cfg["_source"])      # map seed 5: the planner's map (make_map, seed 5)
    np.testing.assert_allclose(env.map["dg"].values, mp["dg"].values, atol=1e-4)   # the file is float32
    pred = predict_scenario(transit_cfg, env=env)
    path = predict_path(model, [START[0], GOAL[0]], [START[1], GOAL[1]])
    t = pred.epoch_time_s
    s_plan = np.interp(t, path.time_s, path.sigma_m)
    ratio_rms = np.sqrt(np.mean(s_plan ** 2)) / np.sqrt(np.mean(pred.sigma_filtering_m ** 2))
    ratio_final = s_plan[-1] / pred.sigma_filtering_m[-1]
    assert 1 / 1.1 < ratio_rms < 1.1, ratio_rms
    assert 1 / 1.1 < ratio_final < 1.1, ratio_final


def test_plan_goes_through_the_rough_ground(planning):
    """Least final sigma within 1.3 x: the route leaves the flat line for the rough zone and ends with a smaller
    predicted sigma than the direct route."""
    _, plan, _, _ = planning
    assert plan.detour <= 1.3 + 1e-6
    assert plan.waypoints_deg[0].tolist() == pytest.approx(list(START))
    assert plan.waypoints_deg[-1].tolist() == pytest.approx(list(GOAL))
    assert plan.waypoints_deg[:, 1].min() < BOUNDARY_LON
    assert plan.path.final_sigma_m < 0.7 * plan.direct.final_sigma_m


def test_plan_least_time_under_a_sigma_bound(planning):
    """A bound between the planned route's peak and the direct route's: a feasible route, no faster than the
    direct one, whose sigma stays under the bound; a bound below anything achievable names the best achievable."""
    from rapins_grav.mission.route_planning import plan_route

    _, plan, _, model = planning
    bound = 0.5 * (max(plan.path.max_sigma_m, 0.6 * plan.direct.max_sigma_m) + plan.direct.max_sigma_m)
    p2 = plan_route(model, START, GOAL, max_sigma_m=bound, max_detour=1.5, grid_km=2.0)
    assert p2.path.max_sigma_m <= bound * 1.01
    assert p2.duration_s >= p2.direct.time_s[-1] - 1.0
    assert p2.length_m >= plan.direct.length_m - 1.0
    with pytest.raises(InputError, match="best achievable is [0-9]+ m"):
        plan_route(model, START, GOAL, max_sigma_m=20.0, max_detour=1.3, grid_km=2.0)


def test_route_file_round_trip(planning, tmp_path, transit_cfg):
    """ROUTE.toml's [route] is a scenario's route: the trajectory passes over the waypoints and ends at the goal
    after [plan].duration_h."""
    from rapins_grav.ins.route_plan import build_trajectory
    from rapins_grav.mission.route_planning import with_route, write_route
    from rapins_grav.mission.route_table import route_spec
    from rapins_grav.units import HOUR

    _, plan, _, _ = planning
    write_route(plan, tmp_path / "r.toml", header="test")
    cfg = with_route(transit_cfg, tmp_path / "r.toml")
    assert cfg["duration_h"] == pytest.approx(plan.duration_s / HOUR)
    tr = build_trajectory(route_spec(cfg["route"]), dt_s=1.0, duration_s=cfg["duration_h"] * HOUR)
    end = np.degrees([tr.lat_rad[-1], tr.lon_rad[-1]])
    d = math.hypot((end[0] - GOAL[0]) * 111e3, (end[1] - GOAL[1]) * 96e3)
    assert d < 2000.0, d


@pytest.mark.parametrize("argv, match", [
    (["plan", "--map", "MAP", "--from", "29.75,140.42", "--to", "30.25,140.42", "--speed-m-s", "0", "--out",
      "r.toml"], "speed above 0"),
    (["plan", "--map", "MAP", "--from", "31.5,140.42", "--to", "30.25,140.42", "--speed-m-s", "5", "--out",
      "r.toml"], "off the map"),
    (["plan", "--map", "MAP", "--from", "29.75,140.42", "--to", "30.25,140.42", "--speed-m-s", "5",
      "--max-sigma-m", "5", "--max-detour", "1.2", "--grid-km", "3", "--out", "r.toml"], "best achievable"),
    (["plan", "--map", "MAP", "--from", "29.75,140.42", "--to", "29.75,150.0", "--speed-m-s", "5", "--out",
      "r.toml"], "goal .* off the map"),
    (["plan", "--map", "MAP", "--from", "29.75,140.42", "--to", "30.25,140.42", "--speed-m-s", "5",
      "--max-detour", "0.9", "--out", "r.toml"], "detour factor of at least 1"),
    (["plan", "--map", "MAP", "--from", "29.75;140.42", "--to", "30.25,140.42", "--speed-m-s", "5", "--out",
      "r.toml"], "LAT,LON"),
    (["map", "information", "MAP", "--speed-m-s", "0", "--out", "i.nc"], "speed above 0"),
    (["predict", str(ROOT / "scenarios" / "paper_damped.toml")], "needs a \\[gravity\\] table"),
    (["predict", str(ROOT / "scenarios" / "survey_lawnmower.toml"), "--seed", "-1"], "0 <= seed < 2\\*\\*63"),
    (["predict", str(ROOT / "scenarios" / "survey_lawnmower.toml"), "--seed", str(2**63)], "0 <= seed < 2\\*\\*63"),
])
def test_bad_input_one_sentence_exit_2(argv, match, area, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = [str(area / "map.nc") if a == "MAP" else a for a in argv]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rapins-grav: error:"), err
    import re

    assert re.search(match, err), err
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_planned_transit_study_short(tmp_path):
    """The study with 4 seeds per route: the planned route's median final error is at most 0.6 x the direct one's
    (0.5 over 20 seeds, docs/planning.md) within a 1.3 x detour, and the planner's final sigma is within 1.3 of the
    MC RMS on the planned route."""
    from rapins_grav.studies.planned_transit import run_study

    s = run_study(runs=4, workers=2, out=tmp_path / "pt", progress=False)
    c = s["checks"]
    assert c["detour"] <= 1.3 + 1e-6
    assert c["final_error_ratio_planned_to_direct"] <= 0.6
    assert 1 / 1.3 <= c["planner_final_sigma_over_mc_rms_final"]["planned"] <= 1.3



@pytest.mark.parametrize("map_error_mgal", [0.0, 2.0])
def test_plan_then_predict_route_agree(area, tmp_path, capsys, map_error_mgal):
    """`plan` on a map file, then `predict --route` with the route file alone: the route file carries the map file,
    its map error, the speed and the depth (and no max_sigma_m when none was given), and the full filtering PCRB
    along the planned route has the planner's final and max sigma within 10 % (issue 16: the planner reads the
    run's measurement rows and noise, and carries the map error as a process with the along-track covariance of
    the run's map-error nodes)."""
    extra, tol = [], 1.1
    import json
    import tomllib

    from rapins_grav.gravity.area import load_area
    from rapins_grav.gravity.field import synthesize_truth
    from rapins_grav.gravity.maps import make_map, write_map

    mp = tmp_path / "map.nc"
    write_map(make_map(synthesize_truth(load_area(str(area / "rough_flat.toml"))), resolution_arcmin=1.0,
                       map_error_mgal=map_error_mgal, map_error_corr_km=10.0, seed=5), mp)
    route = tmp_path / "r.toml"
    assert main(["plan", "--map", str(mp), "--from", f"{START[0]},{START[1]}", "--to", f"{GOAL[0]},{GOAL[1]}",
                 "--speed-m-s", "5", "--max-detour", "1.3", "--grid-km", "2", "--out", str(route)]) == 0
    data = tomllib.loads(route.read_text())
    assert data["gravity"] == {"map_file": str(mp.resolve()), "map_error_mgal": map_error_mgal,
                               "map_error_corr_km": 10.0}
    assert data["route"]["speed_m_s"] == pytest.approx(5.0) and data["route"]["depth_m"] == 100.0
    assert "max_sigma_m" not in data["plan"] and data["plan"]["max_detour"] == 1.3
    out = tmp_path / "pred"
    assert main(["predict", str(ROOT / "scenarios" / "survey_lawnmower.toml"), "--route", str(route),
                 "--no-figures", "--out", str(out)] + extra) == 0
    capsys.readouterr()
    s = json.loads((out / "summary.json").read_text())
    assert s["duration_h"] == pytest.approx(data["plan"]["duration_h"])
    assert s["fusion"]["noise"].get("error_sigma_in_mgal", 0.0) == map_error_mgal   # the route file's map error
    filt = s["online"]["pcrb_m"]
    for plan_key, pred_key in (("predicted_sigma_final_m", "final"), ("predicted_sigma_max_m", "max")):
        ratio = data["plan"][plan_key] / filt[pred_key]
        assert 1 / tol < ratio < tol, (plan_key, data["plan"][plan_key], filt[pred_key])


def test_plan_search_reports_progress(planning):
    """The search reports its estimated share done as it goes (never backwards), and 1 at the end (issue 16: every
    stage that can take more than a few seconds shows progress)."""
    from rapins_grav.mission.route_planning import plan_route

    _, plan, _, model = planning
    calls = []
    p = plan_route(model, START, GOAL, max_detour=1.3, grid_km=2.0, progress=calls.append)
    assert calls[-1] == 1.0 and len(calls) >= 4 and all(b >= a for a, b in zip(calls, calls[1:]))
    assert p.waypoints_deg.tolist() == plan.waypoints_deg.tolist()      # reporting changes nothing
