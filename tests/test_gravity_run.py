"""Gravity in whole runs: the demo scenario, the gravimeter error budget, deflections in the navigator, a real grid
as the navigator's map, tracks that leave the map, the resolution figure, and the map CLI through the main CLI.

The error budget (test_budget_*): the processed gravimeter anomaly minus the truth at the true position is
    dg_meas - dg_true = F[E(INS) - E(true)] - F[gamma(INS) - gamma(true)] + F[tilt effect]
                        + (F[dg_true] - dg_true)  +  processed noise
where F is the processing chain (filter, delay compensation, decimation: `apply_processing_filter`), E the Eotvos
correction, gamma normal gravity (latitude and depth), the tilt effect f_z - f_U of the real platform, and
F[dg_true] - dg_true the filter's own error on the signal (smoothing of the field seen at 5 m/s). With the noise
off the budget closes to round-off; with it the residual is the processed noise, whose correlation (integral time
~309 s for tau = 120 s, N = 2) sets how many samples are effectively independent.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rapins_grav.cli import main as cli
from rapins_grav.ins import earth
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.run import run_scenario
from rapins_grav.gravity.gravimeter import tilt_effect_mgal
from rapins_grav.gravity.gravimeter_filter import apply_processing_filter, processed_noise_autocorrelation
from rapins_grav.ins.rapins import true_specific_force
from rapins_grav.units import ARCSEC, MGAL

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "scenarios" / "gravity_demo.toml"


def _run(*overrides):
    return run_scenario(load_scenario(DEMO, list(overrides)), keep_internals=True)


@pytest.fixture(scope="module")
def demo():
    return _run()


@pytest.fixture(scope="module")
def demo_noiseless():
    return _run("gravity.gravimeter.noise_mgal=0.0")


def budget(res) -> dict:
    """The error-budget terms of a run at its measurement times, mGal (see the module docstring)."""
    i = res.internals
    traj, nav, gc, env = i["traj"], i["nav"], i["gc"], i["env"]
    t = traj.time_s
    lat_t, lat_i, h_t, h_i = traj.lat_rad, nav.lat, traj.h_m, nav.h
    eot = (earth.eotvos(lat_i, nav.vel_e, nav.vel_n, h_i) - earth.eotvos(lat_t, traj.vel_e, traj.vel_n, h_t)) / MGAL
    g_lat = (earth.normal_gravity(lat_i, h_t) - earth.normal_gravity(lat_t, h_t)) / MGAL
    g_h = (earth.normal_gravity(lat_i, h_i) - earth.normal_gravity(lat_i, h_t)) / MGAL
    # tilt of the real platform z axis from the true vertical, toward the horizontal specific force along it
    dg = env.truth_dg.sample(lat_t, traj.lon_rad)[0] * MGAL
    xi = env.truth_xi.sample(lat_t, traj.lon_rad)[0] * ARCSEC if env.truth_xi is not None else 0.0 * dg
    eta = env.truth_eta.sample(lat_t, traj.lon_rad)[0] * ARCSEC if env.truth_eta is not None else 0.0 * dg
    f_n, _ = true_specific_force(traj, *earth.gravity_vector_enu(lat_t, h_t, dg, xi, eta))
    z = nav.c_pn[:, :, 2]
    zh = np.hypot(z[:, 0], z[:, 1])
    along = np.einsum("ni,ni->n", z[:, :2] / np.maximum(zh, 1e-300)[:, None], f_n[:, :2])
    tilt = tilt_effect_mgal(np.arcsin(np.minimum(zh, 1.0)), along, f_n[:, 2])
    out = {"tilt_raw": tilt, "tilt_rad": np.arcsin(np.minimum(zh, 1.0)), "a_h": along,
           "lin_eotvos_raw": 2.0 * earth.OMEGA_EARTH * np.cos(lat_t) * (nav.vel_e - traj.vel_e) / MGAL}
    for name, x in (("eotvos", eot), ("gamma_lat", -g_lat), ("gamma_h", -g_h), ("tilt", tilt),
                    ("lin_eotvos", out["lin_eotvos_raw"]), ("signal", dg / MGAL)):
        tm, out[name] = apply_processing_filter(t, x, gc.gravimeter)
    ds = res.dataset
    assert np.allclose(tm, ds["meas_time"].values)
    out["signal_filter"] = out.pop("signal") - ds["dg_true_m"].values
    out["predicted"] = out["eotvos"] + out["gamma_lat"] + out["gamma_h"] + out["tilt"] + out["signal_filter"]
    out["error"] = ds["dg_meas_m"].values - ds["dg_true_m"].values
    out["residual"] = out["error"] - out["predicted"]
    return out


def n_effective(res) -> float:
    """Effectively independent samples of the processed noise over the run: span / integral time."""
    gm = res.internals["gc"].gravimeter
    lags = np.arange(0.0, 4000.0, gm.measurement_interval_s)
    rho = processed_noise_autocorrelation(gm, lags, 1.0)
    t_int = gm.measurement_interval_s * (1.0 + 2.0 * rho[1:].sum())
    assert 290.0 < t_int < 330.0                      # ~309 s for tau 120 s, N = 2, 30 s interval
    tm = res.dataset["meas_time"].values
    return (tm[-1] - tm[0] + gm.measurement_interval_s) / t_int


def check_noise_residual(res, b):
    """Residual after removing the budget = processed noise: mean 0 and std noise_mgal, within 3.5 sigma of the
    sample statistics for n_eff independent samples (std of a mean s/sqrt(n), of a std s/sqrt(2 n))."""
    s = res.internals["gc"].gravimeter.noise_mgal
    n = n_effective(res)
    r = b["residual"]
    assert abs(r.mean()) < 3.5 * s / math.sqrt(n), (r.mean(), n)
    assert abs(r.std() / s - 1.0) < 3.5 / math.sqrt(2.0 * n), (r.std(), n)


# ------------------------------------------------------------------------------------------------- 1. demo + CLI


def test_demo_cli_writes_gravity_profile(tmp_path):
    out = tmp_path / "g"
    assert cli.main(["run", str(DEMO), "--out", str(out), "--quiet"]) == 0
    png = out / "gravity_profile.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and 20_000 < png.stat().st_size < 300_000
    ds = xr.open_dataset(out / "result.nc")
    # the truth along the rough area has the preset's spread, the gravimeter follows it within a few mGal
    assert 5.0 < float(ds["dg_true"].std()) < 60.0
    err = ds["dg_meas_m"].values - ds["dg_true_m"].values
    assert np.sqrt(np.mean(err ** 2)) < 3.0
    # 30 s output = 30 s measurement interval: every output sample after the start-up has a measurement
    assert np.isfinite(ds["dg_meas"].values).sum() == ds.sizes["meas_time"]
    ds.close()


# ------------------------------------------------------------------------------------------------- 2. error budget


def test_budget_closes_without_noise(demo_noiseless):
    b = budget(demo_noiseless)
    assert np.std(b["error"]) > 0.5                            # there is something to explain (~1 mGal)
    assert np.max(np.abs(b["residual"])) < 1e-4                # the budget is complete (round-off: ~1e-6 mGal)
    # the tilt effect is small but not nothing: below 0.7 mGal at worst for a damped platform (tilt < 45")
    assert np.max(b["tilt_rad"]) < 60 * ARCSEC
    assert np.max(np.abs(b["tilt_raw"])) < 1.0 and np.std(b["tilt"]) < 0.2


def test_budget_with_noise_leaves_the_gravimeter_noise(demo):
    b = budget(demo)
    check_noise_residual(demo, b)
    # the summary's meas-minus-true statistics are the budget's
    g = demo.summary["gravity"]["meas_minus_true_mgal"]
    assert g["std"] == pytest.approx(np.std(b["error"]), rel=1e-9)


def test_budget_pooled_over_seeds():
    """Eight runs (~0.3 s each) pooled: ~450 independent noise values, so mean and std are checked to ~0.08 mGal and
    ~12 %. Across seeds the measurement error itself has a mean of +-2 mGal (the Eotvos error of the damped velocity
    error, which follows the sea current): the budget explains it run by run."""
    cfg = load_scenario(DEMO)
    res_all, n = [], 0.0
    means = []
    for seed in range(1, 9):
        res = run_scenario(cfg, seed=seed, keep_internals=True)
        b = budget(res)
        res_all.append(b["residual"])
        means.append(np.mean(b["error"]))
        n += n_effective(res)
    r = np.concatenate(res_all)
    s = 0.5
    assert np.std(means) > 5.0 * s / math.sqrt(n / 8)          # the per-run error means differ: not noise
    assert abs(r.mean()) < 3.5 * s / math.sqrt(n)
    assert abs(r.std() / s - 1.0) < 3.5 / math.sqrt(2.0 * n)


def test_budget_large_east_velocity_error_is_eotvos():
    """Undamped, with a 0.5 m/s initial east velocity error: the Schuler velocity error (metres per second) makes an
    Eotvos error of tens of mGal, 2 Omega cos(lat) dV_E = 12.6 mGal per m/s at 30 N, captured by the budget."""
    res = _run("damping.enabled=false", "initial_errors.vel_e_m_s=0.5")
    b = budget(res)
    assert np.std(b["eotvos"]) > 10.0
    lin = b["lin_eotvos"]
    # first order: what is left is second order, dV^2/R (dV ~ 4 m/s: 0.25 mGal) and 2 Omega V_E d(cos lat)
    # (30 km of latitude error: 0.2 mGal), 2.5 % of the Eotvos error here
    assert np.sqrt(np.mean((b["eotvos"] - lin) ** 2)) < 0.04 * np.sqrt(np.mean(lin ** 2))
    check_noise_residual(res, b)
    # without the Eotvos term the residual would be tens of mGal
    assert np.std(b["residual"] + b["eotvos"]) > 10.0


# ------------------------------------------------------------------------------------------------- 3. deflections


def test_deflections_tilt_the_damped_platform(demo):
    off = _run("gravity.deflections=false")
    on_nav, off_nav = demo.internals["nav"], off.internals["nav"]
    ds = demo.dataset
    xi, eta = ds["xi_true"].values, ds["eta_true"].values      # arcsec, output grid
    assert np.all(off.dataset["xi_true"].values == 0.0)
    rms_defl = math.sqrt(np.mean(xi ** 2 + eta ** 2) / 2)
    assert 2.0 < rms_defl < 15.0                               # several arcsec in the rough area
    step = int(round(float(ds["time"][1] - ds["time"][0])))
    dz = (on_nav.c_pn[::step, :2, 2] - off_nav.c_pn[::step, :2, 2]) / ARCSEC
    # the damped platform levels to the plumb line: its z axis moves by (eta, xi) east and north
    for comp, defl in ((dz[:, 0], eta), (dz[:, 1], xi)):
        slope = np.polyfit(defl, comp, 1)[0]
        assert 0.9 < slope < 1.1 and np.corrcoef(defl, comp)[0, 1] > 0.9
    # velocity: the loop holds it to the log; what is left is ~ R/(1+k2) d(xi, eta)/dt, a fraction of a mm/s,
    # against g xi / w_s ~ 0.2 m/s for an undamped platform
    t = ds["time"].values
    k2 = demo.internals["gains"].k2
    pred = earth.mean_radius(math.radians(30.0)) / (1.0 + k2) * np.hypot(np.gradient(xi * ARCSEC, t),
                                                                         np.gradient(eta * ARCSEC, t))
    dv = np.hypot(on_nav.vel_e - off_nav.vel_e, on_nav.vel_n - off_nav.vel_n)[::step]
    ratio = np.sqrt(np.mean(dv ** 2)) / np.sqrt(np.mean(pred ** 2))
    assert 0.5 < ratio < 4.0, ratio
    # the start: the platform is aligned to the normal, so the deflection there is a step the loop settles in a few
    # minutes, with a velocity transient ~ g |deflection| / w_n (w_n = 2 pi / 5 min)
    w_n = 2.0 * math.pi / demo.internals["gains"].natural_period_s
    step0 = 9.8 * math.hypot(xi[0], eta[0]) * ARCSEC / w_n
    late = t > 1800.0
    assert 0.3 * step0 < np.max(dv[~late]) < 2.0 * step0
    assert np.max(dv[late]) < 3e-3


def test_run_deflections_match_truth_dataset(demo):
    from rapins_grav.gravity.environment import _truth

    truth = _truth(demo.internals["gc"].area)
    ds = demo.dataset
    pts = {"lat": xr.DataArray(ds["lat_true"].values, dims="p"), "lon": xr.DataArray(ds["lon_true"].values, dims="p")}
    for name in ("xi", "eta"):
        ref = truth[name].interp(pts, method="linear").values   # independent (bilinear) reading of the 250 m grid
        assert np.max(np.abs(ds[f"{name}_true"].values - ref)) < 0.05  # arcsec; field rms ~5"


# ------------------------------------------------------------------------------------------------- 4. a real grid


@pytest.fixture(scope="module")
def real_grid(tmp_path_factory):
    """A GMT (COARDS y/x) grid from a synthesized field: the error-free 1' product of the rough area, cut out."""
    from rapins_grav.gravity.environment import _map_noiseless
    from rapins_grav.gravity.grids import write_gmt_grid

    from rapins_grav.gravity.area import resolve_area_path

    mp = _map_noiseless(str(resolve_area_path("philippine_sea_rough")), 1.0)
    da = mp["dg"].sel(lat=slice(29.6, 30.6), lon=slice(134.5, 135.7))
    path = tmp_path_factory.mktemp("grid") / "gmt_grid.nc"
    write_gmt_grid(da, path)
    return path, da


