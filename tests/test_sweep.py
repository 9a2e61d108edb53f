"""Monte Carlo sweeps (rapins_grav.studies.sweep): seeds, reproducibility across engines and worker counts,
resume after an interruption, failed runs, the sweep.nc / sweep.csv content, bad input, Dask.

The sweeps here are 1 h of the seed paper's damped RAPINS (scenarios/paper_damped.toml, no gravity): ~0.01 s a run.
"""

from __future__ import annotations

import csv
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rapins_grav.cli import main as cli
from rapins_grav.mission.config import load_scenario
from rapins_grav.errors import InputError

from rapins_grav.studies import sweep as sw
from rapins_grav.mission.run import run_scenario

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "paper_damped.toml"
PERIODS = [5.0, 10.0]


def write_sweep(tmp_path: Path, name="tiny", grid=None, extra="", runs=3, seed=777, base=BASE) -> Path:
    grid = grid if grid is not None else '"damping.natural_period_min" = [5.0, 10.0]'
    text = (f'name = "{name}"\nbase = "{base}"\nruns = {runs}\nseed = {seed}\n{extra}\n'
            f'[grid]\n{grid}\n\n[set]\nduration_h = 1.0\n"route.legs" = [{{ heading_deg = 0.0, duration_h = 1.0 }}]\n')
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def test_toml_value_round_trips():
    for v in [1, -2.5, 1e-9, True, "abyssal_plain", 'a "quoted" name', [1, 2.0], [{"heading_deg": 0.0, "x": [1, 2]}],
              {"a": {"b": "c"}}]:
        assert tomllib.loads(f"v = {sw.toml_value(v)}")["v"] == v


def test_seed_rule_is_spawn_tree_and_independent_of_counts():
    root = 20240505
    for p, r in [(0, 0), (3, 7), (14, 19)]:
        child = np.random.SeedSequence(root).spawn(p + 2)[p].spawn(r + 5)[r]
        want = int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))
        assert sw.run_seed(root, p, r) == want
    seeds = {sw.run_seed(root, p, r) for p in range(15) for r in range(20)}
    assert len(seeds) == 300  # all distinct
    assert sw.run_seed(root, 0, 4, common=True) == sw.run_seed(root, 9, 4, common=True)
    assert sw.run_seed(root, 0, 4, common=True) != sw.run_seed(root, 0, 5, common=True)


def test_sweep_numbers_match_direct_runs_and_do_not_depend_on_workers(tmp_path):
    spec = sw.load_sweep(write_sweep(tmp_path))
    a = sw.run_sweep(spec, tmp_path / "w1", workers=1, progress=False)
    b = sw.run_sweep(spec, tmp_path / "w2", workers=2, progress=False)
    assert a.n_ran == b.n_ran == 6 and a.n_failed == b.n_failed == 0
    da, db = xr.open_dataset(tmp_path / "w1" / "sweep.nc"), xr.open_dataset(tmp_path / "w2" / "sweep.nc")
    for var in ("rms_m", "max_m", "final_m", "cep50_m", "seed"):
        np.testing.assert_array_equal(da[var].values, db[var].values)  # bit-identical: same seeds, same code
    # each cell is the run of its own (point, seed) with the grid value applied
    for i, period in enumerate(PERIODS):
        for r in (0, 2):
            seed = sw.run_seed(777, i, r)
            assert int(da["seed"].isel(run=r).sel({"damping.natural_period_min": period})) == seed
            cfg = load_scenario(BASE, ["duration_h=1.0", 'route.legs=[{heading_deg = 0.0, duration_h = 1.0}]',
                                       f"damping.natural_period_min={period}"])
            direct = run_scenario(cfg, seed=seed).summary["ins"]["position_error_m"]
            cell = da.sel({"damping.natural_period_min": period, "estimator": "ins"}).isel(run=r)
            assert float(cell["rms_m"]) == pytest.approx(direct["rms"], rel=1e-12)
            assert float(cell["final_m"]) == pytest.approx(direct["final"], rel=1e-12)
    ins = da.sel(estimator="ins")
    # physics: 1 h of the damped paper INS drifts a few hundred metres (0.05 deg/h gyros, 0.1 m/s current);
    # max >= rms >= 0, final <= max, and CEP50 (median) <= max
    assert np.all((ins["rms_m"] > 20) & (ins["rms_m"] < 5000))
    assert np.all(ins["max_m"] >= ins["rms_m"]) and np.all(ins["final_m"] <= ins["max_m"] + 1e-9)
    assert np.all(ins["cep50_m"] <= ins["max_m"])
    assert np.all(np.isnan(ins["pcrb_rms_m"]))  # no PCRB for the free INS


