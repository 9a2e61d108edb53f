"""A real gravity field in runs: real grids (NetCDF, ICGEM .gdf) from any scenario on the command line, nested
tables that merge, paths from the working directory, a map error that perturbs a real map, a model region named by
a scenario, the map CLI's model grids, and bad input (one sentence naming the key, exit status 2, nothing written).
The model grids here are EGM96 to degree 120 (cached after ~3 s); the full real-data scenario is marked slow."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rapins_grav.atomic import atomic_write
from rapins_grav.cli import main as cli
from rapins_grav.errors import InputError
from rapins_grav.gravity.environment import gravity_config
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.run import run_scenario

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "scenarios" / "gravity_demo.toml"          # 5 h lawnmower at 30 N, 135 E on an area, no fusion
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"
REAL = ROOT / "scenarios" / "real_egm96_philippine_sea.toml"
QUICK_REAL = ["duration_h=1", "gravity.model_max_degree=120", 'fusion.estimators=["batch", "online", "pmf"]',
              "output.figures=false"]


def write_icgem_gdf(da: xr.DataArray, path, *, functional: str = "gravity_anomaly_cl", modelname: str = "test",
                    max_degree: int | None = None, units: str = "mgal", gap: float = 9999999.0) -> None:
    """Write `da` (dims lat, lon ascending, degrees) as an ICGEM .gdf grid, rows from north to south, NaN as the
    gap value, in the calculation service's layout (long_lat_value): the files `gravity.grids.read_grid` reads."""
    lat = np.asarray(da["lat"].values, dtype=float)
    lon = np.asarray(da["lon"].values, dtype=float)
    z = np.asarray(da.transpose("lat", "lon").values, dtype=float)
    step = float(lat[1] - lat[0])
    head = [("generating_institute", "rapins-grav"), ("product_type", "gravity_field"), ("body", "earth"),
            ("modelname", modelname), ("max_used_degree", str(max_degree if max_degree is not None else 0)),
            ("tide_system", "tide_free"), ("functional", functional), ("unit", units), ("refsysname", "WGS84"),
            ("long_lat_unit", "degree"), ("latlimit_north", f"{lat[-1]:.10f}"),
            ("latlimit_south", f"{lat[0]:.10f}"), ("longlimit_west", f"{lon[0]:.10f}"),
            ("longlimit_east", f"{lon[-1]:.10f}"), ("gridstep", f"{step:.10f}"),
            ("latitude_parallels", str(lat.size)), ("longitude_parallels", str(lon.size)),
            ("number_of_gridpoints", str(lat.size * lon.size)), ("gapvalue", f"{gap:.4f}"),
            ("grid_format", "long_lat_value")]

    def write(tmp):
        with open(tmp, "w") as fh:
            for k, v in head:
                fh.write(f"{k:>20s}     {v}\n")
            fh.write("\n")
            fh.write(f"{'longitude':>19s} {'latitude':>11s} {functional:>20s}\n")
            fh.write(f"{'[deg.]':>19s} {'[deg.]':>11s} {'[' + units + ']':>20s}\n")
            fh.write("end_of_head " + "=" * 44 + "\n")
            for i in range(lat.size - 1, -1, -1):
                for j in range(lon.size):
                    v = z[i, j]
                    fh.write(f"{lon[j]:19.6f} {lat[i]:11.6f} {gap if not np.isfinite(v) else v:20.6f}\n")

    atomic_write(path, write)


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    """EGM96 to 120 around the demo's route as a GMT NetCDF grid and as an ICGEM .gdf."""
    from rapins_grav.gravity import models as M
    from rapins_grav.gravity import model_grids as MG
    from rapins_grav.gravity.grids import write_gmt_grid

    ds = MG.model_grid(M.GridRequest("egm96", (29.5, 30.5, 134.6, 135.5), 2.0, "anomaly", 120))
    d = tmp_path_factory.mktemp("real")
    write_gmt_grid(ds["dg"], d / "grid.nc")
    write_icgem_gdf(ds["dg"], d / "grid.gdf", max_degree=120, modelname="EGM96")
    write_gmt_grid(ds["dg"].sel(lat=slice(29.9, 30.1)), d / "small.nc")
    holed = ds["dg"].copy()
    holed.values[12:18, 12:18] = np.nan                                  # a gap around the demo's start (30 N, 135 E)
    write_gmt_grid(holed, d / "holed.nc")
    xr.full_like(ds["dg"], np.nan).to_dataset(name="dg").to_netcdf(d / "empty.nc")
    inf = ds["dg"].copy()
    inf.values[0, 0] = np.inf
    write_gmt_grid(inf, d / "inf.nc")
    (d / "bad.nc").write_text("this is not NetCDF\n")
    (d / "bad.gdf").write_text("this is not a gdf grid\n")
    return d, ds


