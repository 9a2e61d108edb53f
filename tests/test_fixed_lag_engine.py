"""The fixed-lag smoother's GTSAM shortcuts give the factors of the straightforward construction, bit for bit."""

from __future__ import annotations

import gtsam
import numpy as np

from rapins_grav.estimation.fixed_lag_engine import OneRow
from rapins_grav.estimation.graph import linear_factors


def _bits(f: gtsam.JacobianFactor) -> tuple:
    return (list(f.keys()), f.getA().tobytes(), f.getb().tobytes(), f.get_model() is None)


def test_one_row_is_the_factor_linear_factors_builds_and_each_is_its_own():
    """OneRow's factor has the keys, blocks (signed zeros included), b and (absent) noise model of the factor
    `graph.linear_factors` linearizes from a CustomFactor, for an epoch-and-stencil row, a Vecchia row of scalars
    and a single key; a factor already returned keeps its numbers and keys when later calls reuse the template."""
    rng = np.random.default_rng(3)
    one = OneRow()
    made, want = [], []
    for trial in range(60):
        dims = ((24,) + (1,) * 16, (1,) * 5, (7,))[trial % 3]
        keys = [int(k) for k in rng.choice(10_000, len(dims), replace=False)]
        row = rng.standard_normal(sum(dims))
        row[rng.random(row.size) < 0.2] = 0.0
        row[rng.random(row.size) < 0.2] = -0.0
        b = (rng.standard_normal(), 0.0, -0.0)[trial % 3]
        zero = gtsam.Values()
        for k, d in zip(keys, dims):
            zero.insert(k, np.zeros(d))
        blocks = np.split(row, np.cumsum(dims)[:-1])
        ref = linear_factors([(keys, [blk[None, :] for blk in blocks], np.array([b]))], zero).at(0)
        made.append(one(keys, dims, row, b))
        want.append(_bits(ref))
        assert _bits(made[-1]) == want[-1]
    assert [_bits(f) for f in made] == want


def test_one_row_templates_are_per_thread():
    """Two threads building rows of the same key dimensions get their own templates."""
    import threading

    one = OneRow()
    seen = {}

    def build(name):
        one(list(range(3)), (1, 1, 1), np.ones(3), 1.0)
        seen[name] = one._local.templates[(1, 1, 1)]

    threads = [threading.Thread(target=build, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert seen[0] is not seen[1]


def test_node_ids_unique_is_numpys():
    """The online smoother's distinct node ids are np.unique's (values, order, dtype), for stencils of any shape."""
    from rapins_grav.estimation.fixed_lag import _unique

    rng = np.random.default_rng(8)
    for shape in ((0,), (1,), (2, 16), (13, 16), (5, 0), (40,)):
        ids = rng.integers(0, 30, shape)
        got, want = _unique(ids), np.unique(ids)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