def test_each_grid_point_is_parsed_once_for_all_its_runs(tmp_path, monkeypatch):
    """validate_sweep parses and checks a point's scenario once; its runs receive that Scenario (no re-parse)."""
    from rapins_grav.mission import check, scenario

    parsed = []

    def counting(cfg):
        if not isinstance(cfg, scenario.Scenario):
            parsed.append(cfg["damping"]["natural_period_min"])
        return real_parse(cfg)

    real_parse = scenario.parse_scenario
    monkeypatch.setattr(scenario, "parse_scenario", counting)    # a late import gets it
    monkeypatch.setattr(check, "parse_scenario", counting)       # check_scenario's binding
    got = []
    real_run = sw.run_one
    monkeypatch.setattr(sw.execution, "run_one", lambda task: (got.append(task["scenario"]), real_run(task))[1])
    oc = sw.run_sweep(sw.load_sweep(write_sweep(tmp_path, runs=3)), tmp_path / "out", workers=1, progress=False)
    assert oc.n_ran == 6 and oc.n_failed == 0
    assert parsed == PERIODS                                      # one parse per grid point, none per run
    assert all(isinstance(sc, scenario.Scenario) for sc in got)
    assert [sc.damping.natural_period_min for sc in got] == [5.0] * 3 + [10.0] * 3
    assert got[0] is got[2] and got[3] is got[5]                  # the point's one Scenario, shared by its runs


def test_a_scenario_with_gravity_and_fusion_pickles_to_the_same_values():
    """What a worker process or a Dask worker receives (the task's Scenario) is the parsed scenario, bit for bit."""
    import dataclasses
    import pickle

    from rapins_grav.mission.scenario import parse_scenario

    def same(a, b):
        if dataclasses.is_dataclass(a):
            return type(a) is type(b) and all(same(getattr(a, f.name), getattr(b, f.name))
                                              for f in dataclasses.fields(a))
        if isinstance(a, np.ndarray):
            return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, (list, tuple)):
            return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return a == b or (a != a and b != b)

    sc = parse_scenario(load_scenario(ROOT / "scenarios" / "survey_lawnmower.toml"))
    assert sc.gravity is not None and sc.fusion is not None
    data = pickle.dumps(sc)
    assert len(data) < 100_000                                    # a few kB per task
    back = pickle.loads(data)
    assert same(sc, back)
    moved = dataclasses.replace(sc, route=dataclasses.replace(sc.route, plan=dataclasses.replace(
        sc.route.plan, lat0=sc.route.plan.lat0 + 1e-9)))
    assert not same(sc, moved)                                    # the comparison sees a changed number


def test_common_seeds_apply_the_swept_key(tmp_path):
    spec = sw.load_sweep(write_sweep(tmp_path, extra="common_seeds = true", runs=2))
    sw.run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    ds = xr.open_dataset(tmp_path / "out" / "sweep.nc")
    s = ds["seed"].values
    assert np.all(s[0] == s[1])  # the same seed at both periods
    rms = ds["rms_m"].sel(estimator="ins").values
    # same errors, other damping period: a different (here: longer-period, less damped) response
    assert np.all(np.abs(rms[0] - rms[1]) > 1e-3 * rms[0])


