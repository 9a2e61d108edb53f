"""The numba kernel of `map_field.MapErrorField.interpolate`: the stencil's node ids, weights and weight gradients
at a few points in one compiled call (the online smoother evaluates 1-12 points per call, where numpy's per-call
overhead on tiny arrays dominates).

The kernel repeats the numpy expression of `map_field` operation for operation (the same products and quotients in
the same order, no fused multiply-add: numba without fastmath does not contract), so its results are the same bits;
the transcendental functions (the radii's sine, the cosine of latitude) stay in numpy and come in as arrays.
tests/test_map_field_kernel.py checks the equality on random points, points outside the nodes and non-finite ones.

Units: rad for lat/lon, m for the radii, 1/m for the weight gradients.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, fastmath=False, nogil=True)
def _kernel_weights(t, cubic, w, d):
    """The 1-D weights of the nodes at fraction t into w and d (4 for Catmull-Rom, 2 for linear), `_catmull_rom`'s
    and `_linear`'s expressions."""
    if cubic:
        t2 = t * t
        t3 = t * t * t
        w[0] = 0.5 * (-t3 + 2 * t2 - t)
        w[1] = 0.5 * (3 * t3 - 5 * t2 + 2)
        w[2] = 0.5 * (-3 * t3 + 4 * t2 + t)
        w[3] = 0.5 * (t3 - t2)
        d[0] = 0.5 * (-3 * t2 + 4 * t - 1)
        d[1] = 0.5 * (9 * t2 - 10 * t)
        d[2] = 0.5 * (-9 * t2 + 8 * t + 1)
        d[3] = 0.5 * (3 * t2 - 2 * t)
    else:
        w[0] = 1.0 - t
        w[1] = t
        d[0] = -1.0
        d[1] = 1.0


@numba.njit(cache=True, fastmath=False, nogil=True)
def stencil_kernel(lat, lon, lat0, lon0, dlat, dlon, cubic, index_grid, i_min, j_min, r_m, r_n, cos_lat,
                   ids, w, dn, de, inside):
    """The interpolation stencil at M points into the output arrays (`MapErrorField.interpolate`).

    Parameters
    ----------
    lat, lon : ndarray (M,)
        Positions, rad.
    lat0, lon0, dlat, dlon : float
        The grid's origin and spacing, rad.
    cubic : bool
        Catmull-Rom over 4 x 4 nodes (else bilinear over 2 x 2).
    index_grid : ndarray of int64
        (i - i_min, j - j_min) -> node id (-1: no node).
    i_min, j_min : int
    r_m, r_n, cos_lat : ndarray (M,)
        `earth.radii` and cos at `lat` (m, m, dimensionless).
    ids, w, dn, de : ndarray (M, S)
        Out: node ids, weights, their north and east gradients (1/m); 0 outside.
    inside : ndarray (M,) of bool
        Out: every stencil node present and the point finite.
    """
    n = 4 if cubic else 2
    first = -1 if cubic else 0
    ny, nx = index_grid.shape
    wu = np.empty(4)
    du = np.empty(4)
    wv = np.empty(4)
    dv = np.empty(4)
    for m in range(lat.shape[0]):
        u = (lat[m] - lat0) / dlat
        v = (lon[m] - lon0) / dlon
        ok = np.isfinite(u) and np.isfinite(v)
        if not ok:
            u = 0.0
            v = 0.0
        i = np.int64(np.floor(u))
        j = np.int64(np.floor(v))
        _kernel_weights(u - i, cubic, wu, du)
        _kernel_weights(v - j, cubic, wv, dv)
        for a in range(n):
            ii = i + first + a - i_min
            for b in range(n):
                jj = j + first + b - j_min
                if ii < 0 or ii >= ny or jj < 0 or jj >= nx or index_grid[ii, jj] < 0:
                    ok = False
        inside[m] = ok
        if not ok:
            for s in range(n * n):
                ids[m, s] = 0
                w[m, s] = 0.0
                dn[m, s] = 0.0
                de[m, s] = 0.0
            continue
        sn = dlat * r_m[m]
        se = dlon * r_n[m] * cos_lat[m]
        for a in range(n):
            ii = i + first + a - i_min
            for b in range(n):
                s = a * n + b
                ids[m, s] = index_grid[ii, j + first + b - j_min]
                w[m, s] = wu[a] * wv[b]
                dn[m, s] = (du[a] * wv[b]) / sn
                de[m, s] = (wu[a] * dv[b]) / se