def _cli(capsys, scenario, out, *sets):
    args = ["run", str(scenario), "--out", str(out), "--quiet"]
    for s in sets:
        args += ["--set", s]
    rc = cli.main(args)
    return rc, capsys.readouterr().err.strip()


# ------------------------------------------------------------------------------------------- the command line


def test_map_file_on_an_area_scenario(grids, tmp_path, capsys):
    d, _ = grids
    rc, err = _cli(capsys, DEMO, tmp_path / "o", f"gravity.map_file={d / 'grid.nc'}", "output.figures=false")
    assert rc == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["gravity"]["source"]["kind"] == "map_file" and s["gravity"]["source"]["path"] == str(d / "grid.nc")
    assert s["gravity"]["map_sigma_mgal"] == pytest.approx(2.0, abs=1e-6)   # the demo's 2 mGal map error, kept


def test_nested_tables_merge_and_sources_replace_each_other(grids):
    d, _ = grids
    survey_gm = load_scenario(SURVEY)["gravity"]["gravimeter"]
    for sets in ([f"gravity.map_file={d / 'grid.nc'}"], [f'gravity={{map_file="{d / "grid.nc"}"}}']):
        g = load_scenario(SURVEY, sets)["gravity"]
        assert g["gravimeter"] == survey_gm and g["map_error_mgal"] == 2.0           # siblings stay
        assert "area" not in g and "map_resolution_arcmin" not in g                  # the file replaces the area
    g = load_scenario(SURVEY, ['gravity.model="egm96"', "gravity.model_region_deg=[28, 31, 134, 136]"])["gravity"]
    assert g["model"] == "egm96" and "area" not in g and g["gravimeter"] == survey_gm
    # back to an area from a model scenario; a route of another kind replaces the route
    cfg = load_scenario(REAL, ['gravity.area="philippine_sea_rough"'])
    g = cfg["gravity"]
    assert not any(k.startswith("model") or k.startswith("residual") for k in g) and g["area"] == "philippine_sea_rough"
    assert gravity_config(g, cfg["_source"]).area.endswith("philippine_sea_rough.toml")
    r = load_scenario(SURVEY, ['route={kind="legs", start_lat_deg=30.0, start_lon_deg=135.0, speed_m_s=5.0, '
                               'legs=[{heading_deg=0.0, duration_h=1.0}]}'])["route"]
    assert r["kind"] == "legs" and "line_count" not in r
    # a sub-table given alone still merges
    assert load_scenario(SURVEY, ["gravity.gravimeter={noise_mgal=0.3}"])["gravity"]["gravimeter"]["bias_mgal"] == 1.0


def test_relative_map_file_is_taken_from_the_working_directory(grids, tmp_path, monkeypatch):
    d, _ = grids
    monkeypatch.chdir(d)
    cfg = load_scenario(DEMO, ["gravity.map_file=grid.nc"])
    assert gravity_config(cfg["gravity"], cfg["_source"]).map_file == str(d / "grid.nc")
    monkeypatch.chdir(tmp_path)
    cfg = load_scenario(DEMO, ["gravity.map_file=grid.nc"])
    with pytest.raises(InputError) as e:
        gravity_config(cfg["gravity"], cfg["_source"])
    assert e.value.key == "gravity.map_file" and str(tmp_path) in str(e.value)


@pytest.mark.parametrize("setting, words", [
    ("gravity.map_file=nope.nc", ("gravity.map_file", "nope.nc", "not found")),
    ("gravity.map_file={d}/bad.nc", ("gravity.map_file", "bad.nc", "cannot be read as NetCDF")),
    ("gravity.map_file={d}/bad.gdf", ("gravity.map_file", "bad.gdf", "cannot be read as an ICGEM .gdf")),
    ("gravity.map_file={d}/small.nc", ("gravity.map_file", "the route leaves the map", "t = ")),
    ("gravity.map_file={d}/holed.nc", ("gravity.map_file", "holed.nc", "reaches a cell without data", "t = ")),
    ("gravity.map_file={d}/empty.nc", ("gravity.map_file", "empty.nc", "has no values")),
    ("gravity.map_file={d}/inf.nc", ("gravity.map_file", "inf.nc", "1 infinite value")),
    ("gravity.map_resolution_arcmin=2.0", ("gravity.map_resolution_arcmin", "synthetic areas only")),
])
def test_bad_map_files_are_one_sentence(grids, tmp_path, capsys, setting, words):
    d, _ = grids
    sets = [f"gravity.map_file={d / 'grid.nc'}"] if "map_resolution" in setting else []
    rc, err = _cli(capsys, DEMO, tmp_path / "o", *sets, setting.format(d=d))
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert all(w in err for w in words), err
    assert "gravity_demo.toml" in err and not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------------- real maps in runs


