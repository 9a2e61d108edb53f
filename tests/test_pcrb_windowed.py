"""The spatial model's smoothing PCRB in windows (estimation.pcrb_windowed) against the whole system
(pcrb.pcrb_smoother_spatial): equal to rounding where no node is revisited, a measured difference where a line is
passed twice (the lost loop closure), no system longer than a window and no memory growing with the mission, and
dispatched by `SpatialMapError.bound_smoother` only above the windowed batch's threshold."""

from __future__ import annotations

import tracemalloc

import numpy as np

from rapins_grav.estimation import pcrb_windowed as pw
from rapins_grav.estimation import windows
from rapins_grav.estimation.batch import BATCH_WINDOW_H
from rapins_grav.estimation.map_error import model_of
from rapins_grav.estimation.pcrb import pcrb_smoother_spatial
from rapins_grav.estimation.pcrb_windowed import node_lives, pcrb_smoother_windowed

from test_windowed_batch import _spatial_problem  # noqa: E402


def _rows(p):
    """Rows at the (here: INS) track: the problem's linear rows with a map gradient on the position states, and the
    nodes' interpolation rows."""
    ids, hn, _ = model_of(p).node_rows_at(p.meas_lat_ins_rad, p.meas_lon_ins_rad)
    H = p.meas_linear.copy()
    H[:, 0] += 1e-3                                    # mGal/m: a 1 mGal/km gradient north, -2 east
    H[:, 1] -= 2e-3
    return H, ids, hn


def _var(cov):
    return np.einsum("kii->ki", cov)


def test_without_revisits_the_windowed_bound_is_the_whole_bound():
    """A line north (no node read twice more than a window apart): the forward/backward messages are exact for the
    linear system, and the nodes left out (no row reads them or a descendant) integrate out exactly; measured
    6e-7 relative (Cholesky in the whole system, QR in the messages), asserted 1e-5."""
    for seed in (1, 2):
        p = _spatial_problem(seed, K=360)
        H, ids, hn = _rows(p)
        whole = pcrb_smoother_spatial(p, H, ids, hn)
        win = pcrb_smoother_windowed(p, H, ids, hn, window_h=1.0)
        assert np.all(np.isfinite(win))
        assert np.max(np.abs(_var(win) / _var(whole) - 1.0)) < 1e-5
        hz = pcrb_smoother_windowed(p, H, ids, hn, window_h=1.0, states=[0, 1])
        assert np.array_equal(hz, win[:, :2, :2])


def test_a_revisit_loses_the_loop_closure_by_a_measured_amount():
    """The line there and back (the return 3 h later, 1 h windows): the nodes read on the way out are retired and
    created afresh on the way back, so the two passes' map errors are independent in the windowed bound. Measured:
    the horizontal sigma 0.982-1.076 of the whole bound's (two seeds), RMS 1.004-1.006; asserted: a difference above
    1 % somewhere (the approximation is there) and within -10 % .. +25 %."""
    for seed in (1, 2):
        p = _spatial_problem(seed, K=360, revisit=True)
        H, ids, hn = _rows(p)
        node, _, _ = node_lives(p.map_field, ids, p.meas_epoch, 61)
        assert node.size > np.unique(node).size                 # some nodes have two lives
        whole = pcrb_smoother_spatial(p, H, ids, hn, states=[0, 1])
        win = pcrb_smoother_windowed(p, H, ids, hn, window_h=1.0, states=[0, 1])
        r = np.sqrt(_var(win) / _var(whole))
        assert np.max(np.abs(r - 1.0)) > 0.01
        assert 0.9 < r.min() and r.max() < 1.25


def test_no_system_longer_than_a_window_and_memory_flat_in_length(monkeypatch):
    """Every GTSAM system the windowed bound builds spans at most one window and its boundary epoch; the peak of
    the Python allocations (numpy, tracemalloc: GTSAM's own are the window systems bounded above) grows from 6 h to
    12 h only by a few copies of the added rows' node ids (`node_lives`: measured 5.2 x their bytes; the peak is
    1.1 MB at 6 h), not by a window's system per window."""
    spans = []
    sub = pw.sub_problem

    def spy(q, a, e, *args, **kw):
        spans.append(e - a)
        return sub(q, a, e, *args, **kw)

    monkeypatch.setattr(pw, "sub_problem", spy)
    peaks, id_bytes = [], []
    for K in (360, 720):
        p = _spatial_problem(1, K=K)
        H, ids, hn = _rows(p)
        tracemalloc.start()
        out = pcrb_smoother_windowed(p, H, ids, hn, window_h=1.0, states=[0, 1])
        peaks.append(tracemalloc.get_traced_memory()[1] - out.nbytes)
        tracemalloc.stop()
        id_bytes.append(ids.nbytes)
    assert max(spans) <= 61 + 1
    assert peaks[1] - peaks[0] < 8 * (id_bytes[1] - id_bytes[0]), (peaks, id_bytes)


def test_dispatch_above_the_threshold_only():
    """`bound_smoother` keeps the whole system (bit for bit) on a mission up to WINDOWED_ABOVE windows and uses
    the windows above it."""
    assert windows.WINDOW_H == BATCH_WINDOW_H          # the bound's default window is the batch's
    p = _spatial_problem(1, K=360)                 # 6 h
    H, ids, hn = _rows(p)
    model = model_of(p)
    whole = pcrb_smoother_spatial(p, H, ids, hn, states=[0, 1])
    assert np.array_equal(model.bound_smoother(p, H, ids, hn, states=[0, 1]), whole)              # 24 h windows
    assert np.array_equal(model.bound_smoother(p, H, ids, hn, states=[0, 1], window_h=2.0), whole)  # 6 h <= 8 h
    win = model.bound_smoother(p, H, ids, hn, states=[0, 1], window_h=1.0)                         # 6 h > 4 h
    assert np.array_equal(win, pcrb_smoother_windowed(p, H, ids, hn, window_h=1.0, states=[0, 1]))
    assert not np.array_equal(win, whole)
