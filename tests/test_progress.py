"""Progress that tells the truth (issue 10): the bar advances with the work (stages weighted by their measured cost,
per-epoch progress inside the fixed-lag smoother), one plain line per stage when stderr is not a terminal, a tqdm
bar on a terminal, and an update cost far below 1 % of a run."""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np

from rapins_grav.cli.main import main
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.progress import Progress
from rapins_grav.mission.run import ONLINE_STAGE, run_scenario, run_stages
from rapins_grav.mission.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"
DAMPED = ROOT / "scenarios" / "paper_damped.toml"


def test_weighted_stages_plain_lines():
    s = io.StringIO()
    bar = Progress(stages=[("a", 1.0), ("b", 3.0), ("c", 0.0), ("d", 6.0)], stream=s)
    bar.step("a")
    bar.within("b", 0.5)          # inside a stage: nothing in a log
    assert bar.fraction == 0.25
    bar.step("b")
    bar.within("a", 0.0)          # never back
    assert bar.fraction == 0.4
    bar.step("d")
    bar.finish()
    lines = s.getvalue().splitlines()
    assert "\r" not in s.getvalue()
    assert [ln.split("]")[0] for ln in lines] == ["[ 10.0%", "[ 40.0%", "[100.0%"]
    assert [ln.split("] ")[1].split("  (")[0] for ln in lines] == ["a", "b", "d"]


def test_items_and_disabled():
    s = io.StringIO()
    bar = Progress(4, stream=s)
    for i in range(4):
        bar.step(f"item {i}")
    bar.finish()
    assert len(s.getvalue().splitlines()) == 4
    s = io.StringIO()
    off = Progress(4, stream=s, enabled=False)
    off.step("x")
    off.within("x", 0.5)
    off.finish()
    assert s.getvalue() == ""


def test_terminal_bar_is_tqdm_and_clears_for_an_error():
    s = io.StringIO()
    bar = Progress(stages=[("a", 1.0), ("b", 1.0)], stream=s, tty=True)
    bar.step("a")
    assert bar._bar is not None and "50%" in s.getvalue()
    bar.clear()
    assert bar._bar is None


def test_run_log_has_one_line_per_stage_in_order(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(DAMPED), "--out", str(out), "--set", "duration_h=2", "--set", "output.figures=false"]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    labels = [ln.split("] ", 1)[1].split("  (")[0] for ln in err.splitlines() if ln.startswith("[")]
    assert labels == ["trajectory", "sensors", "RAPINS navigator", "outputs"]
    assert err.splitlines()[-1].startswith("[100.0%] outputs")


def test_progress_follows_the_work_and_the_smoother_epochs():
    """A fused run: the bar's value when each stage ends is close to the fraction of the run time spent by then
    (the stage weights are measured costs), and the fixed-lag stage moves epoch by epoch."""
    cfg = load_scenario(SURVEY, ["duration_h=3"])
    seen = []
    bar = Progress(stages=run_stages(parse_scenario(cfg)), sink=lambda f: seen.append((time.perf_counter(), f)))
    t0 = time.perf_counter()
    res = run_scenario(cfg, progress=bar)
    total = time.perf_counter() - t0
    ts = res.summary["timing_s"]
    t_seen = np.array([t for t, _ in seen]) - t0
    f_seen = np.array([f for _, f in seen])
    assert np.all(np.diff(f_seen) >= 0) and f_seen[-1] == 1.0
    # inside the fixed-lag stage: one update per epoch (180 epochs of 60 s)
    stages = dict(run_stages(parse_scenario(cfg)))
    names = list(stages)
    lo = sum(stages[n] for n in names[:names.index(ONLINE_STAGE)]) / sum(stages.values())
    hi = lo + stages[ONLINE_STAGE] / sum(stages.values())
    inside = (f_seen > lo + 1e-9) & (f_seen < hi - 1e-9)
    assert inside.sum() >= 150
    # value at the end of the batch and fixed-lag stages against the share of the time spent by then
    for stage_end, spent in ((lo, ts["total_run"] - ts["fusion_online"] - ts["fusion_eval"]),
                             (hi, ts["total_run"] - ts["fusion_eval"])):
        t_at = t_seen[np.searchsorted(f_seen, stage_end - 1e-9)]
        print(f"bar {stage_end:.2f} at {t_at / total:.2f} of the run (time spent {spent / total:.2f})")
        assert abs(stage_end - spent / total) < 0.3


def test_update_cost_is_far_below_one_percent_of_a_run():
    """An update costs microseconds against the fixed-lag smoother's 1-2.5 ms per epoch (`rapins-grav bench`): the
    bound of 20 us is 1 % of a 2 ms epoch (measured 11.2 us with a terminal bar on 2 cores at a load of 7, a few us
    on idle cores)."""
    for kw in ({"stream": io.StringIO(), "tty": True}, {"stream": io.StringIO()}, {"sink": lambda f: None}):
        bar = Progress(stages=[("a", 1.0), (ONLINE_STAGE, 1.0)], **kw)
        bar.step("a")
        n = 20000
        t0 = time.perf_counter()
        for k in range(n):
            bar.within(ONLINE_STAGE, (k + 1) / n)
        per = (time.perf_counter() - t0) / n
        bar.close()
        assert per < 20e-6, f"{per * 1e6:.1f} us per update with {kw}"