def test_map_error_perturbs_a_real_map(grids):
    """map_error_mgal adds a correlated error field to a real map, as to a synthetic product, and the noise budget
    has it; without it the map is the grid (the truth, no residual here)."""
    d, _ = grids
    runs = {}
    for err in (0.0, 2.0):
        res = run_scenario(load_scenario(DEMO, [f"gravity.map_file={d / 'grid.nc'}", f"gravity.map_error_mgal={err}",
                                                "gravity.map_error_corr_km=5.0"]))
        runs[err] = res
    diff = {e: r.dataset["dg_map_true_m"].values - r.dataset["dg_true_m"].values for e, r in runs.items()}
    assert np.max(np.abs(diff[0.0])) < 1e-9
    assert 0.8 < np.std(diff[2.0]) < 3.5 and np.std(np.diff(diff[2.0])) < 0.5 * np.std(diff[2.0])  # correlated
    assert runs[2.0].summary["gravity"]["map_sigma_mgal"] == pytest.approx(2.0, abs=1e-3)


def test_low_passed_real_map_knows_its_omission(grids):
    """gravity.map_lowpass_arcmin smooths the navigator's map (not the truth) and the budget gets the difference."""
    from rapins_grav.gravity.environment import build_environment

    d, _ = grids
    cfg = load_scenario(DEMO, [f"gravity.map_file={d / 'grid.nc'}", "gravity.map_error_mgal=0.0",
                               "gravity.map_lowpass_arcmin=30.0"])
    gc = gravity_config(cfg["gravity"], cfg["_source"])
    lat, lon = np.radians(np.full(50, 30.0)), np.radians(np.linspace(134.9, 135.2, 50))
    env = build_environment(gc, 1, cfg["_source"], track=(lat, lon, np.arange(50.0)))
    miss = env.map_sampler.sample(lat, lon)[0] - env.truth_dg.sample(lat, lon)[0]
    om = env.map.attrs["omission_error_mgal"]
    assert 0.05 < om < 5.0 and 0.05 < np.sqrt(np.mean(miss ** 2)) < 5.0 * om
    assert env.map_sigma_mgal == pytest.approx(om, rel=1e-6)


def test_icgem_gdf_reads_like_the_netcdf(grids, tmp_path):
    from rapins_grav.gravity.maps import read_map

    d, ds = grids
    a, b = read_map(d / "grid.nc"), read_map(d / "grid.gdf")
    assert np.allclose(a["lat"], b["lat"], atol=1e-12) and np.allclose(a["lon"], b["lon"], atol=1e-12)
    assert np.max(np.abs(a["dg"].values - b["dg"].values)) < 1e-4          # float32 vs 6 decimals
    assert b.attrs["max_used_degree"] == "120" and b.attrs["file_format"] == "ICGEM gdf"
    holed = ds["dg"].copy()
    holed[3, 4] = np.nan
    write_icgem_gdf(holed, tmp_path / "holed.gdf")
    h = read_map(tmp_path / "holed.gdf")["dg"].values
    assert np.isnan(h[3, 4]) and np.isfinite(h).sum() == h.size - 1
    # a .gdf carries its degree: the Tscherning-Rapp residual works from it
    res = run_scenario(load_scenario(DEMO, [f"gravity.map_file={d / 'grid.gdf'}", 'gravity.residual_model='
                                            '"tscherning_rapp"']))
    assert res.summary["gravity"]["residual"]["sigma_mgal"] == pytest.approx(31.93, abs=0.05)


