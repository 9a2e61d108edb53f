"""`rapins-grav bench`'s factor-graph solvers against the engine (`studies.benchmark` prints the table): the online
and the batch smoother on a mission's problem, and every update or linear solve they handed to GTSAM replayed bare
-- the engine's floor for the same graph, the online one reading the newest epoch's marginal each epoch as an online
solution must, the batch one with the marginals the batch reports --, all in CPU time; and a synthetic chain in a
bare IncrementalFixedLagSmoother."""

from __future__ import annotations

import time

import numpy as np


def one_blas_thread(fn):
    """`fn` with every BLAS library on one thread, as in a run (`mission.run.run_scenario`): threadpoolctl limits
    only the libraries loaded when its limit starts, so scipy.linalg (its own OpenBLAS, which the smoothers' LAPACK
    calls use) is imported first; a limit entered before that import leaves scipy's BLAS threaded, and two threads
    of small triangular solves on a shared 2-core machine cost several times one."""
    import functools

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        import scipy.linalg  # noqa: F401  (loads scipy's BLAS before the limit)
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)
    return wrapped


def best_of(fn, repeats: int, clock=time.perf_counter) -> float:
    """The shortest of `repeats` calls of fn, s of `clock` (wall clock; time.process_time: this process's CPU time,
    which other processes on a shared machine do not inflate as much)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def bench_gtsam_floor(epochs: int, lag_s: float = 3600.0, epoch_s: float = 60.0, n: int = 25,
                      marginal: bool = True) -> dict:
    """The engine's floor on a synthetic chain: a bare gtsam.IncrementalFixedLagSmoother loop with one n-state
    process factor and one scalar measurement factor per update (linear factors, as the online smoother hands them
    over), reading the newest key's estimate and (`marginal`) its marginal covariance each epoch, as an online
    solution must (CPU time)."""
    import gtsam

    rng = np.random.default_rng(1)
    phi = np.eye(n) + 1e-3 * rng.standard_normal((n, n))
    h = rng.standard_normal((1, n))
    unit_n, unit_1 = gtsam.noiseModel.Unit.Create(n), gtsam.noiseModel.Unit.Create(1)
    params = gtsam.ISAM2Params()
    params.enableRelinearization = False
    params.findUnusedFactorSlots = True
    params.setFactorization("QR")
    smoother = gtsam.IncrementalFixedLagSmoother(lag_s, params)
    zeros = gtsam.Values()
    t0 = time.process_time()
    for k in range(epochs):
        graph, theta = gtsam.NonlinearFactorGraph(), gtsam.Values()
        zeros.insert(k, np.zeros(n))
        if k == 0:
            jf = gtsam.JacobianFactor(0, np.eye(n), np.zeros(n), unit_n)
        else:
            jf = gtsam.JacobianFactor(k - 1, -phi, k, np.eye(n), np.zeros(n), unit_n)
        graph.add(gtsam.LinearContainerFactor(jf, zeros))
        graph.add(gtsam.LinearContainerFactor(gtsam.JacobianFactor(k, h, np.array([0.1]), unit_1), zeros))
        theta.insert(k, np.zeros(n))
        smoother.update(graph, theta, {k: float(k * epoch_s)})
        smoother.calculateEstimateVector(k)
        if marginal:
            smoother.marginalCovariance(k)
    t = time.process_time() - t0
    return {"epochs": epochs, "seconds": t, "ms_per_epoch": 1e3 * t / epochs, "states": n, "marginal": marginal}


class _RecordingSmoother:
    """A GTSAM smoother that records every update handed to it, ``(graph, theta, stamps, factors to remove)``."""

    def __init__(self, smoother, record: list):
        self._smoother, self._record = smoother, record

    def update(self, graph, theta, stamps, remove=()):
        self._record.append((graph, theta, dict(stamps), list(remove)))
        return self._smoother.update(graph, theta, stamps, list(remove))

    def __getattr__(self, name):
        return getattr(self._smoother, name)


def record_fixed_lag(problem, kwargs: dict) -> list:
    """Every update `estimation.fixed_lag.smooth_fixed_lag(problem, **kwargs)` hands to GTSAM, ``(graph, theta,
    stamps, factors to remove, the epoch key it adds or None)``, from one run with a recording smoother."""
    from rapins_grav.estimation import fixed_lag

    rec: list = []
    make = fixed_lag.new_smoother
    fixed_lag.new_smoother = lambda *a: _RecordingSmoother(make(*a), rec)
    try:
        fixed_lag.smooth_fixed_lag(problem, **kwargs)
    finally:
        fixed_lag.new_smoother = make
    K = problem.n_epochs
    return [(g, theta, stamps, remove, min((key for key in stamps if key < K and theta.exists(key)), default=None))
            for g, theta, stamps, remove in rec]


def replay_fixed_lag(rec: list, kwargs: dict, marginal: bool = True):
    """The updates `rec` (`record_fixed_lag`) in a bare IncrementalFixedLagSmoother with the online smoother's
    parameters, reading the newest epoch's estimate and (`marginal`) its marginal covariance once each epoch's
    updates (its own and a relinearization's) are in, as an online solution must. Returns the smoother."""
    from rapins_grav.estimation.fixed_lag_engine import new_smoother

    sm = new_smoother(float(kwargs["lag_s"]), kwargs.get("factorization", "QR"))
    newest = None
    for i, (graph, theta, stamps, remove, k) in enumerate(rec):
        sm.update(graph, theta, stamps, remove)
        newest = newest if k is None else k
        if newest is not None and (i + 1 == len(rec) or rec[i + 1][4] is not None):
            sm.calculateEstimateVector(newest)
            if marginal:
                sm.marginalCovariance(newest)
    return sm


@one_blas_thread
def bench_fixed_lag(problem, kwargs: dict, repeats: int = 2) -> dict:
    """The online smoother on `problem` (`estimation.fixed_lag.smooth_fixed_lag` with `kwargs`, best of
    `repeats`, CPU time) against the engine on the same graph: every update it handed to GTSAM (the same factors, keys,
    timestamps and removals, `record_fixed_lag`) replayed bare (`replay_fixed_lag`), with and, for reference,
    without the newest epoch's marginal."""
    from rapins_grav.estimation.fixed_lag import smooth_fixed_lag

    kw = {k: v for k, v in kwargs.items() if k != "progress"}
    cpu = time.process_time
    t = best_of(lambda: smooth_fixed_lag(problem, **kw), repeats, cpu)
    rec = record_fixed_lag(problem, kw)
    t_bare = best_of(lambda: replay_fixed_lag(rec, kw, True), repeats, cpu)
    t_bare_nm = best_of(lambda: replay_fixed_lag(rec, kw, False), repeats, cpu)
    K = problem.n_epochs
    return {"epochs": K, "seconds": t, "ms_per_epoch": 1e3 * t / K, "bare_ms_per_epoch": 1e3 * t_bare / K,
            "bare_no_marginal_ms_per_epoch": 1e3 * t_bare_nm / K, "updates": len(rec), "ratio": t / t_bare}


@one_blas_thread
def bench_batch(problem, kwargs: dict, repeats: int = 2) -> dict:
    """The batch smoother on `problem` (`estimation.batch.smooth_batch` with `kwargs`, best of `repeats`, CPU
    time) against the engine on the same graphs: every linear system it handed to GTSAM (recorded in one more run)
    solved again bare, in the same ordering and factorization (the Gauss-Newton steps' optimize and the marginals'
    elimination), plus the marginal covariances the batch must report (every epoch's and every node's) from the
    last system's Bayes tree by the cheaper of two routes, both timed here: GTSAM's own per-key
    `GaussianBayesTree.marginalCovariance` (once: it costs several times the other) and one top-down pass over the
    cliques (`estimation.graph.tree_marginals`, the batch's). The solves alone omit work the solution cannot skip;
    GTSAM's per-key route alone would be a reference a faster marginal pass beats by construction: the cheaper of
    the two is the floor. ``ratio`` is against solves + marginals, ``ratio_solves`` against the solves alone."""
    from rapins_grav.estimation import batch
    from rapins_grav.estimation.graph import Normalized, tree_marginals
    from rapins_grav.estimation.map_error import model_of

    kw = {k: v for k, v in kwargs.items() if k != "progress"}
    t = best_of(lambda: batch.smooth_batch(problem, **kw), repeats, time.process_time)
    rec: list = []
    eliminate = batch._eliminate

    def recording(nz, graph, what):
        rec.append((graph.clone(), what))   # a deep copy: the gravity rows' factors are refilled in place
        return eliminate(nz, graph, what)

    batch._eliminate = recording
    try:
        batch.smooth_batch(problem, **kw)
    finally:
        batch._eliminate = eliminate
    nz, model = Normalized(problem), model_of(problem)

    def bare():
        for g, what in rec:
            model.eliminate(nz, g, g.optimize if what == "optimize" else g.eliminateMultifrontal)

    t_solves = best_of(bare, repeats, time.process_time)
    K, n = problem.n_epochs, problem.n_states
    last = [g for g, what in rec if what != "optimize"][-1:]
    t_tree = t_gtsam = 0.0
    if last:
        bt = model.eliminate(nz, last[0], last[0].eliminateMultifrontal)
        keys = list(range(K)) + [int(k) for k in nz.node_keys]
        t_tree = best_of(lambda: tree_marginals(bt, keys, lambda k: n if k < K else 1), repeats, time.process_time)
        t_gtsam = best_of(lambda: [bt.marginalCovariance(k) for k in keys], 1, time.process_time)
    t_bare = t_solves + min(t_tree, t_gtsam)
    return {"epochs": K, "seconds": t, "ms_per_epoch": 1e3 * t / K, "bare_ms_per_epoch": 1e3 * t_bare / K,
            "solves_ms_per_epoch": 1e3 * t_solves / K, "marginals_tree_ms_per_epoch": 1e3 * t_tree / K,
            "marginals_gtsam_ms_per_epoch": 1e3 * t_gtsam / K, "solves": len(rec), "ratio": t / t_bare,
            "ratio_solves": t / t_solves}


class Captured:
    """The problem and keyword arguments each factor-graph smoother was called with during a mission (the bench
    wraps the smoothers' module functions, which the estimator registry looks up at call time)."""

    def __enter__(self):
        from rapins_grav.estimation import batch, fixed_lag

        self.calls, self._saved = {}, []
        for mod, name in ((batch, "smooth_batch"), (fixed_lag, "smooth_fixed_lag")):
            fn = getattr(mod, name)
            self._saved.append((mod, name, fn))
            setattr(mod, name, self._wrap(name, fn))
        return self

    def _wrap(self, name, fn):
        def wrapped(problem, **kwargs):
            self.calls[name] = (problem, kwargs)
            return fn(problem, **kwargs)
        return wrapped

    def __exit__(self, *exc):
        for mod, name, fn in self._saved:
            setattr(mod, name, fn)
        return False


def bench_demo(scenario, floor_ms_per_epoch: float) -> dict:
    """`make demo` as a user runs it: ``rapins-grav run <scenario>`` in a subprocess of this interpreter (its
    start-up, imports, both smoothers and the figures on two cores, every output written), wall time, against the
    bare IncrementalFixedLagSmoother loop over the run's epochs (`bench_gtsam_floor`'s ms per epoch, measured by
    the caller in the same call). Warm when the caller ran a mission before (numba's cache, the files in the page
    cache). Returns the wall time (s), the summary's timing_s breakdown, the epochs, the loop's time over them (s)
    and their ratio."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "rapins_grav", "run", str(scenario), "--out", str(out),
                               "--quiet"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if done.returncode != 0:
            raise RuntimeError(f"the demo failed: {done.stderr.strip().splitlines()[-1:]}")
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    epochs = int(summary["fusion"]["n_epochs"])
    loop_s = floor_ms_per_epoch * epochs / 1e3
    return {"seconds": wall, "breakdown": summary["timing_s"].get("breakdown", {}), "epochs": epochs,
            "loop_seconds": loop_s, "ratio": wall / loop_s}