def test_resume_after_interruption_redoes_nothing(tmp_path, monkeypatch, capsys):
    path = write_sweep(tmp_path)
    out = tmp_path / "out"
    real = sw.run_one
    calls = []

    def interrupted(task):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append((task["point"], task["run"]))
        return real(task)

    monkeypatch.setattr(sw.execution, "run_one", interrupted)
    argv = ["sweep", str(path), "--workers", "1", "--out", str(out), "--quiet"]
    assert cli.main(argv) == 130  # Ctrl-C after two runs
    first = {p.name: p.read_bytes() for p in (out / "runs").glob("*.json")}
    assert sorted(first) == ["p0000_r0000.json", "p0000_r0001.json"]
    assert not (out / "sweep.nc").exists()
    assert not list(out.rglob("*.part"))  # nothing half-written

    calls.clear()
    monkeypatch.setattr(sw.execution, "run_one", lambda task: (calls.append((task["point"], task["run"])), real(task))[1])
    assert cli.main(argv) == 0
    assert calls == [(0, 2), (1, 0), (1, 1), (1, 2)]  # only the rest ran
    for name, data in first.items():
        assert (out / "runs" / name).read_bytes() == data  # finished records untouched
    assert "2 already done, 4 run now" in capsys.readouterr().out

    calls.clear()  # more runs later: only the new run index runs
    assert cli.main(argv + ["--runs", "4"]) == 0
    assert calls == [(0, 3), (1, 3)]
    assert xr.open_dataset(out / "sweep.nc").sizes["run"] == 4


def test_failed_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    spec = sw.load_sweep(write_sweep(tmp_path))
    out = tmp_path / "out"
    oc = sw.run_sweep(spec, out, workers=2, progress=False, _fail={(1, 1): "boom in run 1"})
    assert oc.n_ran == 6 and oc.n_failed == 1
    rec = json.loads(sw.records.record_path(out, 1, 1).read_text())
    assert rec["status"] == "failed" and rec["error"] == "RuntimeError: boom in run 1"
    ds = xr.open_dataset(out / "sweep.nc")
    assert ds["status"].values.tolist() == [["ok", "ok", "ok"], ["ok", "failed", "ok"]]
    assert str(ds["error"].values[1, 1]) == "RuntimeError: boom in run 1"
    rms = ds["rms_m"].sel(estimator="ins").values
    assert np.isnan(rms[1, 1]) and np.isfinite(np.delete(rms.ravel(), 4)).all()
    # a plain rerun keeps the failure; --retry-failed redoes only that run
    assert sw.run_sweep(spec, out, workers=1, progress=False).n_ran == 0
    oc = sw.run_sweep(spec, out, workers=1, progress=False, retry_failed=True)
    assert oc.n_ran == 1 and oc.n_failed == 0


def test_nc_and_csv_content(tmp_path):
    spec = sw.load_sweep(write_sweep(tmp_path, runs=2))
    out = tmp_path / "out"
    sw.run_sweep(spec, out, workers=1, progress=False)
    ds = xr.open_dataset(out / "sweep.nc")
    assert ds["rms_m"].dims == ("damping.natural_period_min", "run", "estimator")
    assert ds["damping.natural_period_min"].values.tolist() == PERIODS
    assert ds["damping.natural_period_min"].attrs["units"] == "min"
    assert ds["rms_m"].attrs["units"] == "m" and ds["run_time_s"].attrs["units"] == "s"
    assert ds["estimator"].values.tolist() == ["ins"]
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    for row in rows:
        cell = ds.sel({"damping.natural_period_min": float(row["damping.natural_period_min"]),
                       "run": int(row["run"]), "estimator": "ins"})
        assert row["status"] == "ok" and int(row["seed"]) == int(cell["seed"])
        assert float(row["ins.rms_m"]) == pytest.approx(float(cell["rms_m"]), rel=1e-12)
        assert float(row["ins.cep50_m"]) == pytest.approx(float(cell["cep50_m"]), rel=1e-12)
    man = json.loads((out / "sweep.json").read_text())
    assert man["definition"]["keys"] == ["damping.natural_period_min"] and man["runs"] == 2
    # a different sweep into the same folder is refused (its records would not match)
    other = sw.load_sweep(write_sweep(tmp_path, name="tiny", seed=778))
    with pytest.raises(InputError, match="different sweep.*seed"):
        sw.run_sweep(other, out, workers=1, progress=False)


