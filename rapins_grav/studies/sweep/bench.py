"""CPU cost of a sweep's missions by estimator, and the sweep's projected time: ``python -m
rapins_grav.studies.sweep.bench [SWEEP] [--missions N] [--workers W]``.

It times, in CPU seconds of this process (`time.process_time`, so that a loaded machine inflates it much less than
the wall clock), a few missions of the sweep spread over its grid (`sample_points`, run i of the i-th), each
exactly as a sweep worker runs it (`execution.run_one`), with every estimator's CPU measured inside the mission.
On the same mission's problem it then times the baselines' earlier settings against their current ones ("before":
the PMF's transform on the padded grid's own length, `pmf(fft="minimal")`), so both columns come from the same call
on the same data: a baseline before = its time in the mission + (earlier - current, timed side by side).

The projection assumes what a sweep is: CPU-bound missions, one worker process per core, each worker paying once
the start-up of the first missions (imports, compiled kernels, each area's synthesized field), measured here on the
warm-up missions (one per area of the sample, not in the table):
    wall(n missions) = start-up + n * CPU per mission / W.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
DEFAULT_SWEEP = REPO / "scenarios" / "resolution_sweep.toml"
BASELINE_BEFORE = {"pmf": "FFT length 67, a prime"}


@dataclass(frozen=True)
class MissionCost:
    """One mission's CPU seconds: the whole mission as a sweep worker runs it, each estimator now and the
    baselines before (their earlier settings, `BASELINE_BEFORE`) on the same problem."""

    point: int
    run: int
    label: str
    mission_s: float
    estimator_s: dict
    before_s: dict

    @property
    def mission_before_s(self) -> float:
        """The mission with the baselines' earlier settings, CPU s."""
        return self.mission_s + sum(self.before_s[k] - self.estimator_s[k] for k in self.before_s)


def _cpu(fn):
    t0 = time.process_time()
    out = fn()
    return out, time.process_time() - t0


def _before_runners():
    """The baselines with their earlier settings (the registry's arguments otherwise), by estimator name."""
    from rapins_grav.estimation.baselines.pmf import pmf

    return {"pmf": lambda inp: pmf(inp.parts.temporal, fft="minimal")}


def _task(spec, scenarios, p: int, r: int) -> dict:
    from rapins_grav.studies.sweep.spec import run_seed

    point = spec.points()[p]
    return {"point": p, "run": r, "seed": run_seed(spec.seed, p, r, common=spec.common_seeds),
            "scenario": scenarios[p], "values": dict(zip(spec.keys, point))}


@contextlib.contextmanager
def _timed_estimators(cpu: dict, inputs: list):
    """Within the block every registry entry's runner also adds its CPU seconds to cpu[name] and leaves its input
    in inputs[0] (the registry restored after; its order, hence the run order, unchanged)."""
    from rapins_grav.mission import estimators as registry

    saved = dict(registry._REGISTRY)

    def timed(entry):
        def run(inp):
            inputs[:] = [inp]
            t0 = time.process_time()
            try:
                return entry.runner(inp)
            finally:
                cpu[entry.name] = cpu.get(entry.name, 0.0) + time.process_time() - t0
        return replace(entry, runner=run)

    try:
        for name, entry in saved.items():
            registry._REGISTRY[name] = timed(entry)
        yield
    finally:
        registry._REGISTRY.clear()
        registry._REGISTRY.update(saved)


def mission_cost(spec, scenarios, p: int, r: int) -> MissionCost:
    """The CPU cost of run r of grid point p: the mission as a sweep worker runs it (`execution.run_one`) with its
    estimators timed inside it; then each baseline of `BASELINE_BEFORE` with its earlier and its current settings on
    that mission's problem, whose difference makes the "before" figure (a paired comparison)."""
    from threadpoolctl import threadpool_limits

    from rapins_grav.mission import estimators as registry
    from rapins_grav.studies.sweep.execution import run_one

    task = _task(spec, scenarios, p, r)
    now, inputs = {}, []
    with _timed_estimators(now, inputs):
        rec, mission_s = _cpu(lambda: run_one(task))
    if rec["status"] != "ok":
        raise RuntimeError(f"mission p{p} r{r} failed: {rec['error']}")
    before = {}
    if inputs:
        with threadpool_limits(limits=1, user_api="blas"), contextlib.redirect_stderr(io.StringIO()):
            for k, old in _before_runners().items():
                if k in now:
                    t_old = _cpu(lambda: old(inputs[0]))[1]
                    t_new = _cpu(lambda: registry.get(k).runner(inputs[0]))[1]
                    before[k] = max(0.0, now[k] + t_old - t_new)
    label = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in task["values"].items())
    return MissionCost(p, r, label, mission_s, now, before)


