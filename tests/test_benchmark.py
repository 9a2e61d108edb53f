"""`rapins-grav bench` pieces on tiny inputs (the figures themselves are not tested: they depend on the machine),
and the peak-memory measurement of a mission in a subprocess."""

from __future__ import annotations

import math

from rapins_grav.cli.main import main
from rapins_grav.studies import benchmark as bm


def test_navigator_and_error_model_rates_with_their_references():
    nav = bm.bench_navigator(0.5, repeats=1, ref_steps=30)
    assert nav["steps"] == 1801 and nav["steps_per_s"] > 0 and nav["ref_steps_per_s"] > 0
    assert nav["steps_per_s"] > nav["ref_steps_per_s"]          # numba beats the plain Python loop
    em = bm.bench_error_model(nav["scenario"], nav["nav"], nav["gains"], ref_epochs=5)
    assert em["epochs"] == 30 and em["epochs_per_s"] > 0 and em["ref_epochs_per_s"] > 0


def test_gtsam_floor_loop_runs():
    r = bm.bench_gtsam_floor(30)
    assert r["epochs"] == 30 and 0 < r["ms_per_epoch"] < 1e3


def test_memory_of_a_mission_in_a_subprocess(capsys):
    assert main(["bench", "--memory", "--scenario", str(bm.SCENARIOS / "paper_damped.toml"), "--hours", "1",
                 "--limit-gb", "0.001"]) == 1                       # over a 1 MiB limit
    out = capsys.readouterr().out
    assert "peak RSS of paper_damped (duration_h=1.0): " in out and "EXCEEDED" in out
    peak, imports = (float(x.split(" GiB")[0]) for x in (out.split("duration_h=1.0): ")[1],
                                                       out.split("run only; ")[1]))
    assert peak >= imports > 0.02                                   # imports alone take tens of MB


def test_memory_of_a_failing_mission_is_reported(monkeypatch, capsys):
    monkeypatch.setattr(bm, "_MEMORY_CHILD", "import sys; sys.exit('the mission failed here')")
    r = bm.measure_memory(bm.SCENARIOS / "paper_damped.toml", [])
    assert r["status"] == "failed" and r["exit_code"] == 1 and r["error"] == "the mission failed here"
    assert main(["bench", "--memory"]) == 1
    assert "the mission failed (the mission failed here; exit status 1)" in capsys.readouterr().out