def test_summary_blocks_with_position_error_are_estimators():
    summary = {"scenario": "x", "ins": {"position_error_m": {"rms": 3.0, "max": 5.0, "final": 4.0}},
               "batch": {"position_error_m": {"rms": 1.0, "max": 2.0, "final": 1.5}, "pcrb_m_rms": 0.8,
                         "nees_mean": 2.1, "ambiguity": {"ambiguous": True, "figure_of_merit": 0.5}},
               "pmf": {"position_error_m": {"rms": 1.2, "max": 2.2, "final": 1.1}, "pcrb_m_rms": 0.8,
                       "nees_mean": 1.9, "ambiguity": None},
               "fusion": {"timing": 1.0}, "gravity": {"map_minus_true_rms_mgal": 2.5}}
    est, extra = sw.summary_figures(summary)
    assert sorted(est) == ["batch", "ins", "pmf"]
    assert est["batch"]["ambiguous"] == 1.0 and np.isnan(est["pmf"]["ambiguous"])
    assert est["pmf"]["rms_m"] == 1.2 and est["batch"]["pcrb_rms_m"] == 0.8
    assert extra["map_minus_true_rms_mgal"] == 2.5


@pytest.mark.parametrize("grid, extra, match", [
    ('"damping.bogus_period_min" = [5.0]', "", r"key 'grid.damping.bogus_period_min': unknown key"),
    ('"route.bogus_km" = [1.0]', "", r"key 'grid.route.bogus_km'"),
    ('"damping.natural_period_min" = []', "", r"key 'grid.damping.natural_period_min': expected a non-empty list"),
    ('"damping.natural_period_min" = 5.0', "", r"expected a list of values"),
    ("", "", r"key 'grid': expected a non-empty \[grid\]"),
    ('"damping.natural_period_min" = [5.0, -1.0]', "", r"grid.damping.natural_period_min.*expected a value > 0"),
    ('"damping.natural_period_min" = [5.0]', "runs = 0", None),
])
def test_bad_input_is_one_sentence_exit_2(tmp_path, capsys, grid, extra, match):
    path = write_sweep(tmp_path, grid=grid)
    if extra:
        path.write_text(path.read_text().replace("runs = 3\n", extra + "\n"))
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and str(path) in err
    if match:
        import re
        assert re.search(match, err), err
    assert not (tmp_path / "out" / "sweep.nc").exists()


