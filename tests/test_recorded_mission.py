"""The recorded-track mission (issue 20): `[route] kind = "recorded"`, `rapins-grav export-mgd77`, the shipped
example with its gap, and bad track files through the CLI (exit 2, one line naming the file and line, nothing
written).

The round trip: a simulated 2 h survey with turns, exported to MGD77T (1 s records) and run back as a recorded
track, gives the same truth gravity along the track within half the printed resolution (0.0005 mGal, well
inside the issue's 0.01 mGal) and the same batch-smoother RMS within 5 %. One seed runs in the suite; five are a slow test."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rapins_grav.cli.main import main
from rapins_grav.gravity.mgd77t import FIELDS, read_mgd77t, write_mgd77t
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.recorded_route import track_of_run
from rapins_grav.mission.run import run_scenario

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"
EXAMPLE = ROOT / "scenarios" / "recorded_cruise.toml"
SHORT = ["duration_h=2", "simulation.output_interval_s=1", 'fusion.solvers=["batch"]', "route.line_length_km=8",
         "output.figures=false"]


def _recorded(path) -> str:
    return f'route={{kind="recorded", file="{path}", speed_m_s=5.0, depth_m=100.0}}'


def _round_trip(tmp_path, seed):
    sim = run_scenario(load_scenario(SURVEY, SHORT), seed=seed)
    p = write_mgd77t(tmp_path / f"survey_{seed}.m77t", track_of_run(sim.dataset))
    back = run_scenario(load_scenario(SURVEY, SHORT + [_recorded(p)]), seed=seed)
    return sim, back


def _check_round_trip(sim, back):
    a, b = sim.dataset, back.dataset
    # half the printed 0.001 mGal, plus what the 60 us rounding of TIME moves along the anomaly (< 1e-6 mGal)
    assert np.abs(a["dg_true"].values - b["dg_true"].values).max() <= 0.0005 + 1e-6
    assert np.abs(a["dg_true_m"].values - b["dg_true_m"].values).max() <= 0.0005 + 1e-6
    fa, fb = sim.summary["batch"]["position_error_m"]["rms"], back.summary["batch"]["position_error_m"]["rms"]
    assert abs(fb - fa) <= 0.05 * fa, (fa, fb)
    assert back.summary["recorded_track"]["n_gaps"] == 0 and back.summary["recorded_track"]["records"] == 7201
    return fa, fb


def test_an_exported_survey_runs_back_as_a_recorded_track(tmp_path):
    _check_round_trip(*_round_trip(tmp_path, 1))


@pytest.mark.slow
def test_the_round_trip_over_five_seeds(tmp_path):
    for seed in range(1, 6):
        _check_round_trip(*_round_trip(tmp_path, seed))


@pytest.fixture(scope="module")
def example_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "out"
    assert main(["run", str(EXAMPLE), "--out", str(out), "--quiet", "--set", "output.figures=false"]) == 0
    return out


def test_the_shipped_cruise_with_a_gap_runs_and_reports_it(example_run):
    s = json.loads((example_run / "summary.json").read_text())
    r = s["recorded_track"]
    assert r["n_gaps"] == 1 and r["gaps_s"] == [[9000.0, 10200.0]] and r["survey_id"] == "CRUISE1"
    assert r["measurements_dropped_in_gaps"] > 40 and 1190 <= r["bridged_s"] <= 1200
    assert r["file"].endswith("recorded_cruise.m77t") and r["skipped"]["no_gravity"] == 0
    for block in ("batch", "online"):   # the fusion bridges the gap on the INS and beats the INS alone
        assert s[block]["position_error_m"]["rms"] < 0.5 * s["ins"]["position_error_m"]["rms"]
    import xarray as xr

    with xr.open_dataset(example_run / "result.nc") as ds:
        tm = ds["meas_time"].values
        assert not np.any((tm > 9000.0) & (tm < 10200.0))   # no gravimeter measurement from inside the gap


def test_export_mgd77_writes_the_truth_of_a_run(example_run, tmp_path, capsys):
    out = tmp_path / "back.m77t"
    assert main(["export-mgd77", str(example_run), str(out), "--survey-id", "BACK"]) == 0
    tr = read_mgd77t(out)
    import xarray as xr

    with xr.open_dataset(example_run / "result.nc") as ds:
        assert tr.n_records == ds.sizes["time"] and tr.survey_id == "BACK"
        assert np.abs(tr.faa_mgal - ds["dg_true"].values).max() <= 0.0005 + 1e-9
        assert np.abs(tr.lat_deg - ds["lat_true"].values).max() <= 0.5e-8 + 1e-12
    assert "records" in capsys.readouterr().out


def _bad_track(tmp_path, edit):
    """The shipped record with one edit, and a scenario that runs it."""
    lines = (EXAMPLE.parent / "data" / "recorded_cruise.m77t").read_text().splitlines()
    rows = [r.split("\t") for r in lines[1:]]
    edit(rows)
    p = tmp_path / "bad.m77t"
    p.write_text("\n".join([lines[0]] + ["\t".join(r) for r in rows]) + "\n")
    return p


@pytest.mark.parametrize("case, words", [
    ("truncated", "line 101: the record has 10 of the 26 MGD77T fields"),
    ("text", "line 101: column FREEAIR: '12,5' is not a number"),
    ("backwards", "line 101: the time goes backwards"),
    ("jump", "line 101: the position jumps"),
    ("off_map", "line 2: the record at t = 0 s (lat 35.00000"),
])
def test_bad_track_files_exit_2_naming_the_line_and_write_nothing(tmp_path, capsys, case, words):
    k = 99   # file line 101

    def edit(rows):
        if case == "truncated":
            rows[k] = rows[k][:10]
        elif case == "text":
            rows[k][FIELDS.index("FREEAIR")] = "12,5"
        elif case == "backwards":
            rows[k][FIELDS.index("TIME")] = "0001.0"
        elif case == "jump":
            rows[k][FIELDS.index("LON")] = f"{float(rows[k][FIELDS.index('LON')]) + 0.05:.8f}"
        else:   # the whole track moved north of the area (28.6-31.4 N): off the navigator's map
            lat0 = float(rows[0][FIELDS.index("LAT")])
            for r in rows:
                r[FIELDS.index("LAT")] = f"{float(r[FIELDS.index('LAT')]) + 35.0 - lat0:.8f}"
    p = _bad_track(tmp_path, edit)
    out = tmp_path / "out"
    code = main(["run", str(EXAMPLE), "--out", str(out), "--quiet", "--set", f'route.file="{p}"'])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and f"{p}: " in err and words in err, err
    assert not (out / "result.nc").exists() and not (out / "summary.json").exists()


def test_the_recorded_track_block_is_documented(example_run):
    """Every key of summary.json's recorded_track block is in docs/data_contract.md (the contract test's run has
    no recorded track)."""
    import re

    doc = set(re.findall(r"^\| `(recorded_track\.[\w.]+)` \|", (ROOT / "docs" / "data_contract.md").read_text(),
                         flags=re.M))
    block = json.loads((example_run / "summary.json").read_text())["recorded_track"]
    keys = {f"recorded_track.{k}.{j}" if isinstance(v, dict) else f"recorded_track.{k}"
            for k, v in block.items() for j in (v if isinstance(v, dict) else [None])}
    assert keys and not keys - doc, sorted(keys - doc)


@pytest.mark.parametrize("sets, words", [
    (["duration_h=5"], "key 'duration_h': expected at most the recorded track's length (4.5 h"),
    (['route.file="nothere.m77t"'], "nothere.m77t: not found"),
    (["route.speed=5.0"], "key 'route.speed': unknown key for a recorded route"),
    (["route.file=TXT"], "has the suffix '.txt'; a recorded track is one of .m77t (MGD77T), .csv (CSV), .nc"),
])
def test_bad_recorded_routes_exit_2(tmp_path, capsys, sets, words):
    txt = tmp_path / "track.txt"
    txt.write_text("not a track\n")
    args = ["run", str(EXAMPLE), "--out", str(tmp_path / "out"), "--quiet"]
    for s in sets:
        args += ["--set", s.replace("TXT", f'"{txt}"')]
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and words in err, err
    assert not (tmp_path / "out").exists()


def test_a_recorded_route_needs_its_cruise_speed():
    from rapins_grav.errors import InputError
    from rapins_grav.mission.recorded_route import recorded_route

    with pytest.raises(InputError, match="s.toml: key 'route.speed_m_s': is required for a recorded route"):
        recorded_route({"kind": "recorded", "file": "x.m77t"}, "s.toml")


def test_a_csv_track_relative_to_its_scenario_runs(tmp_path):
    """The same cruise as a CSV file beside a copy of the scenario (the file name relative to the scenario)."""
    tr = read_mgd77t(EXAMPLE.parent / "data" / "recorded_cruise.m77t")
    rows = ["# epoch_utc: 2000-01-01T00:00:00Z", "time_s,lat_deg,lon_deg,faa_mgal"]
    rows += [f"{t:.3f},{a:.8f},{o:.8f},{g:.3f}" for t, a, o, g in zip(tr.time_s, tr.lat_deg, tr.lon_deg, tr.faa_mgal)]
    (tmp_path / "tracks").mkdir()
    (tmp_path / "tracks" / "cruise.csv").write_text("\n".join(rows) + "\n")
    scen = tmp_path / "csv_cruise.toml"
    scen.write_text(EXAMPLE.read_text().replace('file = "data/recorded_cruise.m77t"', 'file = "tracks/cruise.csv"'))
    cfg = load_scenario(scen, ["duration_h=3", 'fusion.solvers=["batch"]'])
    res = run_scenario(cfg, seed=1)
    r = res.summary["recorded_track"]
    assert r["format"] == "csv" and r["n_gaps"] == 1 and r["survey_id"] == "cruise"
    assert res.summary["batch"]["position_error_m"]["rms"] < res.summary["ins"]["position_error_m"]["rms"]