def test_real_grid_without_residual_is_the_truth(real_grid):
    from rapins_grav.gravity.interp import MapSampler

    path, da = real_grid
    # the table merges into the demo's [gravity]: the file replaces the area, the gravimeter stays; no map error
    res = _run(f'gravity={{map_file="{path}", map_error_mgal=0.0}}')
    assert res.internals["gc"].gravimeter.noise_mgal == 0.5 and res.internals["gc"].area is None
    ds = res.dataset
    d = ds["dg_map_true_m"].values - ds["dg_true_m"].values
    assert np.max(np.abs(d)) < 1e-9
    # the file is the grid that was written (float32 storage: < 1e-3 mGal)
    ref = MapSampler.from_dataarray(da).sample(np.radians(ds["lat_true"].values), np.radians(ds["lon_true"].values))[0]
    assert np.max(np.abs(ds["dg_true"].values - ref)) < 1e-3
    # a real grid's deflections come from the grid itself (real_environment.deflections_of_grid): a few arcsec here
    xi_rms = float(np.sqrt(np.mean(ds["xi_true"].values ** 2)))
    assert 0.5 < xi_rms < 20.0
    check_noise_residual(res, budget(res))


def test_real_grid_with_residual(real_grid):
    path, _ = real_grid
    sigma = 1.5
    res = _run(f'gravity={{map_file="{path}", residual_sigma_mgal={sigma}, residual_corr_km=3.0, map_error_mgal=0.0}}')
    ds = res.dataset
    d = ds["dg_map_true_m"].values - ds["dg_true_m"].values      # = -residual at the true track
    # ~90 km of track, 3 km half-value distance: tens of independent values; the 1' map also smooths nothing here
    assert 0.5 * sigma < np.std(d) < 1.6 * sigma
    assert abs(np.mean(d)) < 1.0 * sigma
    # the noise budget has the synthesized band's sigma (99.93 % of the variance is resolved at 500 m)
    assert res.summary["gravity"]["map_sigma_mgal"] == pytest.approx(sigma, rel=1e-3)
    assert res.summary["gravity"]["residual"]["half_value_km"] == 3.0