def test_unreachable_scheduler_is_input_error(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(sw.execution, "DASK_CONNECT_TIMEOUT_S", 2.0)
    path = write_sweep(tmp_path)
    code = cli.main(["sweep", str(path), "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_resolution_sweep_file_is_valid():
    spec = sw.load_sweep(ROOT / "scenarios" / "resolution_sweep.toml")
    assert spec.keys == ("gravity.map_resolution_arcmin", "gravity.area") and spec.runs >= 20
    assert spec.shape == (5, 3) and spec.values[0] == (0.25, 0.5, 1.0, 2.0, 5.0) and spec.common_seeds
    cfgs = [sc.table for sc in sw.validate_sweep(spec)]
    assert len(cfgs) == 15 and all(c["duration_h"] == 8.0 for c in cfgs)
    assert [c["gravity"]["area"] for c in cfgs[:3]] == ["abyssal_plain", "seamount_chain", "philippine_sea_rough"]


def test_resolution_figure_and_map_error_grows_with_cell_size(tmp_path):
    # gravity without fusion (gravity_demo, 1 h): the map - truth error at the track grows with the cell size
    grid = '"gravity.map_resolution_arcmin" = [0.5, 5.0]\n"gravity.area" = ["seamount_chain"]'
    path = write_sweep(tmp_path, grid=grid, runs=2, base=ROOT / "scenarios" / "gravity_demo.toml")
    path.write_text(path.read_text().replace('"route.legs" = [{ heading_deg = 0.0, duration_h = 1.0 }]\n', ""))
    oc = sw.run_sweep(sw.load_sweep(path), tmp_path / "out", workers=1, progress=False)
    assert oc.n_failed == 0
    png = tmp_path / "out" / "resolution_effect.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ds = xr.open_dataset(tmp_path / "out" / "sweep.nc")
    m = ds["map_minus_true_rms_mgal"].sel({"gravity.area": "seamount_chain"})
    fine, coarse = m.sel({"gravity.map_resolution_arcmin": 0.5}), m.sel({"gravity.map_resolution_arcmin": 5.0})
    # 5' cells (9 km) smooth away the seamounts' 3-7 mGal/km gradients: far above the 0.5' map's error
    assert float(coarse.min()) > 1.5 * float(fine.max())


def _dask_cluster():
    distributed = pytest.importorskip("distributed")
    return distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                    dashboard_address=None)


def test_dask_gives_the_same_numbers_as_local(tmp_path):
    cluster = _dask_cluster()
    try:
        path = write_sweep(tmp_path, runs=2)
        assert cli.main(["sweep", str(path), "--scheduler", cluster.scheduler_address, "--out",
                         str(tmp_path / "dask"), "--quiet"]) == 0
    finally:
        cluster.close()
    sw.run_sweep(sw.load_sweep(path), tmp_path / "local", workers=1, progress=False)
    dd, dl = xr.open_dataset(tmp_path / "dask" / "sweep.nc"), xr.open_dataset(tmp_path / "local" / "sweep.nc")
    for var in ("rms_m", "max_m", "final_m", "cep50_m", "seed"):
        np.testing.assert_array_equal(dd[var].values, dl[var].values)
    assert (dd["status"].values == "ok").all()
    workers = {json.loads(p.read_text())["worker"] for p in (tmp_path / "dask" / "runs").glob("*.json")}
    assert len(workers) >= 1 and all(":" in w for w in workers)


def test_tiny_sweep_writes_a_figure_and_its_progress_advances_with_runs(tmp_path, capsys):
    """Issue 16: a sweep without the map resolution wrote no figure though the README says every sweep does, and
    its plain progress lines did not follow the finished runs. Now: sweep_summary.png, and line k of n says
    100 k / n % and "k/n runs"."""
    import re

    spec = sw.load_sweep(ROOT / "scenarios" / "sweeps" / "tiny_damping.toml")
    capsys.readouterr()
    oc = sw.run_sweep(spec, tmp_path / "out", workers=2, progress=True)
    err = capsys.readouterr().err
    png = tmp_path / "out" / "sweep_summary.png"
    assert png in oc.files and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = [m.groups() for m in re.finditer(r"\[\s*([0-9.]+)%\] run p\d+ r\d+ ok \((\d+)/(\d+) runs", err)]
    assert len(lines) == 6
    for pct, k, n in lines:
        assert float(pct) == pytest.approx(100.0 * int(k) / int(n), abs=0.06)
    assert [int(k) for _, k, _ in lines] == list(range(1, 7))


def test_sweep_bench_projection_arithmetic():
    """`python -m rapins_grav.studies.sweep.bench`: the table's before/now columns and the projection
    wall = start-up + n * CPU per mission / workers, missions per minute = 60 * workers / CPU per mission."""
    from types import SimpleNamespace

    from rapins_grav.studies.sweep.bench import MissionCost, report, sample_points

    assert sample_points(15, 5) == [0, 4, 8, 12, 1] and sample_points(2, 5) == [0, 1]
    costs = [MissionCost(0, 0, "a", 6.0, {"batch": 1.0, "pmf": 0.5}, {"pmf": 1.5}),
             MissionCost(3, 1, "b", 4.0, {"batch": 1.0, "pmf": 0.5}, {"pmf": 0.5})]
    assert costs[0].mission_before_s == 7.0 and costs[1].mission_before_s == 4.0
    text = report({"spec": SimpleNamespace(name="s"), "costs": costs, "startup_s": 6.0, "workers": 2,
                   "n_total": 300})
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:4]] for line in text.splitlines()
            if line.startswith("| ")}
    assert rows["pmf (FFT length 67, a prime before)"] == ["1.00", "0.50"]
    assert rows["**mission**"] == ["**5.50**", "**5.00**"]
    assert rows["missions per minute"] == [f"{120 / 5.5:.1f}", "24.0"]
    assert rows["300 missions (the sweep), min"] == [f"{(6 + 300 * 5.5 / 2) / 60:.1f}", f"{(6 + 750) / 60:.1f}"]
    assert rows["1000 missions, min"][1] == f"{(6 + 2500) / 60:.1f}"


def test_sweep_bench_times_missions(tmp_path):
    """The benchmark runs the sweep's missions as a worker does (here the tiny sweep, no fusion: no estimator)."""
    from rapins_grav.studies.sweep.bench import bench, report

    res = bench(write_sweep(tmp_path, runs=2), missions=2, workers=1)
    assert [(c.point, c.run) for c in res["costs"]] == [(0, 0), (1, 1)]
    assert all(c.mission_s > 0 and c.estimator_s == {} for c in res["costs"])
    assert "missions per minute" in report(res)
