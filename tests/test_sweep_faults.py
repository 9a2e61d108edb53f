"""Sweeps and runs survive faults (issue 11, "Sweeps survive faults"):

- kill -9 of the sweep's main process leaves no worker alive after 5 s (the workers die with their parent);
- kill -9 of one worker loses at most the run it held: that run is retried once in a new worker and the sweep
  completes; a run whose worker dies on every attempt is recorded as failed while the sweep goes on;
- a sweep that ends with failed runs exits with status 3 and says how many;
- stale temporaries of a killed run are removed by the next run into the same folder, and a finished folder has
  its completion marker (complete.json) written last; an interrupted one has none;
- a sweep resumed after kill -9 of its main process gives the same sweep.nc as a clean one.

The runs are the seed paper's damped RAPINS without gravity (scenarios/paper_damped.toml): 1 h (~0.01 s) where
only the bookkeeping matters, 6-12 h (~0.05 s) where a worker must be caught in the middle of a run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rapins_grav.atomic import MARKER, is_complete
from rapins_grav.cli import main as cli
from rapins_grav.studies import sweep as sw

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "scenarios" / "paper_damped.toml"

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def write_sweep(tmp_path: Path, *, hours: float = 1.0, runs: int = 3, name: str = "faults") -> Path:
    text = (f'name = "{name}"\nbase = "{BASE}"\nruns = {runs}\nseed = 99\n'
            f'[grid]\n"damping.natural_period_min" = [5.0, 10.0]\n\n'
            f'[set]\nduration_h = {hours}\n"route.legs" = [{{ heading_deg = 0.0, duration_h = {hours} }}]\n')
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is `pid`."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _start_sweep(path: Path, out: Path, workers: int = 2) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "rapins_grav", "sweep", str(path), "--out", str(out),
                             "--workers", str(workers)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_busy(proc: subprocess.Popen, n_workers: int, timeout: float = 120.0) -> list[int]:
    """Wait until the sweep runs `n_workers` workers (each is handed a run as it starts); returns their pids."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        assert proc.poll() is None, f"the sweep ended early: {proc.communicate()}"
        kids = _children(proc.pid)
        if len(kids) >= n_workers:
            time.sleep(0.3)  # into their first runs
            return kids
        time.sleep(0.02)
    raise AssertionError("the sweep did not get going")


def test_kill_9_of_the_main_process_leaves_no_worker(tmp_path):
    path = write_sweep(tmp_path, hours=6.0, runs=3)
    out = tmp_path / "out"
    proc = _start_sweep(path, out)
    try:
        workers = _wait_busy(proc, 2)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and any(_alive(w) for w in workers):
            time.sleep(0.05)
        alive = [w for w in workers if _alive(w)]
    finally:
        for w in _children(proc.pid):
            os.kill(w, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not alive, f"workers {alive} outlived their parent by 5 s"
    assert not is_complete(out)  # the interrupted sweep folder is recognisable

    # resuming after kill -9: valid records, stale temporaries removed, sweep.nc equal to a clean run's
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "runs" / ".p0000_r0099.json.stale.part").write_text("{")
    spec = sw.load_sweep(path)
    oc = sw.run_sweep(spec, out, workers=2, progress=False)
    assert oc.n_done_before + oc.n_ran == 6 and oc.n_failed == 0
    assert not list(out.rglob("*.part")) and is_complete(out)
    clean = sw.run_sweep(spec, tmp_path / "clean", workers=2, progress=False)
    assert clean.n_failed == 0
    a, b = xr.open_dataset(out / "sweep.nc"), xr.open_dataset(tmp_path / "clean" / "sweep.nc")
    for var in ("rms_m", "max_m", "final_m", "cep50_m", "seed", "status"):
        np.testing.assert_array_equal(a[var].values, b[var].values)


