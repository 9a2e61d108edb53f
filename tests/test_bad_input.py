"""Bad input and a bad environment, for every command: exit status 2, exactly one stderr line that names the key or
the file, no traceback, nothing left in --out, and the check made before any simulation (an autouse guard makes
the simulation itself fail the test). NaN and infinities are tried for every float key of a scenario generated
from the schemas. Also: a diverged (non-finite) estimate is a failed run, strict JSON, --version and help."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w
import xarray as xr

from rapins_grav.cli.main import build_parser, main
from rapins_grav.gravity import environment as env_mod
from rapins_grav.gravity import field as field_mod
from rapins_grav.gravity.gravimeter import GravimeterConfig
from rapins_grav.mission import config
from rapins_grav.mission import run as run_mod
from rapins_grav.mission.fusion_config import FusionConfig

ROOT = Path(__file__).resolve().parents[1]
ROUTE = {"kind": "legs", "start_lat_deg": 30.0, "start_lon_deg": 135.0, "depth_m": 100.0, "speed_m_s": 10.0,
         "legs": [{"heading_deg": 0.0, "duration_h": 1.0}]}
IS_ROOT = os.geteuid() == 0
SKIP_ROOT = pytest.mark.skipif(IS_ROOT, reason="runs as root: chmod does not deny root")


class SimulationStarted(BaseException):
    """Raised by the guard: the simulation started although the input is bad (BaseException: no run_one catch)."""


@pytest.fixture
def real_run():
    """Requested by the tests that run a simulation: the guard below stays off."""


@pytest.fixture(autouse=True)
def no_simulation(request, monkeypatch):
    """Every case must be rejected before the simulation: its first expensive steps raise SimulationStarted."""
    if "real_run" in request.fixturenames:
        return

    def started(*args, **kwargs):
        raise SimulationStarted()
    monkeypatch.setattr(run_mod, "realize_sensor_errors", started)
    monkeypatch.setattr(env_mod, "build_environment", started)
    monkeypatch.setattr(field_mod, "synthesize_truth", started)


def bad(capsys, argv, *names, out=None) -> str:
    """Run the CLI in-process and assert the bad-input contract; returns the error line."""
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err and lines[0].startswith("rapins-grav"), err
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    for o in ([out] if out is not None and not isinstance(out, (list, tuple)) else out or []):
        o = Path(o)
        assert not o.exists() or (o.is_dir() and not any(o.iterdir())), f"{o} left behind"
    return lines[0]


# --- a scenario generated from the schemas ------------------------------------------------------------------------

def _defaults(schema: dict) -> dict:
    return {k: (_defaults(s) if isinstance(s, dict) else s.default) for k, s in schema.items() if s is not None}


def _is_float(f) -> bool:
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    return t.split("|")[0].strip() == "float"


def generated_scenario() -> dict:
    """Every key of config.SCHEMA at its default, a 1 h route, [gravity] with every float of the gravity and
    gravimeter configurations, [fusion] with every float field of FusionConfig (optional ones at a valid value)."""
    scen = _defaults(config.SCHEMA)
    scen["duration_h"] = 1.0
    scen["output"]["figures"] = False
    scen["route"] = json.loads(json.dumps(ROUTE))
    gc = env_mod.gravity_config({"area": "abyssal_plain"}, "x.toml")
    grav = {f.name: getattr(gc, f.name) for f in dataclasses.fields(gc) if _is_float(f)}
    grav["gravimeter"] = {f.name: getattr(GravimeterConfig(), f.name) for f in dataclasses.fields(GravimeterConfig)
                          if _is_float(f)}
    scen["gravity"] = {"area": "abyssal_plain", **grav}
    fus = {}
    for f in dataclasses.fields(FusionConfig):
        if _is_float(f):
            v = getattr(FusionConfig(), f.name)
            fus[f.name] = v if v is not None else 1000.0
    scen["fusion"] = fus
    return scen


def float_keys(table: dict, prefix: str = "") -> list[str]:
    """Dotted keys of every float in `table` (array-of-table entries as key[i])."""
    out = []
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += float_keys(v, key + ".")
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                out += float_keys(x, f"{key}[{i}].")
        elif isinstance(v, float):
            out.append(key)
    return out


def schema_float_keys(schema=config.SCHEMA, prefix="") -> list[str]:
    out = []
    for k, s in schema.items():
        if isinstance(s, dict):
            out += schema_float_keys(s, f"{prefix}{k}.")
        elif s is not None and s.kind in (float, config.AXES):
            out.append(prefix + k)
    return out


def set_key(table: dict, key: str, value) -> None:
    parts = key.replace("]", "").replace("[", ".").split(".")
    node = table
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    node[parts[-1]] = value


SCENARIO = generated_scenario()
FLOAT_KEYS = float_keys(SCENARIO)
SCHEMA_KEYS = schema_float_keys()
NONFINITE = {"nan": float("nan"), "inf": float("inf"), "-inf": float("-inf")}


def write_scenario(tmp_path: Path, scen: dict | None = None, name: str = "gen.toml") -> Path:
    p = tmp_path / name
    p.write_text(tomli_w.dumps(SCENARIO if scen is None else scen))
    return p


def test_the_generated_scenario_is_valid_and_covers_every_section(tmp_path, capsys):
    """The control: the generated scenario passes every check and reaches the simulation."""
    assert set(SCHEMA_KEYS) <= set(FLOAT_KEYS)
    assert {k.split(".")[0] for k in FLOAT_KEYS} >= {"route", "gravity", "fusion", "gyro", "damping"}
    assert any(k.startswith("gravity.gravimeter.") for k in FLOAT_KEYS) and len(FLOAT_KEYS) >= 70
    with pytest.raises(SimulationStarted):
        main(["run", str(write_scenario(tmp_path)), "--out", str(tmp_path / "out"), "--quiet"])


@pytest.mark.parametrize("value", ["nan", "inf"])
@pytest.mark.parametrize("key", FLOAT_KEYS)
def test_nonfinite_in_the_file(key, value, tmp_path, capsys):
    scen = json.loads(json.dumps(SCENARIO))
    set_key(scen, key, NONFINITE[value])
    path = write_scenario(tmp_path, scen)
    line = bad(capsys, ["run", path, "--out", tmp_path / "out", "--quiet"], path, f"'{key}'", value,
               out=tmp_path / "out")
    assert "finite" in line


ABSURD = {  # finite values far beyond any physical case: rejected by key before the simulation, not an overflow
    "gravity.map_error_mgal": 1e300, "gravity.map_error_corr_km": 1e300, "gravity.residual_sigma_mgal": 1e300,
    "gravity.gravimeter.noise_mgal": 1e300, "gravity.gravimeter.bias_mgal": -1e300,
    "gravity.gravimeter.drift_mgal_per_day": 1e300, "gravity.gravimeter.scale_factor_ppm": 1e300,
    "fusion.robust_k": 1e300, "fusion.initial_position_sigma_m": 1e-300, "fusion.gravimeter_bias_sigma_mgal": 1e300,
    "fusion.map_node_spacing_km": 1e-300, "fusion.basin_window_s": 1e300, "fusion.monitor_block_s": 1e-300,
    "fusion.epoch_s": 1e300, "initial_errors.east_m": -1e300, "initial_errors.roll_arcsec": 1e300,
    "initial_errors.vel_e_m_s": 1e300,
}


@pytest.mark.parametrize("key", sorted(ABSURD))
def test_absurd_finite_value(key, tmp_path, capsys):
    scen = json.loads(json.dumps(SCENARIO))
    set_key(scen, key, ABSURD[key])
    path = write_scenario(tmp_path, scen)
    bad(capsys, ["run", path, "--out", tmp_path / "out", "--quiet"], path, f"'{key}'", out=tmp_path / "out")


@pytest.mark.parametrize("key", SCHEMA_KEYS)
def test_minus_inf_by_set(key, tmp_path, capsys):
    path = write_scenario(tmp_path)
    bad(capsys, ["run", path, f"--set={key}=-inf", "--out", tmp_path / "out", "--quiet"], path, f"'{key}'", "-inf",
        out=tmp_path / "out")


def _kind(key: str):
    node = config.SCHEMA
    for part in key.split("."):
        node = node[part]
    return node.kind


@pytest.mark.parametrize("key", [k for k in SCHEMA_KEYS if _kind(k) == config.AXES])
def test_nonfinite_in_a_per_axis_list(key, tmp_path, capsys):
    path = write_scenario(tmp_path)
    bad(capsys, ["run", path, "--set", f"{key}=[0.0, inf, 0.0]", "--out", tmp_path / "out"], f"'{key}'")


@pytest.mark.parametrize("key", SCHEMA_KEYS)
def test_sweep_grid_nan(key, tmp_path, capsys):
    base = write_scenario(tmp_path)
    sw = tmp_path / "sw.toml"
    sw.write_text(f'base = "{base}"\nruns = 1\n[grid]\n"{key}" = [1.0, nan]\n')
    bad(capsys, ["sweep", sw, "--out", tmp_path / "out", "--quiet"], sw, f"'grid.{key}'", out=tmp_path / "out")


# --- run: files, keys, types, seeds, --out --------------------------------------------------------------------------

def _scen(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


BASE_TEXT = tomli_w.dumps({"name": "b", "duration_h": 1.0, "output": {"figures": False}, "route": ROUTE})

RUN_CASES = {
    # name: (scenario text or None for the generated one, extra argv, words expected in the line)
    "unknown top-level key": ('bogus = 1\n' + BASE_TEXT, [], ["'bogus'"]),
    "unknown nested key": (BASE_TEXT + '[initial_errors]\npitch_deg = 3.0\n', [], ["'initial_errors.pitch_deg'"]),
    "unknown section": (BASE_TEXT + '[depth_gage]\nnoise_m = 0.1\n', [], ["'depth_gage'"]),
    "unknown key by --set": (BASE_TEXT, ["--set", "damping.bogus=1"], ["'damping.bogus'"]),
    "string for a float": (BASE_TEXT, ["--set", "duration_h=long"], ["'duration_h'"]),
    "bool for a float": (BASE_TEXT, ["--set", "initial_errors.pitch_arcsec=true"], ["'initial_errors.pitch_arcsec'"]),
    "table for a float": (BASE_TEXT, ["--set", "duration_h={a = 1}"], ["'duration_h'"]),
    "int for a bool": (BASE_TEXT, ["--set", "damping.enabled=1"], ["'damping.enabled'"]),
    "value for a table": (BASE_TEXT.replace('name = "b"', 'name = "b"\ndamping = 5'), [], ["'damping'"]),
    "list of strings for per-axis": (BASE_TEXT, ["--set", 'accelerometer.bias_ug=["a"]'], ["'accelerometer.bias_ug'"]),
    "--set without =": (BASE_TEXT, ["--set", "duration_h"], ["--set", "duration_h"]),
    "--set through a value": (BASE_TEXT, ["--set", "duration_h.x=1"], ["duration_h.x"]),
    "seed -1 in the file": (BASE_TEXT, ["--set", "simulation.seed=-1"], ["'simulation.seed'"]),
    "seed 2**63 in the file": (BASE_TEXT, ["--set", f"simulation.seed={2**63}"], ["'simulation.seed'"]),
    "seed 1.5 in the file": (BASE_TEXT, ["--set", "simulation.seed=1.5"], ["'simulation.seed'"]),
    "--seed -1": (BASE_TEXT, ["--seed", "-1"], ["'--seed'", "2**63"]),
    "--seed 2**63": (BASE_TEXT, ["--seed", str(2**63)], ["'--seed'"]),
    "--seed 2**64": (BASE_TEXT, ["--seed", str(2**64)], ["'--seed'"]),
    "--seed not an integer": (BASE_TEXT, ["--seed", "abc"], ["--seed", "abc"]),
    "negative duration": (BASE_TEXT, ["--set", "duration_h=-1"], ["'duration_h'"]),
    "negative route speed": (BASE_TEXT, ["--set", "route.speed_m_s=-3"], ["'route.speed_m_s'"]),
    "missing route": ('name = "x"\n', [], ["'route'"]),
    "empty file": ("", [], ["'route'"]),
    "invalid TOML": ("name = \n", [], ["not valid TOML"]),
    "non-UTF-8 TOML": (b'name = "caf\xe9"\n', [], ["UTF-8"]),
    "unknown area": (BASE_TEXT + '[gravity]\narea = "atlantis"\n', [], ["'gravity.area'", "atlantis"]),
    "missing map file": (BASE_TEXT + '[gravity]\nmap_file = "nowhere.nc"\n', [], ["'gravity.map_file'"]),
    "unknown gravity key": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\nbogus = 1\n', [], ["'gravity.bogus'"]),
    "unknown gravimeter key": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\n[gravity.gravimeter]\nbogus = 1\n',
                               [], ["gravity.gravimeter.bogus"]),
    "unknown fusion key": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\n[fusion]\nbogus = 1\n', [],
                           ["'fusion.bogus'"]),
    "fusion without gravity": (BASE_TEXT + '[fusion]\nlag_s = 600.0\n', [], ["'fusion'"]),
    "damped period beyond Schuler": (BASE_TEXT, ["--set", "damping.enabled=true", "--set", "damping.natural_period_min=100"],
                                     ["'damping.natural_period_min'"]),
    "output interval not a multiple": (BASE_TEXT, ["--set", "simulation.output_interval_s=90.5"],
                                       ["'simulation.output_interval_s'"]),
    "unknown option": (BASE_TEXT, ["--bogus"], ["--bogus"]),
    "too many navigator steps": (BASE_TEXT, ["--set", "simulation.step_s=1e-6"], ["'simulation.step_s'"]),
    "absurd duration": (BASE_TEXT, ["--set", "duration_h=1e300"], ["'duration_h'"]),
    "output interval beyond the mission": (BASE_TEXT, ["--set", "simulation.output_interval_s=1e300"],
                                           ["'simulation.output_interval_s'"]),
    "depth loop faster than a step": (BASE_TEXT, ["--set", "depth_gauge.loop_period_s=1e-300"],
                                      ["'depth_gauge.loop_period_s'"]),
    "damped period shorter than a step": (BASE_TEXT, ["--set", "damping.natural_period_min=1e-300"],
                                          ["'damping.natural_period_min'"]),
    "map resolution out of range": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\nmap_resolution_arcmin = 1e300\n',
                                    [], ["'gravity.map_resolution_arcmin'"]),
    "gravimeter filter beyond the mission": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\n[gravity.gravimeter]\n'
                                             'filter_time_constant_s = 1e300\n', [],
                                             ["'gravity.gravimeter.filter_time_constant_s'"]),
    "gravimeter interval below a step": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\n[gravity.gravimeter]\n'
                                         'measurement_interval_s = 1e-300\n', [],
                                         ["'gravity.gravimeter.measurement_interval_s'"]),
    "mission shorter than a step": (BASE_TEXT, ["--set", "duration_h=1e-300"], ["'duration_h'", "navigator step"]),
    "initial position error beyond the Earth": (BASE_TEXT, ["--set", "initial_errors.north_m=1e300"],
                                                ["'initial_errors.north_m'"]),
    "initial pitch error beyond 90 deg": (BASE_TEXT, ["--set", "initial_errors.pitch_arcsec=-1e300"],
                                          ["'initial_errors.pitch_arcsec'"]),
    "initial azimuth error beyond 180 deg": (BASE_TEXT, ["--set", "initial_errors.azimuth_deg=1e300"],
                                             ["'initial_errors.azimuth_deg'"]),
    "fault fraction above one": (BASE_TEXT, ["--set", "faults.map_blunder_fraction=1.5"],
                                 ["'faults.map_blunder_fraction'", "fraction"]),
    "negative fault fraction": (BASE_TEXT, ["--set", "faults.gravimeter_outlier_fraction=-0.1"],
                                ["'faults.gravimeter_outlier_fraction'"]),
    "negative blunder size": (BASE_TEXT, ["--set", "faults.map_blunder_mgal=-5"], ["'faults.map_blunder_mgal'"]),
    "absurd outlier size": (BASE_TEXT, ["--set", "faults.gravimeter_outlier_mgal=1e300"],
                            ["'faults.gravimeter_outlier_mgal'"]),
    "route off the area's map": (BASE_TEXT.replace("start_lat_deg = 30.0", "start_lat_deg = 31.3") +
                                 '[gravity]\narea = "abyssal_plain"\n', [], ["'gravity.area'", "never extrapolated"]),
    "route off the map by --set": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\n',
                                   ["--set", "route.start_lon_deg=136.6"], ["'gravity.area'", "leaves"]),
    "unknown map product": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\nmap_product = "bogus"\n', [],
                            ["'gravity.map_product'", "bogus", "from_truth"]),
    "grid map product on an area": (BASE_TEXT + '[gravity]\narea = "abyssal_plain"\nmap_product = "grid"\n', [],
                                    ["'gravity.map_product'", "real grids"]),
}


@pytest.mark.parametrize("case", sorted(RUN_CASES))
def test_run_bad_input(case, tmp_path, capsys):
    text, extra, words = RUN_CASES[case]
    path = _scen(tmp_path, text)
    out = tmp_path / "out"
    line = bad(capsys, ["run", path, "--out", out] + extra, *words, out=out)
    if not case.startswith(("--seed", "unknown option")) and "--set" not in case:
        assert str(path) in line


def test_run_missing_file_and_folder(tmp_path, capsys):
    bad(capsys, ["run", tmp_path / "nope.toml", "--out", tmp_path / "o"], tmp_path / "nope.toml", "not found",
        out=tmp_path / "o")
    bad(capsys, ["run", tmp_path, "--out", tmp_path / "o"], str(tmp_path), "folder", out=tmp_path / "o")


@pytest.mark.parametrize("where", ["leaves the grid", "reaches a cell without data"])
def test_route_off_a_map_file(where, grid_file, tmp_path, capsys):
    """A real grid that does not cover the route (or has no data where the route goes): the key, never
    extrapolation, before the simulation."""
    grid = grid_file
    if where != "leaves the grid":
        with xr.open_dataset(grid_file) as ds:
            ds = ds.load()
        ds["dg"][2, 2] = np.nan
        grid = tmp_path / "holes.nc"
        ds.to_netcdf(grid)
    route = dict(ROUTE, start_lat_deg=30.1, start_lon_deg=135.25 if where != "leaves the grid" else 135.3)
    text = tomli_w.dumps({"name": "b", "duration_h": 1.0, "output": {"figures": False}, "route": route,
                          "gravity": {"map_file": str(grid)}})
    path = _scen(tmp_path, text)
    line = bad(capsys, ["run", path, "--out", tmp_path / "o"], path, "'gravity.map_file'", where.split()[0],
               out=tmp_path / "o")
    assert "lat 30.0000..30.4000" in line, line


@pytest.mark.parametrize("extra, key, words", [
    ({"map_product": "from_truth", "map_lowpass_arcmin": 2.0}, "gravity.map_lowpass_arcmin", "map_resolution_arcmin"),
    ({"map_product": "from_truth", "map_resolution_arcmin": 20.0}, "gravity.map_resolution_arcmin", "0.1..10"),
    ({"map_product": "grid", "map_resolution_arcmin": 2.0}, "gravity.map_resolution_arcmin", "from_truth"),
    ({"map_product": "from_truth"}, "gravity.map_file", "km beyond the route"),   # the grid is too small for it
])
def test_bad_map_product_of_a_real_grid(grid_file, tmp_path, capsys, extra, key, words):
    """A product made from a real field's truth: its keys checked, and the grid must reach the product's corridor
    margin around the route, before the simulation."""
    route = dict(ROUTE, start_lat_deg=30.05, start_lon_deg=135.25, legs=[{"heading_deg": 0.0, "duration_h": 0.5}])
    text = tomli_w.dumps({"name": "b", "duration_h": 0.5, "output": {"figures": False}, "route": route,
                          "gravity": {"map_file": str(grid_file), **extra}})
    path = _scen(tmp_path, text)
    bad(capsys, ["run", path, "--out", tmp_path / "o"], path, f"'{key}'", words, out=tmp_path / "o")


def test_route_inside_the_map_passes(grid_file, tmp_path):
    """The control: the same route and grid with the track inside reach the simulation."""
    route = dict(ROUTE, start_lat_deg=30.05, start_lon_deg=135.25, legs=[{"heading_deg": 0.0, "duration_h": 0.5}])
    text = tomli_w.dumps({"name": "b", "duration_h": 0.5, "output": {"figures": False}, "route": route,
                          "gravity": {"map_file": str(grid_file)}})
    with pytest.raises(SimulationStarted):
        main(["run", str(_scen(tmp_path, text)), "--out", str(tmp_path / "o"), "--quiet"])


def test_area_file_not_utf8(tmp_path, capsys):
    area = tmp_path / "area.toml"
    area.write_bytes(b'name = "caf\xe9"\n')
    path = _scen(tmp_path, BASE_TEXT + f'[gravity]\narea = "{area}"\n')
    bad(capsys, ["run", path, "--out", tmp_path / "o"], area, "UTF-8", out=tmp_path / "o")


@SKIP_ROOT
def test_unreadable_scenario(tmp_path, capsys):
    path = _scen(tmp_path, BASE_TEXT)
    path.chmod(0)
    try:
        bad(capsys, ["run", path, "--out", tmp_path / "o"], path, "permission", out=tmp_path / "o")
    finally:
        path.chmod(0o644)


@pytest.mark.parametrize("where", ["existing file", "below a file", "read-only folder"])
def test_run_out_not_usable(where, tmp_path, capsys):
    path = _scen(tmp_path, BASE_TEXT)
    (tmp_path / "file").write_text("x")
    out = {"existing file": tmp_path / "file", "below a file": tmp_path / "file" / "sub",
           "read-only folder": tmp_path / "ro"}[where]
    with read_only(tmp_path / "ro"):
        bad(capsys, ["run", path, "--out", out, "--quiet"], out, "'--out'")
    assert (tmp_path / "file").read_text() == "x" and not any((tmp_path / "ro").iterdir())


class read_only:
    """A folder that the current user cannot write: chmod 555, or for root the immutable attribute (chattr +i);
    the test is skipped where neither denies writing."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.mkdir(exist_ok=True)
        self.chattr = False

    def __enter__(self):
        if IS_ROOT:
            ok = shutil.which("chattr") and subprocess.run(["chattr", "+i", str(self.path)],
                                                           capture_output=True).returncode == 0
            if not ok:
                pytest.skip("runs as root without chattr +i: a read-only folder cannot be made")
            self.chattr = True
        else:
            self.path.chmod(0o555)
        return self.path

    def __exit__(self, *exc):
        if self.chattr:
            subprocess.run(["chattr", "-i", str(self.path)], check=True)
        else:
            self.path.chmod(0o755)


