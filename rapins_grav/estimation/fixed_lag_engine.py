"""The fixed-lag smoother's GTSAM side (`estimation.fixed_lag`): the IncrementalFixedLagSmoother with our own
relinearization and exact back-substitution, its estimates read from one copy of ISAM2's delta per update, the
linear factors handed to it in absolute form (LinearContainerFactors at a zero linearization point), and the
single-row factors on many keys built without a Python callback (`OneRow`)."""

from __future__ import annotations

import threading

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

    def estimate_rows(self, keys: list) -> np.ndarray:
        """The current estimates of the epoch `keys` (of one dimension n), (len(keys), n): the rows `estimate`
        gives, from one call into GTSAM."""
        lin = np.array([self.lin[k] for k in keys])
        return lin + self._d().vector(keys).reshape(lin.shape)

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


class OneRow:
    """JacobianFactors of one row a . y = b on any number of keys (unit noise), without a Python callback.

    GTSAM's Python JacobianFactor constructors take at most three keys, so `graph.linear_factors` linearizes a
    CustomFactor whose callback converts every block (one per key: an epoch and its 16 stencil nodes) each time.
    Here one template factor per pattern of key dimensions is built that way once, held in a LinearContainerFactor
    without a linearization point; each call re-keys it (`LinearContainerFactor.rekey`, which also sets the keys of
    the factor it holds), writes the row and b through the writable views `getA()` and `getb()` of that factor and
    returns a copy of it (`JacobianFactor(factor)`). The same factor as `linear_factors` gives (keys, blocks, b,
    no noise model: a unit model whitens nothing), to the bit (tests/test_fixed_lag_engine.py); whether `rekey`
    shares the held factor with the template or copies it, the copy returned is the caller's own. The templates
    are per thread (a call writes into its template between the re-keying and the copy)."""

    def __init__(self):
        self._local = threading.local()    # .templates: key dimensions (tuple) -> template LinearContainerFactor

    def _template(self, dims: tuple) -> gtsam.LinearContainerFactor:
        from rapins_grav.estimation.graph import linear_factors

        zero = gtsam.Values()
        for i, d in enumerate(dims):
            zero.insert(i, np.zeros(d))
        f = linear_factors([(list(range(len(dims))), [np.zeros((1, d)) for d in dims], np.zeros(1))], zero).at(0)
        t = self._local.templates[dims] = gtsam.LinearContainerFactor(f)
        return t

    def __call__(self, keys: list, dims: tuple, row: np.ndarray, b: float) -> gtsam.JacobianFactor:
        """The factor row . [y_keys...] = b.

        Parameters
        ----------
        keys : list of int
            The GTSAM keys, in the order of the row's blocks.
        dims : tuple of int
            Their dimensions.
        row : np.ndarray (sum(dims),)
            The row, the blocks of the keys concatenated (normalized units).
        b : float
            The right-hand side.

        Returns
        -------
        gtsam.JacobianFactor
            A new factor (no noise model), the one `graph.linear_factors([(keys, blocks, [b])], ...)` builds.
        """
        templates = getattr(self._local, "templates", None)
        if templates is None:
            templates = self._local.templates = {}
        t = templates.get(dims)
        if t is None:
            t = self._template(dims)
        f = t.rekey(keys).factor()
        f.getA()[0] = row
        f.getb()[0] = b
        return gtsam.JacobianFactor(f)


one_row = OneRow()
"""The process's `OneRow` (its templates per thread)."""