def test_model_region_scenario_runs(tmp_path):
    """The real-data scenario, 1 h at degree 120: truth = model + residual (over the corridor), map = model + map
    error; the summary says what the field is made of and what the residual cost."""
    res = run_scenario(load_scenario(REAL, QUICK_REAL), keep_internals=True)
    g = res.summary["gravity"]
    assert g["source"]["kind"] == "model" and g["source"]["model"] == "egm96" and g["source"]["max_degree"] == 120
    r = g["residual"]
    assert r["kind"] == "tscherning_rapp" and r["sigma_mgal"] == pytest.approx(31.93, abs=0.05)
    # the cost: nodes are deterministic; the wall time only guards gross regressions on a shared machine (the
    # timed figure, 0.4-1.1 s for the 24 h route, is `rapins-grav bench --real`)
    assert r["synthesis_nodes"] < 2_000_000 and r["synthesis_s"] < 30.0
    ds = res.dataset
    miss = ds["dg_map_true_m"].values - ds["dg_true_m"].values          # -(residual) + map error
    assert 5.0 < np.std(miss) < 60.0
    for k in ("batch", "online", "pmf"):
        assert np.isfinite(res.summary[k]["position_error_m"]["rms"])
    # the INS feels the model's deflections plus the residual's: several arcsec
    assert 1.0 < float(np.sqrt(np.mean(ds["xi_true"].values ** 2))) < 30.0


@pytest.mark.parametrize("setting, key", [
    ("gravity.model_max_degree=400", "gravity.model_max_degree"),
    ('gravity.model="egm2020"', "gravity.model"),
    ("gravity.model_region_deg=[85.0, 95.0, 128.0, 136.0]", "gravity.model_region_deg"),
    ("gravity.model_region_deg=[20.0, 24.0, 128.0, 136.0]", "gravity.model_region_deg"),   # misses the route
    ('gravity.model_quantity="geoid"', "gravity.model_quantity"),
])
def test_bad_model_settings_are_one_sentence(tmp_path, capsys, setting, key):
    rc, err = _cli(capsys, REAL, tmp_path / "o", *QUICK_REAL, setting)
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert f"'{key}'" in err and "real_egm96_philippine_sea.toml" in err and not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------------- the map CLI


def test_map_make_model_and_its_bad_input(tmp_path, capsys):
    out = tmp_path / "m.nc"
    assert cli.main(["map", "make", "--model", "egm96", "--region", "24", "26", "130", "132.5", "--spacing-arcmin",
                     "10", "--max-degree", "120", "--out", str(out)]) == 0
    assert "13 x 16 nodes at 10', EGM96 to degree 120, anomaly" in capsys.readouterr().out
    with xr.open_dataset(out) as ds:
        assert ds.attrs["model"] == "egm96" and ds.attrs["max_degree"] == 120 and ds.attrs["quantity"] == "anomaly"
        assert set(ds.data_vars) == {"dg", "xi", "eta", "geoid"} and ds.attrs["Conventions"] == "CF-1.8"
    base = ["map", "make", "--model", "egm96", "--region", "24", "26", "130", "132", "--spacing-arcmin", "10"]
    bad = tmp_path / "bad.nc"
    for change, key in ((["--region", "85", "95", "0", "10"], "--region"), (["--max-degree", "400"], "--max-degree"),
                        (["--model", "egm2020"], "--model"), (["--quantity", "geoid"], "--quantity"),
                        (["--spacing-arcmin", "0.001"], "--spacing-arcmin")):
        rc = cli.main(base + change + ["--out", str(bad)])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and f"'{key}'" in err, err
        assert not bad.exists()


@pytest.mark.slow
def test_real_data_scenario_full(tmp_path):
    """The shipped real-data scenario as a fresh clone runs it (degree 360: the first run recovers EGM96's
    coefficients, ~2 minutes on 2 cores): every block of the summary, a consistent fusion, the residual's cost."""
    from rapins_grav.mission.outputs import run_to_folder

    res, out = run_to_folder(REAL, tmp_path / "real", overrides=["output.figures=false"])
    s = json.loads((out / "summary.json").read_text())
    for k in ("ins", "batch", "online", "tercom", "iccp", "pmf", "ekf"):
        assert np.isfinite(s[k]["position_error_m"]["rms"]), k
    assert s["gravity"]["residual"]["synthesis_nodes"] < 2_000_000 and s["gravity"]["residual"]["synthesis_s"] < 30.0
    assert 0.2 < s["batch"]["nees_mean"] < 3.0 and s["batch"]["monitor"]["failed_fraction"] < 0.2
    assert s["batch"]["hpl_m"]["misleading_fraction"] < 0.01
