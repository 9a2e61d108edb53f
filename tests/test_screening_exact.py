"""The map screen's partial computations (gravity.screening): a prediction or a robust scale computed at a subset
of the nodes is the whole grid's, bit for bit, so the rounds after the first, which compute again only the nodes
whose windows hold a new flag, give the numbers of rounds computed over the whole grid."""

from __future__ import annotations

import numpy as np

from rapins_grav.gravity import screening


def _map(seed=3, ny=70, nx=90):
    """A smooth field with holes (a block and scattered nodes) and blunders, mGal."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:ny, 0:nx]
    v = 30.0 * np.sin(x / 7.0) * np.cos(y / 9.0) + 0.3 * rng.standard_normal((ny, nx))
    v[rng.random(v.shape) < 0.03] = np.nan
    v[10:18, 20:31] = np.nan
    v.flat[rng.integers(0, v.size, 40)] += rng.normal(0.0, 15.0, 40)
    return v


def test_prediction_at_nodes_is_the_whole_grids():
    """loo_prediction at every node (the gathered window sums) equals the whole-grid computation (correlate, the
    shared normal matrix of full windows) bit for bit, at the borders, holes and partial windows included."""
    v = _map()
    use = np.isfinite(v)
    pred, ok = screening.loo_prediction(v, use)
    at = np.nonzero(np.ones(v.shape, dtype=bool))
    p_at, ok_at = screening.loo_prediction(v, use, at=at)
    assert np.array_equal(ok_at, ok.ravel())
    assert np.array_equal(p_at, pred.ravel())
    assert (~ok).any() and ok.any()


def test_update_after_flags_is_the_whole_grids():
    """Excluding new nodes changes the prediction only within a window of them: the prediction computed again at
    the dilated flags equals the whole grid's with the new use mask everywhere, and so do the window medians
    updated at the dilated changes."""
    v = _map(seed=4)
    valid = np.isfinite(v)
    pred, ok = screening.loo_prediction(v, valid)
    new = np.zeros(v.shape, dtype=bool)
    new.flat[np.random.default_rng(1).choice(np.flatnonzero(valid), 25, replace=False)] = True
    use = valid & ~new
    at = np.nonzero(screening._dilate(new, 2 * screening.WINDOW + 1))
    pred[at], ok[at] = screening.loo_prediction(v, use, at=at)
    full_pred, full_ok = screening.loo_prediction(v, use)
    assert np.array_equal(ok, full_ok) and np.array_equal(pred, full_pred)
    a0 = np.abs(np.where(valid & ok, v - pred, np.nan))
    med = screening._window_median(a0)
    a1 = np.where(new, np.nan, a0)
    med1 = screening._median_update(a1, med, np.nonzero(new))
    assert np.array_equal(med1, screening._window_median(a1), equal_nan=True)
    assert not np.array_equal(med1, med, equal_nan=True)    # the update did change something


def test_screen_repeats_rounds_and_repairs():
    """On the holed map with 40 blunders the screen runs several rounds and flags most of the large blunders."""
    v = _map()
    s = screening.screen_map(v)
    assert s.rounds >= 2
    assert s.flagged.sum() >= 10
    assert np.all(s.repaired[~s.flagged & np.isfinite(v)] == v[~s.flagged & np.isfinite(v)])
