"""Work in a forked child process beside this one, for a single run on a machine of its own: the batch smoother
beside the online one (`mission.fusion`), half of the figures beside the other half (`mission.figures`).

A fork shares everything computed so far (the problem, the imported modules) without copying or pickling it; the
child sends back only its result, pickled through a pipe. GTSAM, numpy's BLAS (pinned to one thread in a run) and
numba start no threads a fork could break. The child never returns into the caller's code: it ends with os._exit,
so no exit handler, buffered output or progress bar of the parent runs twice.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import traceback


def two_cores() -> bool:
    """Whether work can run in a forked child on a second core: os.fork exists, this process may use at least two
    cores, and one of them is free (the 1-minute load average, this process included, below the cores less one
    half). On a machine busy with other jobs a second process finds no idle core: it only competes with the first
    (a 24 h survey took 69-71 s in two processes against 65 s in one at load 9 on two cores), so the work stays
    in one process there."""
    if not hasattr(os, "fork"):
        return False
    cores = usable_cores()
    if cores < 2:
        return False
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        return True
    return load < cores - 0.5


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one, else the machine's count)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class Forked:
    """`fn()` running in a forked child from construction on; `result()` waits for it.

    Parameters
    ----------
    fn : callable
        A function of nothing whose result can be pickled.
    """

    def __init__(self, fn):
        self._pid, self._read_fd = 0, -1
        read_fd, write_fd = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            pid = os.fork()
        except OSError:                             # no child (ENOMEM, a process limit): result() says so
            os.close(read_fd)
            os.close(write_fd)
            return
        if pid == 0:                                # the child: only the pipe, then os._exit
            code = 1
            try:
                os.close(read_fd)
                data = pickle.dumps(fn(), protocol=pickle.HIGHEST_PROTOCOL)
                with os.fdopen(write_fd, "wb") as fh:
                    fh.write(data)
                code = 0
            except BaseException:                   # said on stderr: the parent then does the work itself
                traceback.print_exc()
                sys.stderr.flush()
            finally:
                os._exit(code)
        os.close(write_fd)
        self._pid, self._read_fd = pid, read_fd

    def result(self) -> tuple[bool, object]:
        """Wait for the child: (True, fn's result), or (False, None) when it did not deliver (the fork failed, fn
        raised, its result did not pickle, the child was killed)."""
        if not self._pid:
            return False, None
        fd, self._read_fd = self._read_fd, -1
        with os.fdopen(fd, "rb") as fh:
            data = fh.read()
        _, status = os.waitpid(self._pid, 0)
        self._pid = 0
        if status != 0:
            return False, None
        try:
            return True, pickle.loads(data)
        except Exception:  # noqa: BLE001 - a broken message is a child that did not deliver
            return False, None

    def cancel(self) -> None:
        """End the child if `result` has not reaped it (the caller failed or was interrupted meanwhile)."""
        if self._pid:
            os.kill(self._pid, signal.SIGTERM)
            os.waitpid(self._pid, 0)
            self._pid = 0
            if self._read_fd >= 0:
                os.close(self._read_fd)
                self._read_fd = -1
