"""The sweep's local worker processes: a small process pool that survives faults.

`concurrent.futures.ProcessPoolExecutor` breaks as a whole when one worker dies (BrokenProcessPool: every in-flight
run is lost and the sweep aborts), and its workers outlive a parent killed with SIGKILL. This pool:

- gives each worker one task at a time over its own pipe, so the parent always knows which run a worker holds;
- notices a dead worker (its process sentinel, or end-of-file on its pipe), starts a replacement and runs the lost
  task again once (`retries`); a task whose worker dies on every attempt comes back as a failed record
  (`lost_record`) and the pool goes on with the others;
- makes the workers die with the parent: on Linux the kernel sends them SIGKILL when the parent dies
  (prctl PR_SET_PDEATHSIG, set first thing in the worker, then a check that the parent did not die before it
  took effect); elsewhere a watchdog thread in each worker polls os.getppid() every 0.5 s;
- ignores SIGINT in the workers: Ctrl-C reaches the parent, which stops them (no traceback from each worker).

Workers are forked where fork exists (no re-import, and a test's monkeypatched task function is inherited);
a worker's task function is called as fn(task, progress) with progress(fraction) a throttled report to the parent.
"""

from __future__ import annotations

import collections
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Callable, Iterator

PR_SET_PDEATHSIG = 1        # linux/prctl.h
PROGRESS_INTERVAL_S = 0.5   # a worker reports its run's progress at most this often
WATCHDOG_INTERVAL_S = 0.5   # the fallback parent watchdog's poll


