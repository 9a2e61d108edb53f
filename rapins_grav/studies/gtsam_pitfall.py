"""The GTSAM-from-Python pitfall, measured (docs/gtsam.md): Python `CustomFactor` callbacks under GTSAM's C++
optimizer cost more per call the larger the graph, while linearizing from Python on a Python-owned `Values` does not.

    python -m rapins_grav.studies.gtsam_pitfall [--sizes 250 500 1000 2000]

A chain of n scalar variables with one unary and one between CustomFactor each; three Gauss-Newton iterations by
`GaussNewtonOptimizer` and by a Python loop of `graph.linearize(values)`, `optimize()`, `retract()`. Prints seconds.
"""

from __future__ import annotations

import argparse
import time

import gtsam
import numpy as np


def chain(n: int):
    """(graph, zero Values) of an n-variable scalar chain: CustomFactors x_j = sin(j) and x_j - x_{j-1} = 0."""
    graph = gtsam.NonlinearFactorGraph()
    unit = gtsam.noiseModel.Unit.Create(1)
    z = np.sin(np.arange(n))

    def unary(j):
        def error(this, values, H):
            if H is not None:
                H[0] = np.eye(1)
            return values.atVector(this.keys()[0]) - z[j]
        return error

    def between(this, values, H):
        if H is not None:
            H[0], H[1] = -np.eye(1), np.eye(1)
        return values.atVector(this.keys()[1]) - values.atVector(this.keys()[0])

    values = gtsam.Values()
    for j in range(n):
        graph.add(gtsam.CustomFactor(unit, [j], unary(j)))
        if j:
            graph.add(gtsam.CustomFactor(unit, [j - 1, j], between))
        values.insert(j, np.zeros(1))
    return graph, values


def measure(n: int, iterations: int = 3) -> tuple[float, float]:
    """(GaussNewtonOptimizer seconds, own-loop seconds) for `iterations` Gauss-Newton steps on chain(n)."""
    graph, values = chain(n)
    params = gtsam.GaussNewtonParams()
    params.setMaxIterations(iterations)
    params.setRelativeErrorTol(0.0)
    params.setAbsoluteErrorTol(0.0)
    t0 = time.perf_counter()
    gtsam.GaussNewtonOptimizer(graph, values, params).optimize()
    t_opt = time.perf_counter() - t0
    t0 = time.perf_counter()
    v = gtsam.Values(values)
    for _ in range(iterations):
        v = v.retract(graph.linearize(v).optimize())
    return t_opt, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[250, 500, 1000, 2000], help="chain lengths n")
    args = ap.parse_args(argv)
    print("| variables | factors | GaussNewtonOptimizer, 3 iterations | own loop, 3 iterations | ratio |")
    print("|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        t_opt, t_own = measure(n)
        print(f"| {n} | {2 * n - 1} | {t_opt:.3f} s | {t_own:.3f} s | {t_opt / t_own:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
