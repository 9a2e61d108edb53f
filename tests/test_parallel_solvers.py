"""`rapins-grav run` on two cores (mission.forked): the batch smoother in a forked process beside the online one
(mission.fusion parallel) gives the sequential run's numbers bit for bit and its timing says how much ran at once;
the figures drawn in two processes are the sequential call's files."""

import numpy as np
import pytest

from rapins_grav.mission import forked
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.run import run_scenario

pytestmark = pytest.mark.skipif(not (hasattr(forked.os, "fork") and forked.usable_cores() >= 2),
                                reason="needs os.fork and two cores this process may use")


@pytest.fixture(autouse=True)
def idle(monkeypatch):
    """A free second core whatever the machine's load (the fork is the subject here)."""
    monkeypatch.setattr(forked.os, "getloadavg", lambda: (0.0, 0.0, 0.0))


def _run(parallel):
    cfg = load_scenario("scenarios/survey_lawnmower.toml", ["duration_h=3", "output.figures=false"])
    return run_scenario(cfg, seed=3, parallel=parallel)


def test_parallel_solvers_give_the_sequential_numbers():
    seq, par = _run(False), _run(True)
    assert list(seq.dataset.data_vars) == list(par.dataset.data_vars)
    for name in seq.dataset.data_vars:
        a, b = seq.dataset[name].values, par.dataset[name].values
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name
    for block in ("batch", "online"):
        s, p = seq.summary[block], par.summary[block]
        assert {k: v for k, v in s.items() if "time" not in k} == {k: v for k, v in p.items() if "time" not in k}
    ts = par.summary["timing_s"]
    assert "fusion_overlap" not in seq.summary["timing_s"]
    # the child: the batch smoother, its check and the bounds; here: the online smoother and its check
    assert 0.0 <= ts["fusion_overlap"] <= min(ts["fusion_batch"] + ts["fusion_bounds"],
                                              ts["fusion_online"]) + ts["fusion_integrity"]
    assert "fusion_bounds" not in seq.summary["timing_s"]


def test_a_child_that_fails_to_deliver_is_run_again_here(monkeypatch):
    """A child that dies before sending its result (here: its pickling fails) costs time, not the result."""
    real_dumps = forked.pickle.dumps

    def broken(obj, protocol=None):
        raise RuntimeError("no pipe")

    monkeypatch.setattr(forked.pickle, "dumps", broken)
    par = _run(True)
    monkeypatch.setattr(forked.pickle, "dumps", real_dumps)
    seq = _run(False)
    assert np.array_equal(seq.dataset["err_north_batch"].values, par.dataset["err_north_batch"].values,
                          equal_nan=True)


def test_figures_in_two_processes_are_the_same_files(tmp_path):
    """run_figures(parallel=True) writes every figure of the sequential call, byte for byte, in the same order."""
    from rapins_grav.mission.figures import run_figures

    res = _run(True)
    seq, par = tmp_path / "seq", tmp_path / "par"
    seq.mkdir()
    par.mkdir()
    a = run_figures(res.dataset, res.summary, seq)
    b = run_figures(res.dataset, res.summary, par, parallel=True)
    assert [p.name for p in a] == [p.name for p in b] and len(a) >= 5
    for p, q in zip(a, b):
        assert q.parent == par and p.read_bytes() == q.read_bytes(), p.name


def test_a_long_mission_runs_its_solvers_one_after_the_other(monkeypatch):
    """Beyond PARALLEL_MAX_EPOCHS the child would hold a second solver's memory: no fork, no overlap."""
    from rapins_grav.mission import fusion

    monkeypatch.setattr(fusion, "PARALLEL_MAX_EPOCHS", 100)
    ts = _run(True).summary["timing_s"]
    assert "fusion_overlap" not in ts and ts["fusion_bounds"] > 0


def test_no_fork_without_a_free_core(monkeypatch):
    """On a busy machine a second process would only compete with the first: the run stays in one process."""
    monkeypatch.setattr(forked.os, "getloadavg", lambda: (9.0, 9.0, 9.0))
    if hasattr(forked.os, "sched_getaffinity"):
        monkeypatch.setattr(forked.os, "sched_getaffinity", lambda pid: {0, 1})
    assert not forked.two_cores()
    monkeypatch.setattr(forked.os, "getloadavg", lambda: (1.2, 1.0, 1.0))
    assert forked.two_cores()


def test_a_fork_that_fails_leaves_the_work_to_the_parent(monkeypatch):
    """os.fork raising (ENOMEM, a process limit) gives a job that did not deliver, with its pipe closed, so the
    caller does the work itself instead of failing the run."""
    import os

    from rapins_grav.mission.forked import Forked

    before = len(os.listdir("/proc/self/fd"))

    def no_fork():
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(os, "fork", no_fork)
    job = Forked(lambda: 1)
    assert job.result() == (False, None)
    job.cancel()
    assert len(os.listdir("/proc/self/fd")) == before
