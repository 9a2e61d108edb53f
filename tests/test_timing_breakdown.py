"""summary.json's timing_s states the command's breakdown (issue 18): imports, simulation, map, problem, batch,
online, baselines, result.nc, figures and the rest, adding up to the command's time."""

import json
from pathlib import Path

import pytest

from rapins_grav.mission.outputs import timing_breakdown

SCEN = Path(__file__).resolve().parents[1] / "scenarios"

TS = {"trajectory": 0.1, "gravity_field": 0.9, "sensors": 0.01, "navigator": 0.05, "gravimeter": 0.02,
      "fusion_problem": 0.3, "fusion_batch": 2.2, "fusion_online": 2.3, "fusion_integrity": 1.3,
      "estimator_pmf": 0.2, "estimator_iccp": 0.25, "fusion_eval": 0.4, "total_run": 8.1, "imports": 0.96,
      "result_nc": 0.16, "figures": 1.5, "outputs": 1.7, "run_and_outputs": 9.8, "startup": 1.2, "command": 11.0}


def test_breakdown_adds_up_to_the_command_and_names_each_part():
    b = timing_breakdown(TS)
    assert sum(b.values()) == pytest.approx(TS["command"], abs=0.01)
    assert b["imports"] == 0.96 and b["load_and_check"] == pytest.approx(0.24)
    assert b["simulation"] == pytest.approx(0.18) and b["map"] == 0.9 and b["problem"] == 0.3
    assert b["batch"] == 2.2 and b["online"] == 2.3 and b["baselines"] == pytest.approx(0.45)
    assert b["checks_and_evaluation"] == pytest.approx(1.7) and b["result_nc"] == 0.16 and b["figures"] == 1.5
    assert b["run_other"] == pytest.approx(8.1 - 0.18 - 0.9 - 0.3 - 2.2 - 2.3 - 0.45 - 1.7)
    assert b["other"] == pytest.approx(11.0 - 1.2 - 8.1 - 0.16 - 1.5, abs=1e-9)


def test_breakdown_of_a_run_without_the_command_adds_up_to_the_run_and_outputs():
    ts = {k: v for k, v in TS.items() if k not in ("startup", "command", "figures")}
    b = timing_breakdown(ts)
    assert "imports" not in b and "figures" not in b
    assert sum(b.values()) == pytest.approx(ts["run_and_outputs"], abs=0.01)


def test_written_summary_has_the_breakdown(tmp_path):
    from rapins_grav.cli.main import main

    out = tmp_path / "o"
    assert main(["run", str(SCEN / "paper_damped.toml"), "--set", "duration_h=0.2", "--out", str(out), "--quiet"]) == 0
    ts = json.loads((out / "summary.json").read_text())["timing_s"]
    b = ts["breakdown"]
    assert ts["figures"] > 0 and b["figures"] == ts["figures"] and b["result_nc"] == ts["result_nc"]
    assert sum(b.values()) == pytest.approx(ts["command"], abs=0.01)


def test_figures_drawn_while_result_nc_is_written_are_counted_once():
    """With the figures' child drawing while result.nc is written, `figures` spans result.nc's time too: the
    breakdown subtracts it (`outputs_overlap`) and still adds up to the command."""
    ts = dict(TS, figures=1.66, outputs_overlap=0.16)
    b = timing_breakdown(ts)
    assert b["outputs_overlap"] == -0.16 and b["figures"] == 1.66 and b["result_nc"] == 0.16
    assert sum(b.values()) == pytest.approx(ts["command"], abs=0.01)
    assert b["other"] == pytest.approx(timing_breakdown(TS)["other"], abs=1e-9)   # 1.66 - 0.16 = 1.5 as before
    being_drawn = timing_breakdown(dict(ts, figures=None))                        # the first summary.json
    assert "outputs_overlap" not in being_drawn and "figures" not in being_drawn


def test_parallel_outputs_write_every_file_and_a_true_breakdown(tmp_path, monkeypatch):
    """write_outputs(parallel=True) with a second core (forced free here): the figures' child starts before
    result.nc; every file of the sequential call is written, the same bytes, and timing_s says what overlapped and
    adds up."""
    import time

    from rapins_grav.mission import forked
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.outputs import write_outputs
    from rapins_grav.mission.run import run_scenario

    res = run_scenario(load_scenario(SCEN / "paper_damped.toml", ["duration_h=0.2"]))
    seq = write_outputs(res, tmp_path / "seq", t_start=0.0)
    res.summary["timing_s"] = {k: v for k, v in res.summary["timing_s"].items()
                               if k not in ("result_nc", "figures", "outputs", "run_and_outputs", "breakdown")}
    monkeypatch.setattr(forked, "two_cores", lambda: True)
    par = write_outputs(res, tmp_path / "par", parallel=True, t_start=time.perf_counter())
    assert [p.name for p in par] == [p.name for p in seq]
    for a, b in zip(seq, par):
        if a.suffix == ".png":
            assert a.read_bytes() == b.read_bytes(), a.name
    ts = json.loads((tmp_path / "par" / "summary.json").read_text())["timing_s"]
    assert ts["outputs_overlap"] == ts["result_nc"] and ts["figures"] > ts["result_nc"]
    b = ts["breakdown"]
    assert b["outputs_overlap"] == -ts["result_nc"] and b["figures"] == ts["figures"]
    assert ts["figures"] <= ts["outputs"]                # result.nc inside the figures' span, not beside it
    assert sum(b.values()) == pytest.approx(ts["run_and_outputs"], abs=0.01)