# --- sweep -----------------------------------------------------------------------------------------------------------

def _sweep(tmp_path: Path, body: str, base: Path | None = None) -> Path:
    base = base or _scen(tmp_path, BASE_TEXT, "base.toml")
    p = tmp_path / "sweep.toml"
    p.write_bytes((f'base = "{base}"\n' + body).encode() if isinstance(body, str) else body)
    return p


GRID = '[grid]\n"damping.natural_period_min" = [5.0, 10.0]\n'
SWEEP_CASES = {
    "unknown key": ("bogus = 1\nruns = 1\n" + GRID, [], ["'bogus'"]),
    "seed -1": ("seed = -1\n" + GRID, [], ["'seed'", "2**63"]),
    "seed 2**64": (f"seed = {2**63}\n" + GRID, [], ["'seed'"]),
    "seed a string": ('seed = "x"\n' + GRID, [], ["'seed'"]),
    "runs 0": ("runs = 0\n" + GRID, [], ["'runs'"]),
    "--runs 0": (GRID, ["--runs", "0"], ["'--runs'"]),
    "--workers 0": (GRID, ["--workers", "0"], ["'--workers'"]),
    "grid value of a wrong type": ('[grid]\n"damping.natural_period_min" = ["a", "b"]\n', [],
                                   ["'grid.damping.natural_period_min'"]),
    "grid unknown key": ('[grid]\n"damping.bogus" = [1.0]\n', [], ["'grid.damping.bogus'"]),
    "grid empty list": ('[grid]\n"damping.natural_period_min" = []\n', [], ["'grid.damping.natural_period_min'"]),
    "set NaN": ('[set]\nduration_h = nan\n' + GRID, [], ["'set.duration_h'"]),
    "set inf in the route": ('[set]\n"route.speed_m_s" = inf\n' + GRID, [], ["'set.route.speed_m_s'"]),
    "no grid": ("runs = 1\n", [], ["'grid'"]),
    "grid step with too many steps": ('[grid]\n"simulation.step_s" = [1.0, 1e-6]\n', [], ["'grid.simulation.step_s'"]),
    "grid damped period beyond Schuler": ('[set]\n"damping.enabled" = true\n[grid]\n'
                                          '"damping.natural_period_min" = [5.0, 100.0]\n', [],
                                          ["'grid.damping.natural_period_min'", "Schuler"]),
    "grid route off the map": ('[set]\n"gravity.area" = "abyssal_plain"\n[grid]\n'
                               '"route.start_lat_deg" = [30.0, 31.3]\n', [], ["'set.gravity.area'", "never extrapolated",
                                                                             "grid point route.start_lat_deg = 31.3"]),
    "grid fault fraction above one": ('[grid]\n"faults.map_blunder_fraction" = [0.05, 1.5]\n', [],
                                      ["'grid.faults.map_blunder_fraction'"]),
    "invalid TOML": ("runs = \n", [], ["not valid TOML"]),
    "non-UTF-8": (b'name = "caf\xe9"\n', [], ["UTF-8"]),
}