def sample_points(n_points: int, n: int) -> list[int]:
    """n distinct grid points spread over 0..n_points-1 with a stride coprime with their number, so that every
    key of the grid varies from one to the next (a stride of 3 over 5 x 3 points would keep one area)."""
    n = min(n, n_points)
    stride = max(1, -(-n_points // n))
    while math.gcd(stride, n_points) != 1:
        stride += 1
    return [(i * stride) % n_points for i in range(n)]


def bench(sweep_path=DEFAULT_SWEEP, missions: int = 5, workers: int = 2) -> dict:
    """Warm up (one mission per area of the sample), then time `missions` missions (`mission_cost`). Returns the
    costs, the start-up CPU s (the warm-up missions beyond a timed mission's cost) and the sweep's size."""
    from rapins_grav.studies.sweep import load_sweep, validate_sweep

    spec = load_sweep(sweep_path)
    scenarios = validate_sweep(spec)
    points = sample_points(spec.n_points, missions)
    with contextlib.redirect_stderr(io.StringIO()):
        from rapins_grav.studies.sweep.execution import run_one

        warm, seen = 0.0, set()
        for p in points:            # a worker's first missions: imports, compiled kernels, each area's field
            key = tuple(v for k, v in zip(spec.keys, spec.points()[p]) if k != "gravity.map_resolution_arcmin")
            if key not in seen:
                seen.add(key)
                warm += _cpu(lambda p=p: run_one(_task(spec, scenarios, p, spec.runs - 1)))[1]
    costs = [mission_cost(spec, scenarios, p, i % spec.runs) for i, p in enumerate(points)]
    per = sum(c.mission_s for c in costs) / len(costs)
    return {"spec": spec, "costs": costs, "startup_s": max(0.0, warm - len(seen) * per), "workers": workers,
            "n_total": spec.n_points * spec.runs}


def report(result: dict) -> str:
    """The benchmark as Markdown: CPU per mission by estimator (before, now), missions per minute and the
    projected wall time of the whole sweep and of 1000 missions on the workers."""
    costs, W = result["costs"], result["workers"]
    n = len(costs)
    names = list(costs[0].estimator_s)       # the same estimators in every mission of a sweep
    mean = lambda f: sum(f(c) for c in costs) / n
    sample = "; ".join(f"p{c.point} r{c.run} {c.label}" for c in costs)
    lines = [f"sweep {result['spec'].name}: {n} missions timed ({sample}), "
             f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", "",
             "| CPU s per mission | before | now |", "|---|---:|---:|"]
    for k in names:
        b = mean(lambda c, k=k: c.before_s.get(k, c.estimator_s[k]))
        note = f" ({BASELINE_BEFORE[k]} before)" if k in BASELINE_BEFORE else ""
        lines.append(f"| {k}{note} | {b:.2f} | {mean(lambda c, k=k: c.estimator_s[k]):.2f} |")
    rest = lambda c: c.mission_s - sum(c.estimator_s.values())
    lines.append(f"| the rest (simulation, map, problem, checks, evaluation, record) | {mean(rest):.2f} | "
                 f"{mean(rest):.2f} |")
    before, now = mean(lambda c: c.mission_before_s), mean(lambda c: c.mission_s)
    lines.append(f"| **mission** | **{before:.2f}** | **{now:.2f}** |")
    start = result["startup_s"]
    rate = lambda cpu: 60.0 * W / cpu
    wall = lambda cpu, m: (start + m * cpu / W) / 60.0
    N = result["n_total"]
    lines += ["", f"| on {W} workers | before | now |", "|---|---:|---:|",
              f"| missions per minute | {rate(before):.1f} | {rate(now):.1f} |",
              f"| {N} missions (the sweep), min | {wall(before, N):.1f} | {wall(now, N):.1f} |",
              f"| 1000 missions, min | {wall(before, 1000):.1f} | {wall(now, 1000):.1f} |",
              "", f"start-up per worker (first missions: imports, kernels, each area's field): {start:.1f} s CPU"]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.sweep.bench", description=__doc__.split("\n")[0])
    ap.add_argument("sweep", nargs="?", default=str(DEFAULT_SWEEP), help="sweep TOML (default: the resolution sweep)")
    ap.add_argument("--missions", type=int, default=5, help="missions to time, spread over the grid (default 5)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the projection (default 2)")
    args = ap.parse_args(argv)
    from rapins_grav.errors import InputError

    try:
        if args.missions < 1 or args.workers < 1:
            raise InputError("--missions and --workers must be positive", key="--missions")
        print(report(bench(args.sweep, args.missions, args.workers)))
    except InputError as err:
        print(f"bench: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