def _die_with_parent(parent_pid: int) -> str:
    """Make this (worker) process die when `parent_pid` dies. Returns the mechanism used (for tests)."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            ok = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            ok = False
        if ok:
            if os.getppid() != parent_pid:  # the parent died before prctl took effect
                os._exit(1)
            return "pdeathsig"

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(WATCHDOG_INTERVAL_S)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()
    return "watchdog"


def _worker_main(conn, parent_pid: int, fn: Callable) -> None:
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent closed the pipe or died
            os._exit(0)
        if msg is None:
            break
        tid, task = msg
        last = [0.0]

        def progress(frac: float, _tid=tid) -> None:
            now = time.monotonic()
            if now - last[0] >= PROGRESS_INTERVAL_S:
                last[0] = now
                try:
                    conn.send(("progress", _tid, float(frac)))
                except (OSError, ValueError):
                    pass

        rec = fn(task, progress)
        try:
            conn.send(("done", tid, rec))
        except (OSError, ValueError):
            os._exit(0)
    conn.close()


@dataclass
class _Worker:
    proc: object
    conn: object
    tid: int | None = None   # the task it holds


def _death(proc) -> str:
    code = proc.exitcode
    if code is None:
        return "the worker process stopped answering"
    if code < 0:
        try:
            return f"the worker process was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"the worker process was killed by signal {-code}"
    return f"the worker process exited with status {code}"


def run_pool(fn: Callable, tasks: list, workers: int, *, lost_record: Callable, retries: int = 1,
             on_progress: Callable | None = None, engine_failure: Callable | None = None
             ) -> Iterator[tuple[object, object, int]]:
    """Yield (task, result, attempts) for every task, in order of completion, from `workers` processes running
    fn(task, progress). A task whose worker dies is run again up to `retries` times, then yields
    lost_record(task, reason). on_progress(task index, fraction) receives the workers' progress reports;
    engine_failure(task, exc) makes the result of a task that cannot be sent to a worker (e.g. not picklable).
    Closing the generator (or an exception in the consumer) stops every worker."""
    pool = _Pool(fn, tasks, workers, lost_record, retries)
    try:
        while pool.pending or any(w.tid is not None for w in pool.workers):
            pool.fill()
            yield from pool.dispatch(engine_failure)
            yield from pool.collect(on_progress)
    finally:
        pool.stop()


class _Pool:
    """The workers of one `run_pool` call, the queue of task indices still to run and each task's attempts."""

    def __init__(self, fn: Callable, tasks: list, n_workers: int, lost_record: Callable, retries: int):
        self.ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        self.fn, self.tasks, self.n_workers = fn, tasks, n_workers
        self.lost_record, self.retries = lost_record, retries
        self.pending = collections.deque(range(len(tasks)))
        self.attempts = [0] * len(tasks)
        self.workers: list[_Worker] = []
        self.parent = os.getpid()

    def spawn(self) -> _Worker:
        """Start one worker process on its own pipe."""
        mine, theirs = self.ctx.Pipe(duplex=True)
        proc = self.ctx.Process(target=_worker_main, args=(theirs, self.parent, self.fn), daemon=True,
                                name="rapins-sweep-worker")
        proc.start()
        theirs.close()  # only the worker holds its end: its death is end-of-file here
        w = _Worker(proc, mine)
        self.workers.append(w)
        return w

    def fill(self) -> None:
        """Start workers up to the number that the busy and pending tasks need (at most `n_workers`)."""
        busy = sum(w.tid is not None for w in self.workers)
        while len(self.workers) < min(self.n_workers, busy + len(self.pending)):
            self.spawn()

    def bury(self, w: _Worker) -> tuple | None:
        """Remove a dead worker; returns (task, lost record, attempts) if its task has no attempt left, else requeues it."""
        self.workers.remove(w)
        w.proc.join(timeout=5.0)
        w.conn.close()
        tid, w.tid = w.tid, None
        if tid is None:
            return None
        if self.attempts[tid] <= self.retries:
            self.pending.appendleft(tid)
            return None
        return (self.tasks[tid], self.lost_record(self.tasks[tid], f"{_death(w.proc)} on each of "
                                                                   f"{self.attempts[tid]} attempts"),
                self.attempts[tid])

    def dispatch(self, engine_failure: Callable | None) -> Iterator[tuple[object, object, int]]:
        """Send a pending task to every idle worker; yields the engine failure of a task that cannot be sent."""
        for w in self.workers:
            if w.tid is None and self.pending:
                tid = self.pending.popleft()
                try:
                    w.conn.send((tid, self.tasks[tid]))
                except (BrokenPipeError, ConnectionResetError, EOFError):
                    self.pending.appendleft(tid)  # the worker died idle: not this task's attempt
                    continue
                except Exception as exc:  # noqa: BLE001 - e.g. a task that cannot be pickled
                    if engine_failure is None:
                        raise
                    yield self.tasks[tid], engine_failure(self.tasks[tid], exc), 0
                    continue
                w.tid = tid
                self.attempts[tid] += 1

    def collect(self, on_progress: Callable | None) -> Iterator[tuple[object, object, int]]:
        """Wait up to 1 s for the workers; yields the results that arrived and the records of tasks lost with a dead
        worker (which is buried), passing progress reports to `on_progress`."""
        by_fd = {}
        for w in self.workers:
            by_fd[w.conn] = w
            by_fd[w.proc.sentinel] = w
        ready = wait(list(by_fd), timeout=1.0)
        handled = set()
        for obj in ready:
            w = by_fd[obj]
            if id(w) in handled or w not in self.workers:
                continue
            dead = obj is w.proc.sentinel
            try:
                while w.conn.poll():  # drain: a result may have been sent just before the worker exited
                    kind, tid, payload = w.conn.recv()
                    if kind == "progress":
                        if on_progress is not None and tid == w.tid:
                            on_progress(tid, payload)
                    else:
                        w.tid = None
                        yield self.tasks[tid], payload, self.attempts[tid]
            except (EOFError, OSError):
                dead = True
            if dead or not w.proc.is_alive():
                handled.add(id(w))
                lost = self.bury(w)
                if lost is not None:
                    yield lost

    def stop(self) -> None:
        """Stop every worker: a stop message, then SIGKILL for those still running a task or alive after 2 s."""
        for w in self.workers:
            try:
                w.conn.send(None)
            except (OSError, ValueError):
                pass
        deadline = time.monotonic() + 2.0
        for w in self.workers:
            if w.tid is not None:  # interrupted in the middle of a run: no need to wait for it
                w.proc.kill()
            w.proc.join(timeout=max(0.0, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(timeout=2.0)
            w.conn.close()
