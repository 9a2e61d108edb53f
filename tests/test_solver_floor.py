"""The smoothers' shortcuts near GTSAM's floor give the numbers of the straightforward computation, bit for bit:
the transitions whitened a chunk at a time and the epoch's stencil interpolated once."""

from __future__ import annotations

import numpy as np

from rapins_grav.estimation.fixed_lag_rows import StencilAt, Subset
from rapins_grav.estimation.graph import Normalized
from rapins_grav.estimation.problem import whitening
from test_fusion_core import make_case
from test_map_field import _revisit_problem


def test_transitions_by_chunk_are_those_of_one_epoch_at_a_time_in_any_order():
    """Normalized.epoch(k) in a chunk of EPOCH_CHUNK epochs (one batched eigh) is the same bits as the epoch's own
    transition, noise and whitening, whichever order the epochs are asked in (across chunk boundaries, backwards),
    and the rows of the whole arrays once they exist."""
    prob = make_case(np.random.default_rng(5), K=2 * Normalized.EPOCH_CHUNK + 9)[0]
    nz = Normalized(prob)
    s = nz.s
    order = list(range(prob.n_epochs - 1)) + list(np.random.default_rng(1).permutation(prob.n_epochs - 1))
    for k in order:
        phi = prob.transition[k] * s[None, :] / s[:, None]
        q = prob.process_cov[k] / (s[:, None] * s[None, :])
        got = nz.epoch(int(k))
        assert all(np.array_equal(a, b) for a, b in zip(got, (phi, q, whitening(q))))
    whole = Normalized(prob)
    for k in (0, prob.n_epochs - 2):
        assert all(np.array_equal(a, b) for a, b in zip(whole.epoch(k), (whole.phi[k], whole.q[k], whole.wq[k])))


def test_the_stencil_kept_for_the_rows_is_the_fields_interpolation():
    """A measurement subset's stencil is the field's interpolation at its node reference; the rows' evaluation
    there gets those same arrays back, and anywhere else the field's own interpolation."""
    prob, _, _, field = _revisit_problem(2, spatial=True)
    js = np.arange(10, 13)
    sub = Subset(prob, js, np.zeros((js.size, prob.n_states)))
    ref = sub.node_ref
    want = field.interpolate(ref[:, 0], ref[:, 1])
    ids = sub.stencil(None)
    assert isinstance(sub.map_field, StencilAt) and np.array_equal(ids, want[0].ravel())
    again = sub.map_field.interpolate(ref[:, 0].copy(), ref[:, 1].copy())
    assert all(a is b for a, b in zip(again, sub.map_field._stencil))
    assert all(np.array_equal(a, b) for a, b in zip(again, want))
    other = sub.map_field.interpolate(ref[:, 0] + 1e-5, ref[:, 1])
    assert all(np.array_equal(a, b) for a, b in zip(other, field.interpolate(ref[:, 0] + 1e-5, ref[:, 1])))
    assert sub.map_field.n_nodes == field.n_nodes