def test_kill_9_of_one_worker_loses_at_most_its_run(tmp_path):
    path = write_sweep(tmp_path, hours=12.0, runs=3)
    out = tmp_path / "out"
    proc = _start_sweep(path, out)
    try:
        workers = _wait_busy(proc, 2)
        os.kill(workers[0], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert "6 runs; 0 already done, 6 run now" in stdout
    recs = [json.loads(p.read_text()) for p in (out / "runs").glob("p*_r*.json")]
    assert len(recs) == 6 and all(r["status"] == "ok" for r in recs)   # the held run was run again
    assert not _alive(workers[0])
    assert is_complete(out)


def test_lost_worker_is_retried_once_then_failed(tmp_path):
    """Deterministic: run (0, 1) kills its worker on the first attempt only, run (1, 2) on every attempt."""
    spec = sw.load_sweep(write_sweep(tmp_path))
    out = tmp_path / "out"
    oc = sw.run_sweep(spec, out, workers=2, progress=False, _kill={(0, 1): "once", (1, 2): "always"})
    assert oc.n_ran == 6 and oc.n_failed == 1
    retried = json.loads(sw.records.record_path(out, 0, 1).read_text())
    assert retried["status"] == "ok" and retried["attempts"] == 2
    lost = json.loads(sw.records.record_path(out, 1, 2).read_text())
    assert lost["status"] == "failed" and lost["attempts"] == 2
    assert lost["error"].startswith("WorkerLost: the worker process was killed by SIGKILL on each of 2 attempts")
    others = [json.loads(sw.records.record_path(out, p, r).read_text()) for p in (0, 1) for r in (0, 1, 2)
              if (p, r) not in ((0, 1), (1, 2))]
    assert all(r["status"] == "ok" and "attempts" not in r for r in others)
    ds = xr.open_dataset(out / "sweep.nc")
    assert ds["status"].values.tolist() == [["ok", "ok", "ok"], ["ok", "ok", "failed"]]
    marker = json.loads((out / MARKER).read_text())
    assert marker["runs_failed"] == 1 and marker["runs_total"] == 6


def test_failed_runs_give_exit_status_3(tmp_path, monkeypatch, capsys):
    path = write_sweep(tmp_path)
    real = sw.execution.run_one

    def failing(task, progress=None):
        if (task["point"], task["run"]) in ((0, 0), (1, 1)):
            task = dict(task, fail="boom")
        return real(task)

    monkeypatch.setattr(sw.execution, "run_one", failing)
    argv = ["sweep", str(path), "--workers", "1", "--out", str(tmp_path / "out"), "--quiet"]
    assert cli.main(argv) == 3
    err = capsys.readouterr().err
    assert "2 of 6 runs failed" in err and "--retry-failed" in err
    monkeypatch.setattr(sw.execution, "run_one", real)
    assert cli.main(argv + ["--retry-failed"]) == 0


def test_sweep_progress_in_a_log_is_one_line_per_run(tmp_path, capsys):
    spec = sw.load_sweep(write_sweep(tmp_path, runs=2))
    sw.run_sweep(spec, tmp_path / "out", workers=2, progress=True)
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("[")]
    assert len(lines) == 4 and lines[-1].startswith("[100.0%] run ")


def test_a_run_cleans_stale_temporaries_and_writes_its_marker_last(tmp_path, monkeypatch):
    from rapins_grav.mission import figures
    from rapins_grav.mission.outputs import run_to_folder

    out = tmp_path / "run"
    out.mkdir()
    stale = [out / ".result.nc.k1l2m3.part", out / ".summary.json.x9y8.part"]
    for p in stale:
        p.write_text("half")
    run_to_folder(BASE, out, overrides=["duration_h=1"])
    assert not any(p.exists() for p in stale)
    assert is_complete(out)
    marker = out / MARKER
    assert all(marker.stat().st_mtime_ns >= p.stat().st_mtime_ns for p in out.iterdir())
    assert set(json.loads(marker.read_text())["files"]) == {p.name for p in out.iterdir()} - {MARKER}

    # a run that dies while writing its figures: the folder has no marker (it was removed before rewriting)
    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(figures, "run_figures", broken)
    with pytest.raises(OSError):
        run_to_folder(BASE, out, overrides=["duration_h=1"])
    assert not is_complete(out)


def test_dask_lost_worker_is_rescheduled_and_a_lost_run_recorded(tmp_path):
    """On Dask the scheduler reschedules a run whose worker died (the nanny starts a new worker); a run that kills
    every worker it lands on ends as KilledWorker, recorded as failed, and the sweep finishes. With more than one
    task per worker (Dask's default queuing) the run that died once was failed too: the scheduler counted the
    other run's kills against it; the sweep hands out one run per worker thread."""
    distributed = pytest.importorskip("distributed")
    import dask

    spec = sw.load_sweep(write_sweep(tmp_path, runs=2))
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=None)
        try:
            oc = sw.run_sweep(spec, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False,
                              _kill={(0, 1): "once", (1, 0): "always"})
        finally:
            cluster.close()
    recs = {(p, r): json.loads(sw.records.record_path(tmp_path / "out", p, r).read_text())
            for p in (0, 1) for r in (0, 1)}
    assert recs[(0, 1)]["status"] == "ok"
    assert recs[(1, 0)]["status"] == "failed" and recs[(1, 0)]["error"].startswith("KilledWorker")
    assert oc.n_failed == 1 and is_complete(tmp_path / "out")
