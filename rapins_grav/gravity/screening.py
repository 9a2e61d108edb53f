"""Blunder screening of a gravity map: nodes that their neighbours do not predict.

A map node off by a blunder (a bad survey line, a digitizing or gridding error) biases every measurement within the
bicubic stencil around it, and its gradients with them: the fusion sees a smooth, locally consistent bias, which a
per-measurement robust kernel cannot tell from a position error (docs/robustness.md). It is visible in the map
itself, though: a real anomaly field is smooth at the node spacing, a blunder is not.

Each node is predicted from the nodes around it (a least-squares quadratic surface over the 5 x 5 window, the node
itself left out; normalized convolution, so holes and excluded nodes are allowed). The leave-one-out residual is
scaled by a robust local scale (1.4826 x the median absolute residual over a 9 x 9 window), so rough areas
(seamounts, trench walls) get a threshold of their own. Nodes above `z_threshold` that are the largest in their 5 x 5
neighbourhood are flagged, excluded from their neighbours' predictions, and the screen repeats until no new node is
flagged. Within the window of an earlier flag a node qualifies only if its residual with every neighbour in use
(the first round's) is above the threshold too, so excluding a real sharp feature's peak (a seamount) cannot make
its flanks look like blunders one after another. A flagged node is moved towards its prediction by its posterior
probability of being a blunder (a two-component mixture fitted to the flagged residuals), and its posterior sigma
(mGal) is returned so the fusion can carry it as map error. Limits (docs/robustness.md): a map that does not oversample its field (a
rough field at 2' and coarser) hides blunders in its own signal; a real feature as sharp as 1-2 nodes (a seamount
on a 2-5' map) can be flagged like one, so the fusion skips the screen where `field_length_nodes` < MIN_LENGTH_NODES.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

WINDOW = 2                # prediction window half-width, nodes (5 x 5)
SCALE_WINDOW = 9          # robust-scale window, nodes
MAX_ROUNDS = 20
MAD_TO_SIGMA = 1.4826
MIN_LENGTH_NODES = 3.0    # the screen needs a map that oversamples its field: a length scale L (field_length_nodes)
                          # of at least 1.5 x the prediction window's half-width (docs/robustness.md: on the
                          # three areas L is above 3 at 1' and 2' and about 2 at 5', where the screen flattened
                          # real seamount peaks)
SCALE_FLOOR_MGAL = 0.05   # z x 0.05 = 0.2 mGal at z = 4: a fifth of a marine gravimeter's 1 mGal noise; smaller
                          # departures do not matter to the fusion (and grids are stored to 0.01-0.1 mGal)


@dataclass(frozen=True)
class Screening:
    """Result of `screen_map` on a (ny, nx) grid of values.

    Attributes
    ----------
    repaired : ndarray, shape (ny, nx)
        The map with its flagged nodes replaced by their prediction, mGal.
    flagged : ndarray of bool, shape (ny, nx)
        The blunder nodes.
    z : ndarray, shape (ny, nx)
        Leave-one-out residual over the local robust scale at the last round (at the flagged nodes: when flagged),
        dimensionless.
    fill_sigma_mgal : ndarray, shape (ny, nx)
        Prediction sigma at the flagged nodes, 0 elsewhere, mGal.
    rounds : int
        Rounds of flagging done.
    """

    repaired: np.ndarray       # the map with flagged nodes replaced by their prediction, mGal
    flagged: np.ndarray        # bool (ny, nx)
    z: np.ndarray              # leave-one-out residual / local scale at the last round (flagged: at flagging)
    fill_sigma_mgal: np.ndarray  # prediction sigma at the flagged nodes, 0 elsewhere, mGal
    rounds: int


def field_length_nodes(values: np.ndarray) -> float:
    """The map's length scale in nodes, L = MAD(values) / MAD(node-to-node differences), over the finite nodes.

    Standard deviation over gradient standard deviation, made robust, so blunders (a few percent of the nodes) barely
    move it. The screen needs L of at least MIN_LENGTH_NODES.

    Parameters
    ----------
    values : ndarray, shape (ny, nx)
        Node values, mGal (NaN: holes).

    Returns
    -------
    float
        L, nodes (infinite for a constant map).
    """
    v = np.asarray(values, dtype=float)
    mad = lambda a: float(np.median(np.abs(a - np.median(a)))) if a.size else 0.0   # noqa: E731
    dy, dx = np.diff(v, axis=0), np.diff(v, axis=1)
    g = np.sqrt(0.5 * (mad(dy[np.isfinite(dy)]) ** 2 + mad(dx[np.isfinite(dx)]) ** 2))
    return mad(v[np.isfinite(v)]) / g if g > 0 else float("inf")


def _monomials(r: int, degree: int):
    d = np.arange(-r, r + 1, dtype=float)
    dy, dx = np.meshgrid(d, d, indexing="ij")
    return np.stack([dx ** i * dy ** (n - i) for n in range(degree + 1) for i in range(n + 1)])  # (nb, 2r+1, 2r+1)


def loo_prediction(values: np.ndarray, use: np.ndarray, r: int = WINDOW, degree: int = 2, at=None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-out prediction of every node from the usable nodes of its window.

    A weighted least-squares polynomial in index coordinates (normalized convolution).

    Parameters
    ----------
    values : ndarray, shape (ny, nx)
        Node values, mGal.
    use : ndarray of bool, shape (ny, nx)
        Nodes that may serve as neighbours.
    r : int, optional
        Half-width of the (2r + 1)^2 window, nodes.
    degree : int, optional
        Degree of the local polynomial.
    at : tuple of two int ndarrays (rows, cols), shape (K,) each, optional
        Predict only these nodes: the same numbers, bit for bit, as the whole grid's at them (the window sums are
        accumulated in the order of `scipy.ndimage.correlate`), at a cost proportional to K.

    Returns
    -------
    prediction : ndarray, shape (ny, nx), or (K,) with `at`
        Predicted value of each node, mGal.
    ok : ndarray of bool, shape (ny, nx), or (K,) with `at`
        False where fewer than 10 neighbours are usable or the fit is singular.
    """
    phi = _monomials(r, degree)
    centre = np.zeros_like(phi[0])
    centre[r, r] = 1.0
    ring = 1.0 - centre
    m = use.astype(float)
    mv = m * np.where(use, values, 0.0)
    nb = phi.shape[0]
    if at is None:       # correlate: the kernel is indexed by offset
        b = np.stack([ndimage.correlate(mv, phi[i] * ring, mode="constant") for i in range(nb)], axis=-1)
        count = ndimage.correlate(m, ring, mode="constant")
        # the normal matrix (sums of m phi_i phi_j over the window) depends on the window's usable nodes only:
        # where they are all usable it is the same matrix, the same sums of the same terms, at every node
        whole = ndimage.minimum_filter(use, size=2 * r + 1, mode="constant", cval=False)
        A = np.broadcast_to(_normal_matrix(np.ones(phi[0].shape), phi, ring, np.zeros(1, np.intp),
                                           np.zeros(1, np.intp))[0], values.shape + (nb, nb)).copy()
        part = np.nonzero(~whole)
        A[part] = _normal_matrix(np.pad(m, r), phi, ring, *part)
    else:                # the same sums at the nodes `at` only, from the grids padded with zeros
        rows, cols = (np.asarray(i, dtype=np.intp) for i in at)
        pm, pmv = np.pad(m, r), np.pad(mv, r)
        A = _normal_matrix(pm, phi, ring, rows, cols)
        b = np.stack([_window_sum(pmv, phi[i] * ring, rows, cols) for i in range(nb)], axis=-1)
        count = _window_sum(pm, ring, rows, cols)
    ok = count >= max(10, 2 * nb)
    A[~ok] = np.eye(nb)
    b[~ok] = 0.0
    diag = np.arange(nb)
    A[..., diag, diag] += 1e-9 * np.trace(A, axis1=-2, axis2=-1)[..., None]   # ridge: degenerate layouts
    coef = np.linalg.solve(A, b[..., None])[..., 0]
    return coef[..., 0], ok