@pytest.mark.parametrize("case", sorted(SWEEP_CASES))
def test_sweep_bad_input(case, tmp_path, capsys):
    body, extra, words = SWEEP_CASES[case]
    path = _sweep(tmp_path, body)
    out = tmp_path / "out"
    bad(capsys, ["sweep", path, "--out", out, "--quiet"] + extra, *words, out=out)


def test_sweep_base_missing_and_not_utf8(tmp_path, capsys):
    path = _sweep(tmp_path, GRID, base=tmp_path / "nope.toml")
    bad(capsys, ["sweep", path, "--out", tmp_path / "o"], path, "'base'", out=tmp_path / "o")
    base = _scen(tmp_path, b'name = "\xff"\n', "latin.toml")
    path = _sweep(tmp_path, GRID, base=base)
    bad(capsys, ["sweep", path, "--out", tmp_path / "o"], base, "UTF-8", out=tmp_path / "o")


def test_sweep_file_missing_or_folder(tmp_path, capsys):
    bad(capsys, ["sweep", tmp_path / "nope.toml", "--out", tmp_path / "o"], tmp_path / "nope.toml")
    bad(capsys, ["sweep", tmp_path, "--out", tmp_path / "o"], str(tmp_path), "folder", out=tmp_path / "o")


@pytest.mark.parametrize("where", ["existing file", "read-only folder"])
def test_sweep_out_not_usable(where, tmp_path, capsys):
    path = _sweep(tmp_path, GRID)
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" if where == "existing file" else tmp_path / "ro"
    with read_only(tmp_path / "ro"):
        bad(capsys, ["sweep", path, "--out", out, "--quiet"], out, "'--out'")
    assert not any((tmp_path / "ro").iterdir())


