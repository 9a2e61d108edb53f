"""Running a sweep: the task function (one Monte Carlo run, the same on local workers and on Dask), the two
engines, and `run_sweep` (resume, records, outputs)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from rapins_grav.errors import InputError
from rapins_grav.mission.outputs import write_json
from rapins_grav.studies.sweep.records import read_records, record_path, summary_figures
from rapins_grav.studies.sweep.reduce import collect, write_results
from rapins_grav.studies.sweep.spec import SweepSpec, _definition, run_seed, validate_sweep

DASK_CONNECT_TIMEOUT_S = 10.0  # how long to try to reach a Dask scheduler
RUN_RETRIES = 1               # a run whose worker process dies is run again this many times, then failed


def run_one(task: dict, progress=None) -> dict:
    """Run one Monte Carlo run; never raises for a failing run: the record has status 'failed' and the error.

    `task`: point (index), run, seed, values ({key: value}) and scenario (the grid point's Scenario, checked by
    `validate_sweep`: the run neither parses nor checks it again). progress: a callable that receives the fraction
    of the run done (weighted by stage cost), or None."""
    from rapins_grav.mission.progress import Progress
    from rapins_grav.mission.run import run_scenario, run_stages

    t0 = time.perf_counter()
    rec = {"point": task["point"], "run": task["run"], "seed": task["seed"], "values": task["values"],
           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    captured = io.StringIO()  # the run's warnings go into its record, not across the progress bar
    try:
        with contextlib.redirect_stderr(captured):
            if task.get("fail"):  # test hook: a run that fails inside the worker
                raise RuntimeError(str(task["fail"]))
            if task.get("kill"):  # test hook: the worker process dies (SIGKILL) in this run
                _kill_hook(task["kill"])
            sc = task["scenario"]
            bar = Progress(stages=run_stages(sc), sink=progress) if progress is not None else False
            res = run_scenario(sc, seed=task["seed"], progress=bar)
            est, extra = summary_figures(res.summary, res.dataset)
        rec.update(status="ok", error="", estimators=est, extra=extra)
    except Exception as exc:  # noqa: BLE001 - a failed run is recorded and the sweep goes on
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        rec.update(status="failed", error=f"{type(exc).__name__}: {msg}"[:500], estimators={}, extra={})
    rec["warnings"] = [line[:300] for line in captured.getvalue().splitlines() if line.strip()][:20]
    rec["run_time_s"] = round(time.perf_counter() - t0, 4)
    rec["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return rec



def _kill_hook(spec) -> None:
    """Test hook: ("always", _) kills this process; ("once", flag file) kills it on the first attempt only."""
    import signal

    mode, flag = spec
    if mode == "once":
        if Path(flag).exists():
            return
        Path(flag).touch()
    os.kill(os.getpid(), signal.SIGKILL)


def _local_results(tasks: list[dict], workers: int, on_progress=None) -> Iterator[tuple[dict, dict]]:
    """Run the tasks here (workers <= 1) or on `workers` local processes that survive faults (`pool.run_pool`): a
    run whose worker dies is retried once, then recorded as failed; the workers die with this process."""
    if workers <= 1:  # in-process: no pool start-up
        for i, t in enumerate(tasks):
            yield t, (run_one(t) if on_progress is None else run_one(t, progress=lambda f, i=i: on_progress(i, f)))
        return
    from rapins_grav.studies.sweep.pool import run_pool

    for task, rec, attempts in run_pool(_pool_task, tasks, workers, retries=RUN_RETRIES, lost_record=_lost_record,
                                        engine_failure=_engine_failure, on_progress=on_progress):
        if attempts > 1:
            rec["attempts"] = attempts  # the record says that its run was retried after a lost worker
        yield task, rec


def _pool_task(task: dict, progress) -> dict:
    """A worker's call: `run_one` looked up at call time (a test may replace it), with the run's progress."""
    return run_one(task, progress=progress)


def _lost_record(task: dict, reason: str) -> dict:
    return _engine_failure(task, WorkerLost(f"{reason}; the run was not finished"))


class WorkerLost(RuntimeError):
    """The process running a sweep run died (killed, out of memory, crashed in native code)."""


def connect_dask(address: str):
    """A dask.distributed Client for `address`; InputError if distributed is missing or the scheduler is down."""
    try:
        from distributed import Client
    except ImportError:
        raise InputError("Dask is not installed: pip install 'rapins-grav[dask]' (dask[distributed])",
                         key="--scheduler") from None
    try:
        return Client(address, timeout=f"{DASK_CONNECT_TIMEOUT_S:g}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {address!r} ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})", key="--scheduler") from None


def _dask_results(tasks: list[dict], client) -> Iterator[tuple[dict, dict]]:
    """Run the tasks on the Dask cluster of `client`, at most one per worker thread at a time.

    The cap matters for faults: the scheduler counts a worker's death against every task assigned to it (with
    queuing, up to two per single-threaded worker), and fails a task as KilledWorker once it has been on more than
    `distributed.scheduler.allowed-failures` (default 3) dying workers. With one task per thread a lost worker costs
    only the run it held, which the scheduler reschedules; a run that kills every worker ends as KilledWorker and is
    recorded as failed while the sweep goes on. Topping up as results arrive keeps every thread busy."""
    import collections

    from distributed import as_completed

    token = hashlib.sha1(f"{time.time()}:{os.getpid()}".encode()).hexdigest()[:8]
    queue = collections.deque(tasks)
    live: dict[str, tuple] = {}

    def slots() -> int:
        try:
            return max(1, sum(client.nthreads().values()))
        except Exception:  # noqa: BLE001 - scheduler busy or gone: one at a time, the result will tell
            return 1

    def submit():
        t = queue.popleft()
        f = client.submit(run_one, t, key=f"rapins-sweep-p{t['point']}-r{t['run']}-{token}", pure=False)
        live[f.key] = (f, t)
        return f

    first = [submit() for _ in range(min(slots(), len(queue)))]
    pending = as_completed(first, loop=client.loop)
    try:
        for f in pending:
            t = live.pop(f.key)[1]
            try:
                rec = f.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: record it, go on
                rec = _engine_failure(t, exc)
            f.release()
            if queue:
                for _ in range(min(len(queue), slots() - len(live))):
                    pending.add(submit())
            yield t, rec
    finally:
        client.cancel([f for f, _ in live.values()])


def _engine_failure(task: dict, exc: BaseException) -> dict:
    return {"point": task["point"], "run": task["run"], "seed": task["seed"], "values": task["values"],
            "worker": "", "status": "failed", "error": f"{type(exc).__name__}: {exc}"[:500], "estimators": {},
            "extra": {}, "run_time_s": math.nan, "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}



@dataclass(frozen=True)
class SweepOutcome:
    out_dir: Path
    n_total: int        # runs in the sweep (points x runs)
    n_done_before: int  # runs found finished in DIR (skipped)
    n_ran: int          # runs executed now
    n_failed: int       # failed runs in the sweep (all records)
    elapsed_s: float
    files: tuple[Path, ...]


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, retry_failed: bool = False, _fail: dict | None = None,
              _kill: dict | None = None) -> SweepOutcome:
    """Run (or resume) the sweep into `out_dir` and write sweep.nc, sweep.csv, the figures and, last, the
    completion marker complete.json.

    workers: local worker processes (default os.cpu_count(); 1 runs in this process). scheduler: a Dask scheduler
    address (tcp://host:port): the runs go to that cluster instead. A run whose worker process dies is run again
    once, then recorded as failed (locally: `pool.run_pool`; on Dask the scheduler reschedules it, then records
    KilledWorker). Stale temporaries of an interrupted earlier sweep into the folder are removed, and the marker
    until the sweep has finished. Test hooks: `_fail` maps (point, run) to an error message (that run raises inside
    the worker); `_kill` maps (point, run) to "once" or "always" (its worker process SIGKILLs itself: on the first
    attempt only, or on every attempt)."""
    from rapins_grav.atomic import mark_complete

    out = Path(out_dir)
    scenarios = validate_sweep(spec)
    client = connect_dask(scheduler) if scheduler else None
    try:
        _claim_folder(spec, out)
        tasks, n_before = _pending_tasks(spec, out, scenarios, retry_failed, _fail, _kill)
        n_workers = max(1, min(workers or os.cpu_count() or 1, max(len(tasks), 1)))
        n_ran, elapsed = _execute(spec, out, tasks, client, n_workers, progress)
    finally:
        if client is not None:
            client.close()

    ds = collect(spec, out)
    files = write_results(ds, out)
    status = ds["status"].values
    n_failed = int((status == "failed").sum())
    mark_complete(out, files, sweep=spec.name, runs_total=int(status.size), runs_failed=n_failed,
                  runs_missing=int((status == "missing").sum()))
    return SweepOutcome(out, spec.n_points * spec.runs, n_before, n_ran, n_failed, elapsed, tuple(files))


def _claim_folder(spec: SweepSpec, out: Path) -> None:
    """Make `out` this sweep's folder: InputError naming --out when it holds a different sweep's runs; otherwise an
    interrupted sweep's leftovers and the old marker go and the manifest sweep.json is (re)written."""
    from rapins_grav.atomic import begin_folder, remove_stale_parts
    from rapins_grav.studies.sweep.records import RUN_DIR

    definition = _definition(spec)
    manifest = out / "sweep.json"
    if manifest.is_file():
        try:
            old = json.loads(manifest.read_text())
        except ValueError:
            old = None
        if old is not None and old.get("definition") != definition:
            diff = [k for k in definition if (old.get("definition") or {}).get(k) != definition[k]]
            raise InputError(f"the folder holds the runs of a different sweep (differs in: {', '.join(diff)}); "
                             "use another --out or delete it", file=str(out), key="--out")
    begin_folder(out)                   # our folder: an interrupted sweep's leftovers go, and the old marker
    remove_stale_parts(out / RUN_DIR)
    write_json({"definition": definition, "runs": spec.runs, "sweep_file": spec.path}, manifest)


def _pending_tasks(spec: SweepSpec, out: Path, scenarios, retry_failed: bool, _fail, _kill
                   ) -> tuple[list[dict], int]:
    """The runs still to do (one task dict per run: point, run, seed, the point's checked Scenario from
    `validate_sweep`, values and the test hooks) and the number already recorded with their seed (ok, or failed
    unless `retry_failed`)."""
    done = read_records(out)
    points = spec.points()
    tasks, n_before = [], 0
    for p, point in enumerate(points):
        for r in range(spec.runs):
            seed = run_seed(spec.seed, p, r, common=spec.common_seeds)
            rec = done.get((p, r))
            if rec is not None and rec.get("seed") == seed and (rec.get("status") == "ok" or not retry_failed):
                n_before += 1
                continue
            task = {"point": p, "run": r, "seed": seed, "scenario": scenarios[p],
                    "values": {k: v for k, v in zip(spec.keys, point)}}
            if _fail and (p, r) in _fail:
                task["fail"] = _fail[(p, r)]
            if _kill and (p, r) in _kill:
                task["kill"] = (_kill[(p, r)], str(out / f".kill-p{p:04d}-r{r:04d}"))
            tasks.append(task)
    return tasks, n_before


def _execute(spec: SweepSpec, out: Path, tasks: list[dict], client, n_workers: int, progress: bool
             ) -> tuple[int, float]:
    """Run the tasks (on the Dask `client`, or on `n_workers` local processes), writing each run's record as it
    arrives and showing the progress; returns the number of runs done and the wall time, s."""
    from rapins_grav.mission.progress import Progress

    bar = Progress(len(tasks), enabled=progress and bool(tasks), desc=f"{spec.name}")
    inflight: dict[int, float] = {}
    n_ran = n_fail_now = 0

    def on_progress(tid: int, frac: float) -> None:  # a worker's run advanced: show finished + in flight
        inflight[tid] = frac
        bar.set(n_ran + sum(inflight.values()), f"{n_ran}/{len(tasks)} runs, {n_fail_now} failed")

    t0 = time.perf_counter()
    if client is not None:
        results = _dask_results(tasks, client)
    else:
        # in-flight fractions only on a terminal bar: a plain line per finished run shows finished runs / all
        results = _local_results(tasks, n_workers, on_progress=on_progress if bar.enabled and bar.tty else None)
    index = {(t["point"], t["run"]): i for i, t in enumerate(tasks)}
    try:
        for task, rec in results:
            write_json(rec, record_path(out, task["point"], task["run"]))
            n_ran += 1
            n_fail_now += rec["status"] != "ok"
            inflight.pop(index[(task["point"], task["run"])], None)
            bar.step(f"run p{task['point']:04d} r{task['run']:04d} {rec['status']} ({n_ran}/{len(tasks)} runs, "
                     f"{n_fail_now} failed)", at=n_ran + (sum(inflight.values()) if bar.tty else 0.0))
    finally:
        bar.close()
        close = getattr(results, "close", None)
        if close:
            close()
    return n_ran, time.perf_counter() - t0
