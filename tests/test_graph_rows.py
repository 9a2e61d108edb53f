"""The batch smoother's row factors refilled in place (estimation.graph.RowFactors) are the factors a fresh
linearization builds, bit for bit, call after call; tree_marginals' triangular solve is scipy's."""

import gtsam
import numpy as np
import pytest
from scipy.linalg import solve_triangular

from rapins_grav.estimation.graph import RowFactors, _upper_solve, linear_factors


def _zero(n_epoch_states=3, epochs=4, nodes=6):
    v = gtsam.Values()
    for k in range(epochs):
        v.insert(k, np.zeros(n_epoch_states))
    for k in range(epochs, epochs + nodes):
        v.insert(k, np.zeros(1))
    return v


def test_refilled_rows_are_a_fresh_linearization():
    rng = np.random.default_rng(5)
    zero = _zero()
    keys = [[0, 4, 5], [1, 5, 6], [2, 7, 9], [3, 4, 8]]
    rf = RowFactors(keys, zero)
    for _ in range(3):                                   # new numbers each call, the same factors
        a = rng.standard_normal((4, 5))
        b = rng.standard_normal(4)
        g = rf.linearize(a, b)
        fresh = linear_factors([(ks, [a[j:j + 1, :3], a[j:j + 1, 3:4], a[j:j + 1, 4:5]], b[j:j + 1])
                                for j, ks in enumerate(keys)], zero)
        assert g.size() == fresh.size() == 4
        for j in range(4):
            f, h = g.at(j), fresh.at(j)
            assert list(f.keys()) == list(h.keys()) == keys[j]
            assert np.array_equal(f.getA(), h.getA()) and np.array_equal(f.getb(), h.getb())


def test_rows_of_different_widths_are_refused():
    with pytest.raises(ValueError, match="different widths"):
        RowFactors([[0, 4], [1, 5, 6]], _zero())


@pytest.mark.parametrize("n,m", [(1, 1), (4, 4), (25, 25), (25, 3)])
def test_upper_solve_is_solve_triangular(n, m):
    rng = np.random.default_rng(n + m)
    R = np.triu(rng.standard_normal((n, n))) + 4 * np.eye(n)
    B = rng.standard_normal((n, m))
    for RR in (R, np.asfortranarray(R)):
        assert np.array_equal(_upper_solve(RR, B), solve_triangular(RR, B, lower=False))
    S = R.copy()
    S[0, 0] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        _upper_solve(S, B)
    B[0, 0] = np.nan
    with pytest.raises(ValueError):
        _upper_solve(R, B)