# --- map make / info / show / sample ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grid_file(tmp_path_factory) -> Path:
    """A small valid map (5 x 6 nodes, mGal)."""
    p = tmp_path_factory.mktemp("grid") / "map.nc"
    lat = np.linspace(30.0, 30.4, 5)
    lon = np.linspace(135.0, 135.5, 6)
    xr.Dataset({"dg": (("lat", "lon"), np.arange(30.0).reshape(5, 6), {"units": "mGal"})},
               coords={"lat": ("lat", lat, {"units": "degrees_north"}),
                       "lon": ("lon", lon, {"units": "degrees_east"})}).to_netcdf(p)
    return p


def _area(tmp_path: Path, extra: str = "", raw: bytes | None = None) -> Path:
    text = (ROOT / "maps" / "abyssal_plain.toml").read_text()
    p = tmp_path / "area.toml"
    p.write_bytes(raw if raw is not None else (text + "\n" + extra).encode())
    return p


MAKE_CASES = {
    "--resolution-arcmin nan": ([], ["--resolution-arcmin", "nan"], ["'--resolution-arcmin'"]),
    "--resolution-arcmin inf": ([], ["--resolution-arcmin", "inf"], ["'--resolution-arcmin'"]),
    "--resolution-arcmin 0": ([], ["--resolution-arcmin", "0"], ["'--resolution-arcmin'"]),
    "--map-error-mgal nan": ([], ["--map-error-mgal", "nan"], ["'--map-error-mgal'"]),
    "--map-error-mgal -1": ([], ["--map-error-mgal", "-1"], ["'--map-error-mgal'"]),
    "--map-error-corr-km -inf": ([], ["--map-error-corr-km=-inf"], ["'--map-error-corr-km'"]),
    "--seed -1": ([], ["--seed", "-1"], ["'--seed'"]),
    "--seed 2**64": ([], ["--seed", str(2**64)], ["'--seed'"]),
    "[map] nan resolution": ("[map]\nresolution_arcmin = nan\n", [], ["'map.resolution_arcmin'"]),
    "[map] inf map error": ("[map]\nmap_error_mgal = inf\n", [], ["'map.map_error_mgal'"]),
    "[map] seed -1": ("[map]\nseed = -1\n", [], ["'map.seed'"]),
    "[map] unknown key": ("[map]\nbogus = 1\n", [], ["'map.bogus'"]),
    "[map] wrong type": ('[map]\nresolution_arcmin = "fine"\n', [], ["'map.resolution_arcmin'"]),
    "area unknown key": ("bogus = 1\n", [], ["bogus"]),
    "missing --out": ([], None, ["--out"]),
}


