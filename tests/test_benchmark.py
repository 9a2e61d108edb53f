"""`rapins-grav bench` pieces on tiny inputs (the figures themselves are not tested: they depend on the machine),
and the peak-memory measurement of a mission in a subprocess."""

from __future__ import annotations

import math

from rapins_grav.cli.main import main
from rapins_grav.studies import bench_memory as bmem, benchmark as bm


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
    monkeypatch.setattr(bmem, "_MEMORY_CHILD", "import sys; sys.exit('the mission failed here')")
    r = bmem.measure_memory(bm.SCENARIOS / "paper_damped.toml", [])
    assert r["status"] == "failed" and r["exit_code"] == 1 and r["error"] == "the mission failed here"
    assert main(["bench", "--memory"]) == 1
    assert "the mission failed (the mission failed here; exit status 1)" in capsys.readouterr().out


def test_the_engine_floor_replays_the_online_smoothers_graph():
    """The bench's floor for the fixed-lag smoother is the same graph: its recorded updates replayed in a bare
    smoother give the online solution's estimate of the last epoch; the batch's recorded solves are timed bare."""
    import numpy as np

    from rapins_grav.estimation.fixed_lag import smooth_fixed_lag
    from rapins_grav.estimation.problem import state_scale
    from test_fusion_core import make_case

    prob = make_case(np.random.default_rng(3), K=60)[0]
    kw = {"lag_s": 1200.0}
    from rapins_grav.studies import bench_solvers as bs

    rec = bs.record_fixed_lag(prob, kw)
    assert sum(k is not None for *_, k in rec) == prob.n_epochs and len(rec) > prob.n_epochs  # + relinearizations
    sm = bs.replay_fixed_lag(rec, kw)
    last = np.asarray(sm.calculateEstimateVector(prob.n_epochs - 1)) * state_scale(prob)
    sol = smooth_fixed_lag(prob, **kw)
    assert np.allclose(last, sol.mean[-1], rtol=1e-12, atol=1e-9 * np.abs(sol.mean).max())
    r = bm.bench_fixed_lag(prob, kw, repeats=1)
    assert r["updates"] == len(rec) and r["ratio"] > 0
    b = bm.bench_batch(prob, {}, repeats=1)
    assert b["solves"] >= 2 and b["bare_ms_per_epoch"] > 0
    # the batch's floor: its solves and the marginals it reports, by the cheaper of GTSAM's per-key route and the
    # tree pass, both timed
    assert b["marginals_tree_ms_per_epoch"] > 0 and b["marginals_gtsam_ms_per_epoch"] > 0
    assert math.isclose(b["bare_ms_per_epoch"], b["solves_ms_per_epoch"] + min(b["marginals_tree_ms_per_epoch"],
                                                                               b["marginals_gtsam_ms_per_epoch"]))
    assert b["ratio_solves"] > b["ratio"] > 0


def test_the_demo_row_runs_the_command_and_compares_it_with_the_loop(monkeypatch, tmp_path):
    """bench_demo times `rapins-grav run` in a subprocess (here a 1 h survey) and puts it beside the bare loop's
    time over the same epochs."""
    from rapins_grav.studies import bench_solvers as bs

    scen = tmp_path / "short.toml"
    text = (bm.SCENARIOS / "survey_lawnmower.toml").read_text(encoding="utf-8")
    scen.write_text(text.replace("duration_h = 24.0", "duration_h = 1.0"), encoding="utf-8")
    r = bs.bench_demo(scen, floor_ms_per_epoch=0.5)
    assert r["epochs"] == 61 and r["loop_seconds"] == 0.5 * 61 / 1e3
    assert r["seconds"] > 0 and r["ratio"] == r["seconds"] / r["loop_seconds"]
    assert {"batch", "online", "figures"} <= set(r["breakdown"])
