"""The fixed-lag smoother's GTSAM side (`estimation.fixed_lag`): the IncrementalFixedLagSmoother with our own
relinearization and exact back-substitution, its estimates read from one copy of ISAM2's delta per update, and the
linear factors handed to it in absolute form (LinearContainerFactors at a zero linearization point)."""

from __future__ import annotations

import gtsam
import numpy as np


def new_smoother(lag_s: float, factorization: str) -> gtsam.IncrementalFixedLagSmoother:
    """The fixed-lag smoother with our own relinearization (ISAM2's off) and exact back-substitution."""
    params = gtsam.ISAM2Params()
    params.enableRelinearization = False
    params.findUnusedFactorSlots = True
    params.setFactorization(factorization)
    # ISAM2 back-substitutes only where the solution moved by more than a "wildfire" threshold (1e-3 by default);
    # with map-error nodes that left stale deltas and a filtered estimate 1.3 km off the batch's on a linear test
    # problem (measured). Zero makes every update's estimate exact.
    gn = gtsam.ISAM2GaussNewtonParams()
    gn.setWildfireThreshold(0.0)
    params.setOptimizationParams(gn)
    return gtsam.IncrementalFixedLagSmoother(float(lag_s), params)


class Engine:
    """The IncrementalFixedLagSmoother, its estimates read as the linearization point given with each key (ours:
    ISAM2 never relinearizes) plus ISAM2's delta, copied once after each update, instead of one call into GTSAM per
    key: x + delta, the same addition as GTSAM's calculateEstimate of a vector. Everything else is the smoother's."""

    def __init__(self, smoother):
        self.smoother = smoother
        self.lin = {}                                 # key -> the linearization point given with it
        self._delta = None

    def update(self, graph, theta, stamps, remove=None):
        """The smoother's update (new factors, values, key timestamps, factor slots to remove), remembering each new
        key's linearization point; returns GTSAM's result."""
        for key in theta.keys():
            self.lin[key] = theta.atVector(key)
        self._delta = None
        if remove is None:
            return self.smoother.update(graph, theta, stamps)
        return self.smoother.update(graph, theta, stamps, remove)

    def _d(self):
        if self._delta is None:
            self._delta = self.smoother.getDelta()
        return self._delta

    def estimate(self, key: int) -> np.ndarray:
        """The current estimate of `key` (a new array)."""
        return self.lin[key] + self._d().at(key)

    def estimates(self, keys: list) -> np.ndarray:
        """The current estimates of the scalar `keys` (the map-error nodes), (len(keys),)."""
        return np.array([self.lin[k][0] for k in keys]) + self._d().vector(keys)

    def __getattr__(self, name):
        return getattr(self.smoother, name)


class Zeros:
    """One Values holding zeros for every key used so far in a run: the linearization point of the absolute-form
    factors (LinearContainerFactor and CustomFactor copy only their own keys from it), so no Values is built per
    factor. One per smoother run."""

    def __init__(self):
        self.values = gtsam.Values()
        self.keys = set()              # the keys in `values` (a set: no call into GTSAM per key and factor)

    def __call__(self, dims: dict) -> gtsam.Values:
        v = self.values
        for key, d in dims.items():
            if key not in self.keys:
                v.insert(int(key), np.zeros(d))
                self.keys.add(key)
        return v


def container(factor, dims: dict, zeros: Zeros) -> gtsam.LinearContainerFactor:
    """A linear factor in absolute form as a nonlinear one: linearization point zero for its keys."""
    return gtsam.LinearContainerFactor(factor, zeros(dims))