@pytest.mark.parametrize("case", sorted(MAKE_CASES))
def test_map_make_bad_input(case, tmp_path, capsys):
    extra_toml, args, words = MAKE_CASES[case]
    spec = _area(tmp_path, extra_toml if isinstance(extra_toml, str) else "")
    out = tmp_path / "o" / "map.nc"
    argv = ["map", "make", spec] + (["--resolution-arcmin", "2"] if not case.startswith("--resolution") else [])
    argv += (["--out", out] + args) if args is not None else []
    bad(capsys, argv, *words, out=tmp_path / "o")


@pytest.mark.parametrize("old, new, key", [("sigma_mgal = 4.0", "sigma_mgal = 1e300", "field.sigma_mgal"),
                                           ("correlation_length_km = 30.0", "correlation_length_km = 1e300",
                                            "field.correlation_length_km")])
def test_area_absurd_field_values(old, new, key, tmp_path, capsys):
    text = (ROOT / "maps" / "abyssal_plain.toml").read_text()
    assert old in text
    spec = _area(tmp_path, raw=text.replace(old, new).encode())
    bad(capsys, ["map", "make", spec, "--resolution-arcmin", "2", "--out", tmp_path / "o" / "m.nc"], spec, key,
        out=tmp_path / "o")
    path = _scen(tmp_path, BASE_TEXT + f'[gravity]\narea = "{spec}"\n')
    bad(capsys, ["run", path, "--out", tmp_path / "o"], spec, key, out=tmp_path / "o")


