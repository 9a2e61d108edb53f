"""`rapins-grav bench --memory [--scenario S] [--hours H] [--set k=v ...] [--limit-gb G] [--plot PATH]`: one mission
in a fresh subprocess, its resident memory sampled through the run with the stages marked, its peak
(resource.getrusage: ru_maxrss) and CPU time; the figure of memory against time (e.g. docs/figures/memory_30d.png).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"


_MEMORY_CHILD = r"""
import json, os, resource, sys, threading, time
PAGE = os.sysconf("SC_PAGE_SIZE")
def peak():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
def _rss(pid):
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * PAGE
    except OSError:
        return 0
def _children():
    out = []
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/children") as f:
                out += f.read().split()
        except OSError:
            pass
    return out
def rss():
    # this process and its forked children (mission.forked: the batch beside the online smoother); a child's
    # pages shared with this process copy-on-write are counted twice
    return _rss("self") + sum(_rss(c) for c in _children())
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.check import check_scenario
from rapins_grav.mission.progress import Progress
from rapins_grav.mission.run import run_scenario, run_stages
from rapins_grav.mission.outputs import write_outputs
args = json.loads(sys.argv[1])
sc = check_scenario(load_scenario(args["scenario"], args["overrides"]))
base = peak()
t0, c0 = time.perf_counter(), time.process_time()
samples, marks, stop = [], [], threading.Event()
trace = open(args["trace"], "a") if args["trace"] else None
def cpu():
    t = os.times()     # this process and its waited-for forked children
    return t.user + t.system + t.children_user + t.children_system
c0 = cpu()
def sample():
    return [round(time.perf_counter() - t0, 3), round(cpu() - c0, 3), rss()]
def record(kind, row):
    if trace is not None:   # the record as it goes: a run stopped before its end leaves what it reached
        trace.write(json.dumps([kind] + row) + "\n")
        trace.flush()
def sampler():
    while not stop.wait(args["interval_s"]):
        samples.append(sample())
        record("sample", samples[-1])
class Marks(Progress):
    # records the end of each stage of the run: [label, wall s, CPU s, RSS bytes]
    def step(self, label, units=None, *, at=None):
        marks.append([label] + sample())
        record("mark", marks[-1])
threading.Thread(target=sampler, daemon=True).start()
res = run_scenario(sc, progress=Marks(stages=run_stages(sc), enabled=False))
t_run, c_run = time.perf_counter() - t0, cpu() - c0
if args["outputs"]:
    write_outputs(res, args["outputs"], figures=sc.output.figures)
    marks.append(["outputs"] + sample())
stop.set()
print(json.dumps({"peak_bytes": max([peak()] + [r[2] for r in samples] + [m[3] for m in marks]),
                  "peak_self_bytes": peak(), "after_imports_bytes": base, "run_s": t_run, "run_cpu_s": c_run,
                  "total_s": time.perf_counter() - t0, "duration_h": sc.duration_h,
                  "epochs": int(res.dataset.sizes.get("epoch_time", 0)), "samples": samples, "marks": marks}))