def _normal_matrix(padded_m: np.ndarray, phi: np.ndarray, ring: np.ndarray, rows: np.ndarray, cols: np.ndarray
                   ) -> np.ndarray:
    """(K, nb, nb) normal matrices sum m phi_i phi_j over the window (centre left out) at the given nodes, from the
    use mask m padded with zeros (`_window_sum`)."""
    nb = phi.shape[0]
    A = np.empty(rows.shape + (nb, nb))
    for i in range(nb):
        for j in range(i, nb):
            A[:, i, j] = A[:, j, i] = _window_sum(padded_m, phi[i] * phi[j] * ring, rows, cols)
    return A


def _window_sum(padded: np.ndarray, kernel: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """sum kernel[a, b] x padded[row + a, col + b] at the given nodes of the unpadded grid, accumulated from 0 over
    the kernel's non-zero entries in row-major order: what `ndimage.correlate(mode="constant")` computes there."""
    out = np.zeros(rows.shape)
    eps = np.finfo(float).eps
    for a in range(kernel.shape[0]):
        for b in range(kernel.shape[1]):
            w = kernel[a, b]
            if abs(w) > eps:
                out = out + padded[rows + a, cols + b] * w
    return out


def screen_map(values: np.ndarray, *, z_threshold: float = 4.0, r: int = WINDOW, degree: int = 2) -> Screening:
    """Flag and repair the blunder nodes of a regular grid: nodes their neighbours do not predict (module docstring).

    Parameters
    ----------
    values : ndarray, shape (ny, nx)
        Node values, mGal; NaN nodes are holes (neither flagged nor used as neighbours).
    z_threshold : float, optional
        A node whose leave-one-out residual exceeds this many local robust sigmas (and is a local peak) is flagged.
    r : int, optional
        Half-width of the prediction window, nodes.
    degree : int, optional
        Degree of the local polynomial that predicts a node from its window.

    Returns
    -------
    Screening
        The repaired map, the flags, the z-scores, the fill sigmas and the rounds.
    """
    values = np.asarray(values, dtype=float)
    valid = np.isfinite(values)
    flagged = np.zeros(values.shape, dtype=bool)
    z_at = np.zeros(values.shape)
    e_all = None                  # the first round's residuals: every neighbour in use
    rounds = 0
    new = None                    # the nodes flagged by the last round (None before the first)
    # after the first round only the nodes whose windows hold a newly flagged node change their prediction, and
    # only those within the robust-scale window of a changed residual their scale: they alone are computed again
    # (the same numbers as the whole grid's, at the cost of the flags)
    while rounds < MAX_ROUNDS:
        rounds += 1
        if new is None:
            pred, ok = loo_prediction(values, valid & ~flagged, r, degree)
            e = np.where(valid & ok, values - pred, np.nan)
            a = np.abs(np.where(flagged, np.nan, e))
            med = _window_median(a)
        else:
            at = np.nonzero(_dilate(new, 2 * r + 1))
            pred[at], ok[at] = loo_prediction(values, valid & ~flagged, r, degree, at=at)
            e[at] = np.where(valid[at] & ok[at], values[at] - pred[at], np.nan)
            a = np.abs(np.where(flagged, np.nan, e))
            med = _median_update(a, med, at)
        scale = np.maximum(_mad_scale(a, med), SCALE_FLOOR_MGAL)
        z = e / scale
        az = np.where(valid & ok & ~flagged, np.abs(z), 0.0)
        peak = az >= ndimage.maximum_filter(az, size=2 * r + 1, mode="constant")
        # a node near an earlier flag qualifies only if it is implausible with every neighbour in use as well:
        # excluding a real sharp feature's peak must not make its flanks look like blunders one after another
        if e_all is None:
            e_all = np.where(np.isfinite(e), e, 0.0)
        near = _dilate(flagged, 2 * r + 1)
        new = (az > z_threshold) & peak & ((np.abs(e_all) / scale > z_threshold) | ~near)
        if not new.any():
            break
        flagged |= new
        z_at[new] = z[new]
    # the prediction error of a replaced node: the local scale of the clean nodes' residuals at the last round
    # (the scale at flagging time still carries the blunders around it)
    clean = np.where(flagged, np.nan, e)
    if new.any():                 # the rounds ran out with new flags: their residuals leave the clean ones
        a = np.abs(clean)
        med = _median_update(a, med, np.nonzero(new))
        scale = np.maximum(_mad_scale(a, med), SCALE_FLOOR_MGAL)
    # (else the last round's scale is that of the clean nodes already: no flag was added after it)
    # ... or, where the field itself is poorly predicted (a seamount's peak, which the screen may flag), the RMS
    # residual of the clean nodes right around it
    have = np.isfinite(clean)
    k = np.ones((2 * WINDOW + 1, 2 * WINDOW + 1))
    n_near = ndimage.correlate(have.astype(float), k, mode="constant")
    ms_near = ndimage.correlate(np.where(have, clean, 0.0) ** 2, k, mode="constant") / np.maximum(n_near, 1.0)
    sig = np.maximum(scale, np.sqrt(ms_near))
    fix = flagged & ok & np.isfinite(e)
    repaired, fill = _soft_repair(values, e, sig, fix, int((valid & ok).sum()))
    flagged = fix                 # (a node whose window lost too many neighbours to the flags stays as it is)
    z_out = np.where(flagged, z_at, np.where(np.isfinite(z), z, 0.0))
    return Screening(repaired, flagged, z_out, fill, rounds)


def _soft_repair(values: np.ndarray, e: np.ndarray, sig: np.ndarray, fix: np.ndarray, n_predicted: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The repaired map and the fill sigmas (mGal) of the flagged nodes `fix`, from their leave-one-out residuals `e`
    and prediction sigmas `sig` (mGal) and the number of predicted nodes.

    Soft decision: a flagged node is a blunder with the posterior probability of a two-component mixture, residual
    ~ (1 - q) N(0, sig^2) + q N(0, sig^2 + B^2), q the flagged fraction and B^2 the flagged nodes' mean excess
    residual variance; the repaired value is the posterior mean v - P e and its sigma the posterior one,
    sqrt(P sig^2 + P (1 - P) e^2), so a real feature's node flagged by chance keeps part of its value and an honest
    sigma, and a blunder gets its prediction.
    """
    ef, sf = e[fix], sig[fix]
    repaired = values.copy()
    fill = np.zeros(values.shape)
    if ef.size:
        q = min(max(ef.size / max(n_predicted, 1), 1e-6), 0.5)
        b2 = max(float(np.mean(ef ** 2 - sf ** 2)), float(np.max(sf ** 2)))
        s1 = sf ** 2 + b2
        log_lr = 0.5 * np.log(sf ** 2 / s1) + 0.5 * ef ** 2 * (1.0 / sf ** 2 - 1.0 / s1)
        post = 1.0 / (1.0 + np.exp(-(log_lr + np.log(q / (1.0 - q)))))
        repaired[fix] = values[fix] - post * ef
        fill[fix] = np.sqrt(post * sf ** 2 + post * (1.0 - post) * ef ** 2)
    return repaired, fill


def _dilate(mask: np.ndarray, size: int) -> np.ndarray:
    """The nodes within a size x size window (size odd) of a True node of `mask`."""
    return ndimage.maximum_filter(mask, size=size, mode="constant")


def _median_update(a: np.ndarray, med: np.ndarray, changed) -> np.ndarray:
    """The window medians `med` of an earlier `a`, computed again at the nodes whose window holds a node of
    `changed` = (rows, cols), the only ones where `a` differs."""
    mask = np.zeros(a.shape, dtype=bool)
    mask[changed] = True
    at = np.nonzero(_dilate(mask, SCALE_WINDOW))
    med = med.copy()
    med[at] = _window_median(a, at=at)
    return med


def _mad_scale(a: np.ndarray, med: np.ndarray) -> np.ndarray:
    """1.4826 x the window medians `med` of `a` (`_window_median`), the global median of `a` where a window has no
    finite value."""
    finite = a[np.isfinite(a)]
    glob = float(np.median(finite)) if finite.size else 0.0
    return MAD_TO_SIGMA * np.where(np.isfinite(med), med, glob)


def _window_median(a: np.ndarray, size: int = SCALE_WINDOW, at=None, rows_per_chunk: int = 64) -> np.ndarray:
    """The median of the finite values of `a` over the size x size window of every node (NaN where there is none),
    or of the nodes `at` = (rows, cols) only (the same numbers: each window is sorted on its own)."""
    r = size // 2
    pad = np.pad(np.where(np.isfinite(a), a, np.inf), r, mode="constant", constant_values=np.inf)
    if at is not None:
        rows, cols = (np.asarray(i, dtype=np.intp) for i in at)
        d = np.arange(size)
        blk = pad[(rows[:, None] + d)[:, :, None], (cols[:, None] + d)[:, None, :]].reshape(rows.size, size * size)
        return _sorted_median(np.sort(blk, axis=-1))
    win = np.lib.stride_tricks.sliding_window_view(pad, (size, size))      # (ny, nx, size, size), a view
    med = np.empty(a.shape)
    for i0 in range(0, a.shape[0], rows_per_chunk):
        blk = np.sort(win[i0:i0 + rows_per_chunk].reshape(-1, size * size), axis=-1)   # inf (NaN) last
        med[i0:i0 + rows_per_chunk] = _sorted_median(blk).reshape(-1, a.shape[1])
    return med


def _sorted_median(blk: np.ndarray) -> np.ndarray:
    """Median of the finite entries of each row of `blk`, sorted with its non-finite entries (inf) last; NaN for a
    row without any."""
    n = np.sum(np.isfinite(blk), axis=-1)
    lo = blk[np.arange(blk.shape[0]), np.maximum((n - 1) // 2, 0)]
    hi = blk[np.arange(blk.shape[0]), np.maximum(n // 2, 0)]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


READ_SCALE_WINDOW = 15         # readings each side of the robust scale (+-7.5 min at 30 s)
READ_SCALE_FLOOR_MGAL = 0.02   # well below the processed series' prediction residual (~0.15 mGal on the 3 areas)
# two-point predictions of reading i, exact for a straight line: (offset, weight) pairs. An outlier at i + k
# corrupts only the predictions that use it (at most 3 of 7), so their median is not pulled by one neighbour
PREDICTORS = (((-1, 0.5), (1, 0.5)), ((-2, 0.5), (2, 0.5)), ((-3, 0.5), (3, 0.5)), ((-1, 2.0), (-2, -1.0)),
              ((1, 2.0), (2, -1.0)), ((-2, 1 / 3), (1, 2 / 3)), ((-1, 2 / 3), (2, 1 / 3)))


def _median_prediction_residual(v: np.ndarray, flagged: np.ndarray) -> np.ndarray:
    m = v.size
    xp = np.pad(np.where(flagged, np.nan, v), 3, constant_values=np.nan)
    preds = np.stack([sum(w * xp[3 + o:3 + o + m] for o, w in p) for p in PREDICTORS])
    with warnings.catch_warnings():   # all predictions missing (a run of flags): NaN, handled by the caller
        warnings.simplefilter("ignore", RuntimeWarning)
        return v - np.nanmedian(preds, axis=0)


def screen_readings(values: np.ndarray, *, z_threshold: float = 5.0, max_rounds: int = 5) -> np.ndarray:
    """Isolated bad readings in a processed gravimeter series, equally spaced in time.

    The processed output is low-passed (the gravimeter's filter spans several samples), so neither the field along
    the track nor the sensor noise makes a reading differ from what its neighbours predict by more than a few tenths
    of a mGal. Each reading is predicted by the median of seven two-point predictions from its neighbours within +-3
    readings (PREDICTORS: robust to a bad neighbour, unlike a least-squares fit, which spreads one bad reading into the
    residuals of all its neighbours); the residual is scaled by 1.4826 x the median |residual| over
    +-READ_SCALE_WINDOW readings (floored at READ_SCALE_FLOOR_MGAL) and readings above `z_threshold` are flagged and
    dropped from the predictions; the test repeats, and at the end each flagged reading is tested again against its
    unflagged neighbours only and readmitted if it passes. A spike of the raw sensor is spread by the filter over
    minutes and is not what this finds (the fusion's robust kernel handles it).

    Parameters
    ----------
    values : ndarray, shape (M,)
        Processed readings, mGal.
    z_threshold : float, optional
        Flag above this many robust sigmas.
    max_rounds : int, optional
        Rounds of flagging at most.

    Returns
    -------
    ndarray of bool, shape (M,)
        True at the bad readings (and at the non-finite ones).
    """
    v = np.asarray(values, dtype=float)
    flagged = ~np.isfinite(v)
    if v.size < 7:
        return flagged
    r = READ_SCALE_WINDOW
    scale = np.full(v.shape, READ_SCALE_FLOOR_MGAL)
    for _ in range(max_rounds):
        e = np.where(flagged, np.nan, _median_prediction_residual(v, flagged))
        win = np.lib.stride_tricks.sliding_window_view(np.pad(np.abs(e), r, constant_values=np.nan), 2 * r + 1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            s = MAD_TO_SIGMA * np.nanmedian(win, axis=1)
        scale = np.maximum(np.where(np.isfinite(s), s, READ_SCALE_FLOOR_MGAL), READ_SCALE_FLOOR_MGAL)
        new = np.isfinite(e) & (np.abs(e) > z_threshold * scale)
        if not new.any():
            break
        flagged |= new
    e = _median_prediction_residual(v, flagged)
    back = flagged & np.isfinite(v) & np.isfinite(e) & (np.abs(e) <= z_threshold * scale)
    return flagged & ~back