def test_map_make_spec_files(tmp_path, capsys):
    out = tmp_path / "o" / "map.nc"
    bad(capsys, ["map", "make", "atlantis", "--resolution-arcmin", "2", "--out", out], "atlantis", out=tmp_path / "o")
    spec = _area(tmp_path, raw=b'name = "caf\xe9"\n')
    bad(capsys, ["map", "make", spec, "--resolution-arcmin", "2", "--out", out], spec, "UTF-8", out=tmp_path / "o")
    spec = _area(tmp_path, raw=b'name = \n')
    bad(capsys, ["map", "make", spec, "--resolution-arcmin", "2", "--out", out], spec, "TOML", out=tmp_path / "o")


@pytest.mark.parametrize("where", ["--out a folder", "--out below a file", "--out read-only", "--truth-out a folder",
                                   "--truth-out same as --out"])
def test_map_make_outputs_checked_first_and_no_truth_left(where, tmp_path, capsys):
    spec = _area(tmp_path)
    (tmp_path / "file").write_text("x")
    truth = tmp_path / "t" / "truth.nc"
    out = {"--out a folder": tmp_path, "--out below a file": tmp_path / "file" / "m.nc",
           "--out read-only": tmp_path / "ro" / "m.nc", "--truth-out a folder": tmp_path / "m.nc",
           "--truth-out same as --out": truth}[where]
    if where == "--truth-out a folder":
        truth = tmp_path / "t"
        truth.mkdir()
    with read_only(tmp_path / "ro"):
        key = "'--truth-out'" if where.startswith("--truth-out") else "'--out'"
        bad(capsys, ["map", "make", spec, "--resolution-arcmin", "2", "--truth-out", truth, "--out", out], key)
    assert not (tmp_path / "t" / "truth.nc").exists() and not (tmp_path / "m.nc").exists()


MAP_FILES = {
    "text grid .xyz": ("g.xyz", b"135.0 30.0 1.5\n135.1 30.0 2.5\n", "NetCDF"),
    "ICGEM .gdf": ("g.gdf", b"product_type gravity_field\nend_of_head ====\n135 30 1.0\n", "ICGEM .gdf"),  # harmonica
    "garbage .grd": ("g.grd", b"\x00\x01\x02 not a grid", "NetCDF"),
    "empty .nc": ("g.nc", b"", "NetCDF"),
    "non-UTF-8 bytes .nc": ("h.nc", b"\xff\xfe\xe9\xe9", "NetCDF"),
}


@pytest.mark.parametrize("command", ["info", "show", "sample"])
@pytest.mark.parametrize("case", sorted(MAP_FILES))
def test_map_reading_bad_files(case, command, tmp_path, capsys):
    name, data, word = MAP_FILES[case]
    f = tmp_path / name
    f.write_bytes(data)
    (tmp_path / "p.csv").write_text("lat,lon\n30.1,135.1\n")
    extra = {"info": [], "show": ["--out", tmp_path / "o" / "m.png"], "sample": ["--points", tmp_path / "p.csv"]}
    bad(capsys, ["map", command, f] + extra[command], f, word, out=tmp_path / "o")