"""


def measure_memory(scenario: str | Path, overrides: list[str] | None = None, *, outputs: bool = False,
                   timeout_s: float | None = None, interval_s: float = 0.5, trace: str | Path | None = None) -> dict:
    """Peak resident memory (bytes) of one mission of `scenario` run in a fresh Python process: ru_maxrss of
    that process (imports included; `after_imports_bytes` is the peak before the run). outputs: also write
    result.nc, summary.json and the figures (into a temporary folder). A child that dies (e.g. killed by the
    out-of-memory killer) gives status 'failed' and its exit code.

    The peak is the larger of that and the sampled RSS of the process and its forked children (`mission.forked`;
    their pages shared copy-on-write counted twice); `trace`: a file the samples and marks are appended to as the
    run goes (JSON lines), so that a run stopped before its end leaves what it reached.
    Also returned: `run_cpu_s` (the run's CPU time, s, every thread of the child and its children), `samples` (a list of
    [wall s, CPU s, RSS bytes] every `interval_s` s of the run) and `marks` (a list of [stage, wall s, CPU s,
    RSS bytes] at the end of each stage of the run, the labels of `mission.run.run_stages`)."""
    import resource

    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with tempfile.TemporaryDirectory() as tmp:
        args = {"scenario": str(scenario), "overrides": list(overrides or []),
                "outputs": str(Path(tmp) / "out") if outputs else "", "interval_s": float(interval_s),
                "trace": str(trace) if trace else ""}
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, json.dumps(args)], capture_output=True,
                              text=True, env=env, timeout=timeout_s)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out = {"scenario": str(scenario), "overrides": list(overrides or []), "outputs": outputs, "wall_s": wall,
           "exit_code": proc.returncode}
    line = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    if proc.returncode == 0 and line.startswith("{"):
        out.update(json.loads(line), status="ok")
    else:
        err = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        out.update(status="failed", error=err[-1] if err else f"exit status {proc.returncode}",
                   peak_bytes=after * 1024 if after > before else math.nan)
    return out


def stage_memory(marks: list) -> list[tuple[str, float, float, float]]:
    """Per stage of a `measure_memory` record: (stage, CPU s spent in it, RSS at its end in bytes, growth of RSS
    over it in bytes), from its `marks`."""
    rows, c_prev, r_prev = [], 0.0, None
    for label, _wall_s, cpu_s, rss_b in marks:
        rows.append((label, cpu_s - c_prev, rss_b, math.nan if r_prev is None else rss_b - r_prev))
        c_prev, r_prev = cpu_s, rss_b
    return rows


def _stage_spans(record: dict, min_fraction: float = 0.03) -> list[tuple[float, float, str, float]]:
    """(start s, end s, label, peak RSS bytes) of the stages of a `measure_memory` record, consecutive stages
    shorter than `min_fraction` of the run joined under one label (the simulation's stages, on a long run)."""
    s = np.asarray(record["samples"], dtype=float).reshape(-1, 3)
    ends = [(m[0], m[1]) for m in record["marks"]]
    total = max(ends[-1][1] if ends else 0.0, 1e-9)
    spans, start, names = [], 0.0, []
    for i, (label, end) in enumerate(ends):
        names.append(label)
        short_next = i + 1 < len(ends) and ends[i + 1][1] - end < min_fraction * total
        if end - start < min_fraction * total and short_next:
            continue
        inside = s[(s[:, 0] >= start) & (s[:, 0] <= end), 2]
        label = " + ".join(names) if len(names) <= 2 else f"{names[0]} .. {names[-1]}"
        spans.append((start, end, label, float(inside.max()) if inside.size else math.nan))
        start, names = end, []
    return spans


def plot_memory(record: dict, path: str | Path, *, limit_gb: float | None = None) -> Path:
    """Draw the resident memory of a `measure_memory` record against the run's wall time, the end of each stage
    marked, into the figure `path` (PNG); the record itself is written beside it as JSON (same name, .json)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    s = np.asarray(record["samples"], dtype=float).reshape(-1, 3)
    fig, ax = plt.subplots(figsize=(9.0, 4.2))
    ax.plot(s[:, 0] / 60.0, s[:, 2] / 2**30, "k-", lw=1.0, label="resident memory (RSS)")
    if limit_gb is not None:
        ax.axhline(limit_gb, color="tab:red", ls="--", lw=1.0, label=f"limit {limit_gb:g} GiB")
    top = max(float(np.max(s[:, 2])) / 2**30 if s.size else 0.0, limit_gb or 0.0)
    for i, (a_s, b_s, label, peak_b) in enumerate(_stage_spans(record)):
        ax.axvspan(a_s / 60.0, b_s / 60.0, color=("0.93", "0.85")[i % 2], lw=0)
        ax.text(0.5 * (a_s + b_s) / 60.0, 0.02 * top, f"{label}: peak {peak_b / 2**30:.2f} GiB", fontsize=7,
                rotation=90, ha="center", va="bottom", color="0.2",
                bbox=dict(facecolor="white", alpha=0.7, lw=0, pad=1))
    ax.set_xlabel("wall time of the run, min (shaded: the stages; the first fusion stage includes building the "
                  "problem, the evaluation the false-fix checks)", fontsize=8)
    ax.set_ylabel("GiB")
    ax.set_ylim(0.0, top * 1.05)
    name = Path(record["scenario"]).stem
    ax.set_title(f"{name}: {record['duration_h']:g} h mission, peak {record['peak_bytes'] / 2**30:.2f} GiB, "
                 f"run {record['run_cpu_s'] / 60:.1f} CPU min ({record['run_cpu_s'] / record['duration_h']:.2f} "
                 "CPU s per mission hour)", fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    from rapins_grav.mission.figures import save_figure
    from rapins_grav.mission.outputs import write_json

    save_figure(fig, path)
    write_json(record, path.with_suffix(".json"))
    return path


def _gib(b: float) -> str:
    return f"{b / 2**30:.2f} GiB"


def _check_memory_args(args, scen: str, overrides: list[str]) -> None:
    """Bad input of `bench --memory` as one InputError (exit 2) before the subprocess starts: --hours and
    --limit-gb positive and finite, the scenario and its overrides valid (`mission.check.check_scenario`)."""
    from rapins_grav.errors import InputError
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.check import check_scenario

    for opt, v in (("--hours", getattr(args, "hours", None)), ("--limit-gb", getattr(args, "limit_gb", None)),
                   ("--interval-s", getattr(args, "interval_s", None))):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"expected a positive finite number, got {v!r}", key=opt)
    check_scenario(load_scenario(scen, overrides))


def memory_main(args) -> int:
    scen = getattr(args, "scenario", None) or str(SCENARIOS / "transit_72h.toml")
    overrides = list(getattr(args, "set", None) or [])
    if getattr(args, "hours", None) is not None:
        overrides.append(f"duration_h={args.hours}")
    _check_memory_args(args, scen, overrides)
    plot = getattr(args, "plot", None)
    trace = Path(plot).with_suffix(".trace.jsonl") if plot else None
    if trace is not None:
        trace.parent.mkdir(parents=True, exist_ok=True)
        trace.unlink(missing_ok=True)
    r = measure_memory(scen, overrides, outputs=bool(getattr(args, "outputs", False)),
                       interval_s=float(getattr(args, "interval_s", None) or 0.5), trace=trace)
    if trace is not None and r["status"] == "ok":
        trace.unlink(missing_ok=True)          # (the record beside the figure holds it all)
    what = f"{Path(scen).stem}" + (f" ({', '.join(overrides)})" if overrides else "")
    limit = getattr(args, "limit_gb", None)
    if r["status"] != "ok":
        print(f"peak RSS of {what}: the mission failed ({r['error']}; exit status {r['exit_code']}) after "
              f"{r['wall_s']:.1f} s" + (f"; peak at least {_gib(r['peak_bytes'])}" if math.isfinite(r['peak_bytes'])
                                        else ""))
        return 1
    print(f"peak RSS of {what}: {_gib(r['peak_bytes'])} ({r['duration_h']:g} h mission, "
          f"{'run and outputs' if r['outputs'] else 'run only'}; {_gib(r['after_imports_bytes'])} after imports), "
          f"run {r['run_s']:.1f} s, {r['run_cpu_s']:.1f} CPU s ({r['run_cpu_s'] / r['duration_h']:.2f} CPU s per "
          f"mission hour), wall {r['wall_s']:.1f} s")
    for label, cpu_s, rss_b, grow_b in stage_memory(r["marks"]):
        grow = "" if not math.isfinite(grow_b) else f" ({grow_b / 2**20:+,.0f} MiB)"
        print(f"  {label:<34} {cpu_s:9.1f} CPU s   RSS at its end {rss_b / 2**20:8,.0f} MiB{grow}")
    if getattr(args, "plot", None):
        print(f"figure: {plot_memory(r, args.plot, limit_gb=limit)}")
    if limit is not None:
        ok = r["peak_bytes"] <= limit * 2**30
        print(f"limit {limit:g} GiB: {'ok' if ok else 'EXCEEDED'}")
        return 0 if ok else 1
    return 0


# ---- the table