# ------------------------------------------------------------------------------------------------- 5. bad input


def _cli_error(capsys, *extra):
    rc = cli.main(["run", str(DEMO), "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    return rc, err


def test_track_leaving_the_map_is_one_input_error(capsys, tmp_path):
    rc, err = _cli_error(capsys, "--out", str(tmp_path / "o"), "--set",
                         'route={kind="legs", start_lat_deg=30.0, start_lon_deg=135.0, speed_m_s=10.0, '
                         'legs=[{heading_deg=0.0, duration_h=5.0}]}')
    assert rc == 2 and len(err.splitlines()) == 1
    # checked from the planned route before the simulation: at the navigator map's edge (not the truth's), by key
    assert "'gravity.area'" in err and "philippine_sea_rough" in err and "t = " in err and "lat 31.36" in err
    assert "lon 135.0" in err and "gravity_demo.toml" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("setting, words", [('gravity.area="no_such_area"', ("gravity.area", "no_such_area")),
                                            ('gravity={map_file="missing.nc"}', ("gravity.map_file", "missing.nc"))])
def test_missing_area_or_map_file(capsys, tmp_path, setting, words):
    rc, err = _cli_error(capsys, "--out", str(tmp_path / "o"), "--set", setting)
    assert rc == 2 and len(err.splitlines()) == 1
    assert all(w in err for w in words) and "gravity_demo.toml" in err


# ------------------------------------------------------------------------------------------------- 6. resolution


def test_resolution_error_grows_with_spacing_rough_area():
    from rapins_grav.studies import resolution as r

    lat, lon = r.survey_track_deg(duration_h=6.0, sample_s=120.0)   # a quarter of the survey: fast
    tab = r.resolution_table(["philippine_sea_rough"], r.RESOLUTIONS_ARCMIN, (lat, lon))
    rms = tab["philippine_sea_rough"]["rms_mgal"]
    assert np.all(np.diff(rms) > 0)
    # markov2 field: the omission error grows ~ spacing^1.5 to ^2; 1' stays well under the 2-3 mGal map error
    assert rms[2] < 1.0 and rms[-1] > 1.5
    assert 1.2 < np.log(rms[-1] / rms[0]) / np.log(20.0) < 2.5
    md = r.markdown_table(tab)
    assert md.count("\n") == 2 + len(r.RESOLUTIONS_ARCMIN) and "| 1' (1.85 km) |" in md


@pytest.mark.slow
def test_resolution_main_writes_figure(tmp_path):
    out = tmp_path / "res.png"
    p = subprocess.run([sys.executable, "-m", "rapins_grav.studies.resolution", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300, env=dict(os.environ))
    assert p.returncode == 0, p.stderr
    assert out.stat().st_size < 300_000 and "seamount_chain" in p.stdout


# ------------------------------------------------------------------------------------------------- 7. map CLI


def test_map_cli_through_main(tmp_path, capsys):
    from rapins_grav.gravity.interp import MapSampler
    from rapins_grav.gravity.maps import read_map

    m = tmp_path / "m.nc"
    assert cli.main(["map", "make", "philippine_sea_rough", "--resolution-arcmin", "2", "--out", str(m)]) == 0
    capsys.readouterr()
    assert cli.main(["map", "info", str(m)]) == 0
    info = capsys.readouterr().out
    assert "spacing     2' lat x 2' lon = 3.695 km" in info               # 2' of latitude at 30 N
    run_dir = tmp_path / "run"
    assert cli.main(["run", str(DEMO), "--out", str(run_dir), "--quiet", "--set", "output.figures=false"]) == 0
    png = tmp_path / "m.png"
    assert cli.main(["map", "show", str(m), "--track", str(run_dir / "result.nc"), "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size < 300_000
    pts = tmp_path / "p.csv"
    pts.write_text("lat,lon\n30.0,135.0\n30.1,135.2\n29.9,134.8\n")
    capsys.readouterr()
    assert cli.main(["map", "sample", str(m), "--points", str(pts)]) == 0
    table = np.loadtxt(capsys.readouterr().out.splitlines()[1:], delimiter=",")
    ds = read_map(m)
    v, dn, de = MapSampler.from_dataarray(ds["dg"]).sample(np.radians(table[:, 0]), np.radians(table[:, 1]))
    assert np.allclose(table[:, 2], v, atol=1e-5) and np.allclose(table[:, 3], dn * 1e3, atol=1e-5)
    # the 2' map against the truth at those points: within the resolution error (~1 mGal) of the rough field
    from rapins_grav.gravity.environment import _truth
    from rapins_grav.gravity.area import resolve_area_path

    tv = MapSampler.from_dataarray(_truth(str(resolve_area_path("philippine_sea_rough")))["dg"]).sample(
        np.radians(table[:, 0]), np.radians(table[:, 1]))[0]
    assert np.max(np.abs(table[:, 2] - tv)) < 4.0
    rc = cli.main(["map", "sample", str(m), "--points", str(tmp_path / "none.csv")])
    assert rc == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1