def test_map_file_missing_or_folder(tmp_path, capsys):
    bad(capsys, ["map", "info", tmp_path / "nope.nc"], tmp_path / "nope.nc", "not found")
    bad(capsys, ["map", "info", tmp_path], str(tmp_path), "folder")


@SKIP_ROOT
def test_unreadable_grid(grid_file, tmp_path, capsys):
    f = tmp_path / "locked.nc"
    shutil.copy(grid_file, f)
    f.chmod(0)
    try:
        bad(capsys, ["map", "info", f], f, "permission")
    finally:
        f.chmod(0o644)


def test_map_variable_and_units(grid_file, tmp_path, capsys):
    bad(capsys, ["map", "info", grid_file, "--variable", "nope"], grid_file, "nope")
    p = tmp_path / "nounits.nc"
    xr.Dataset({"z": (("lat", "lon"), np.zeros((3, 3)))},
               coords={"lat": [0.0, 1.0, 2.0], "lon": [0.0, 1.0, 2.0]}).to_netcdf(p)
    bad(capsys, ["map", "info", p], p, "units")
    bad(capsys, ["map", "info", p, "--grid-units", "furlongs"], p, "furlongs")


SHOW_CASES = {
    "--out a folder": (lambda t, g: ["--out", t], "'--out'"),
    "--out below a file": (lambda t, g: ["--out", t / "file" / "m.png"], "'--out'"),
    "--track missing": (lambda t, g: ["--track", t / "nope.nc", "--out", t / "o" / "m.png"], "nope.nc"),
    "--track not NetCDF": (lambda t, g: ["--track", t / "file", "--out", t / "o" / "m.png"], "file"),
    "--track without a track": (lambda t, g: ["--track", g, "--out", t / "o" / "m.png"], "lat_true"),
    "--track a folder": (lambda t, g: ["--track", t, "--out", t / "o" / "m.png"], "folder"),
    "missing --out": (lambda t, g: [], "--out"),
}


@pytest.mark.parametrize("case", sorted(SHOW_CASES))
def test_map_show_bad_input(case, grid_file, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    args, word = SHOW_CASES[case]
    bad(capsys, ["map", "show", grid_file] + args(tmp_path, grid_file), word, out=tmp_path / "o")


SAMPLE_CASES = {
    "missing": (None, "not found"),
    "non-UTF-8": (b"lat,lon\n30.1,135.\xe9\n", "UTF-8"),
    "no lat column": (b"latitude_x,lon\n30.1,135.1\n", "'lat'"),
    "not numeric": (b"lat,lon\n30.1,east\n", "line 2"),
    "NaN point": (b"lat,lon\nnan,135.1\n", "non-finite"),
    "empty": (b"", "empty"),
}


@pytest.mark.parametrize("case", sorted(SAMPLE_CASES))
def test_map_sample_bad_points(case, grid_file, tmp_path, capsys):
    data, word = SAMPLE_CASES[case]
    pts = tmp_path / "pts.csv"
    if data is not None:
        pts.write_bytes(data)
    bad(capsys, ["map", "sample", grid_file, "--points", pts], pts, word)


@pytest.mark.parametrize("extra, word", [
    (["--hours", "nan"], "'--hours'"), (["--hours", "-3"], "'--hours'"), (["--limit-gb", "inf"], "'--limit-gb'"),
    (["--limit-gb", "0"], "'--limit-gb'"), (["--scenario", "nowhere.toml"], "nowhere.toml"),
    (["--set", "duration_h=nan"], "'duration_h'"), (["--set", "faults.map_blunder_fraction=2"], "fraction"),
])
def test_bench_memory_bad_input(extra, word, capsys, monkeypatch):
    """`bench --memory` checks its options and the scenario before it starts the subprocess."""
    from rapins_grav.studies import bench_memory as benchmark

    monkeypatch.setattr(benchmark, "measure_memory", lambda *a, **k: (_ for _ in ()).throw(SimulationStarted()))
    bad(capsys, ["bench", "--memory"] + extra, word)


@pytest.mark.parametrize("argv, word", [
    ([], "required"), (["fly"], "fly"), (["map"], "sub-command"), (["map", "sample", "x.nc"], "--points"),
    (["map", "sample", "x.nc", "--points", "p.csv", "--outside", "ignore"], "ignore"),
    (["bench", "--bogus"], "--bogus"), (["bench", "extra"], "extra"), (["sweep"], "sweep"),
])
def test_usage_errors_are_one_line(argv, word, capsys):
    bad(capsys, argv, word, "--help")


# --- in a fresh process: no traceback, ever ---------------------------------------------------------------------------

def _cli(args, env=None, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rapins_grav"] + [str(a) for a in args], capture_output=True,
                          text=True, env=env, cwd=cwd or ROOT, timeout=240)


def test_subprocess_text_grid_one_line(tmp_path):
    """xarray's several-line "no IO backend" text, through the real entry point."""
    xyz = tmp_path / "g.xyz"
    xyz.write_text("135 30 1\n")
    p = _cli(["map", "info", xyz])
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(lines) == 1 and str(xyz) in lines[0], p.stderr


def _immutable(paths, on: bool) -> bool:
    if not shutil.which("chattr"):
        return False
    return subprocess.run(["chattr", "-R", "+i" if on else "-i"] + [str(p) for p in paths],
                          capture_output=True).returncode == 0


def test_read_only_package_and_home_numba_falls_back(tmp_path):
    """A read-only copy of the package and a read-only home: numba's cache goes to the temporary folder and a
    non-UTF-8 scenario is one line (before: RuntimeError 'no locator available' at import, then a traceback)."""
    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT / "rapins_grav", pkg / "rapins_grav", ignore=shutil.ignore_patterns("__pycache__"))
    home, tmp = tmp_path / "home", tmp_path / "tmp"
    home.mkdir()
    tmp.mkdir()
    scen = _scen(tmp_path, b'name = "caf\xe9"\n')
    if IS_ROOT:
        if not _immutable([pkg, home], True):
            pytest.skip("runs as root without chattr +i: a read-only package cannot be made")
    else:
        for d in [home] + [p for p in pkg.rglob("*") if p.is_dir()] + [pkg]:
            d.chmod(0o555)
    try:
        env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "NUMBA_DISABLE_JIT")}
        env.update(HOME=str(home), TMPDIR=str(tmp), PYTHONPATH=str(pkg))
        p = _cli(["run", scen, "--out", tmp / "o"], env=env, cwd=tmp)
    finally:
        if IS_ROOT:
            _immutable([pkg, home], False)
        else:
            for d in [home, pkg] + [p for p in pkg.rglob("*") if p.is_dir()]:
                d.chmod(0o755)
    assert "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and str(scen) in lines[0] and "UTF-8" in lines[0], p.stderr
    assert not (pkg / "rapins_grav" / "ins" / "__pycache__").exists()
    assert any(tmp.glob("rapins-grav-numba-cache-*")), "numba's cache folder was not placed in TMPDIR"


# --- a non-finite estimate is a failed run; strict JSON; --version; help ------------------------------------------------

def _diverging(monkeypatch, from_s: float = 600.0):
    """The navigator's error becomes NaN after `from_s` (a stand-in for a diverged estimate)."""
    original = run_mod.navigation_errors

    def navigation_errors(traj, nav):
        err = dict(original(traj, nav))
        err["err_north"] = np.where(traj.time_s >= from_s, np.nan, err["err_north"])
        return err
    monkeypatch.setattr(run_mod, "navigation_errors", navigation_errors)


def test_non_finite_estimate_is_a_failed_run(real_run, tmp_path, capsys, monkeypatch):
    _diverging(monkeypatch)
    path = _scen(tmp_path, BASE_TEXT.replace("duration_h = 1.0", "duration_h = 0.3", 1))
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "not finite from t = 600 s" in err[0], err
    assert not (tmp_path / "o").exists()


def test_non_finite_estimate_is_a_failed_sweep_record_and_records_are_strict_json(real_run, tmp_path, capsys,
                                                                                   monkeypatch):
    _diverging(monkeypatch)
    path = _sweep(tmp_path, 'runs = 1\n[set]\nduration_h = 0.3\n"route.legs" = [{ heading_deg = 0.0, duration_h = '
                            '0.3 }]\n' + GRID)
    main(["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "1", "--quiet"])
    capsys.readouterr()
    recs = sorted((tmp_path / "o" / "runs").glob("*.json"))
    assert len(recs) == 2
    for r in recs:
        rec = json.loads(r.read_text(), parse_constant=_reject)
        assert rec["status"] == "failed" and "not finite from t = 600 s" in rec["error"], rec
    with xr.open_dataset(tmp_path / "o" / "sweep.nc") as ds:
        assert (ds["status"].values == "failed").all()


def _reject(name):
    raise AssertionError(f"non-standard JSON constant {name}")


def test_numerical_overflow_is_one_line(tmp_path, capsys, monkeypatch):
    """The last net for a finite but absurd value that overflows deep in the numerics: one line, exit 1."""
    from rapins_grav.mission import outputs

    def overflow(*args, **kwargs):
        raise OverflowError(34, "Numerical result out of range")
    monkeypatch.setattr(outputs, "run_to_folder", overflow)
    rc = main(["run", str(_scen(tmp_path, BASE_TEXT)), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "OverflowError" in err[0] and "far out of range" in err[0], err


def test_statistics_that_overflow_are_a_failed_run():
    """Finite errors near the floating-point limit: the RMS and the drift rate overflow; RunFailed, not inf/null."""
    from rapins_grav.errors import RunFailed
    from rapins_grav.mission import evaluate

    big, zero, t = np.full(3, 1e300), np.zeros(3), np.array([0.0, 1.0, 2.0])
    with pytest.raises(RunFailed, match="RMS of the horizontal position error overflows"):
        evaluate.position_stats(big, zero)
    with pytest.raises(RunFailed, match="drift rate overflows"):
        evaluate.drift_rate_nmi_per_h(t * 1e200, big, zero)
    assert evaluate.position_stats(np.full(3, 3.0), np.full(3, 4.0)) == {"rms": 5.0, "max": 5.0, "final": 5.0}


def test_records_refuse_non_finite_figures():
    from rapins_grav.errors import RunFailed
    from rapins_grav.studies.sweep.records import summary_figures

    with pytest.raises(RunFailed, match="batch position error"):
        summary_figures({"batch": {"position_error_m": {"rms": float("nan"), "max": 1.0, "final": 1.0}}})


def test_write_json_is_strict(tmp_path):
    from rapins_grav.mission.outputs import write_json

    p = tmp_path / "s.json"
    write_json({"a": float("nan"), "b": [1.0, float("inf"), np.float32("nan")], "c": {"d": np.float64(-np.inf)},
                "e": np.arange(2.0), "f": np.bool_(True), "g": 2.5}, p)
    d = json.loads(p.read_text(), parse_constant=_reject)
    assert d == {"a": None, "b": [1.0, None, None], "c": {"d": None}, "e": [0.0, 1.0], "f": True, "g": 2.5}


def test_summary_json_is_strict(real_run, tmp_path, capsys):
    path = _scen(tmp_path, BASE_TEXT.replace("duration_h = 1.0", "duration_h = 0.2", 1))
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    text = (tmp_path / "o" / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    json.loads(text, parse_constant=_reject)


def test_version(capsys):
    from rapins_grav import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"rapins-grav {__version__}"


def test_every_option_has_help():
    import argparse

    missing = []

    def walk(parser, name):
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for sub, sp in a.choices.items():
                    walk(sp, f"{name} {sub}")
            elif not a.help:
                missing.append(f"{name} {'/'.join(a.option_strings) or a.dest}")
    walk(build_parser(), "rapins-grav")
    assert not missing, missing
