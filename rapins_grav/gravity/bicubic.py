"""The numba kernel of `gravity.interp.MapSampler`: bicubic convolution (Keys 1981, a = -1/2, tensor-product
Catmull-Rom) at fractional node indices, with its derivatives, and the ghost nodes it reads beyond the grid's edges.

The scheme and its properties are in `gravity.interp`'s docstring. `bicubic` is compiled with numba (cached on
disk, single-threaded, releases the GIL); `pad` prepares the grid it reads.
"""

from __future__ import annotations

import math

import numba
import numpy as np

EDGE_TOL = 1e-9  # fraction of a cell by which a query may fall outside the edge and still count as on it


@numba.njit(cache=True, fastmath=False, nogil=True)
def _weights(t):
    """Catmull-Rom weights for nodes i-1, i, i+1, i+2 at fraction t in [0, 1], and their t-derivatives."""
    t2 = t * t
    t3 = t2 * t
    w0 = 0.5 * (-t3 + 2.0 * t2 - t)
    w1 = 0.5 * (3.0 * t3 - 5.0 * t2 + 2.0)
    w2 = 0.5 * (-3.0 * t3 + 4.0 * t2 + t)
    w3 = 0.5 * (t3 - t2)
    d0 = 0.5 * (-3.0 * t2 + 4.0 * t - 1.0)
    d1 = 0.5 * (9.0 * t2 - 10.0 * t)
    d2 = 0.5 * (-9.0 * t2 + 8.0 * t + 1.0)
    d3 = 0.5 * (3.0 * t2 - 2.0 * t)
    return w0, w1, w2, w3, d0, d1, d2, d3


@numba.njit(cache=True, nogil=True)
def _point(grid, uk, vk, nu, nv, periodic):
    """The interpolant at one fractional node index (uk, vk): (value, d/du, d/dv, valid); NaN and False outside."""
    ok = True
    if not (uk >= -EDGE_TOL and uk <= nu - 1 + EDGE_TOL):
        ok = False
    if periodic:
        if not (vk >= -EDGE_TOL and vk < nv + EDGE_TOL):
            ok = False
    elif not (vk >= -EDGE_TOL and vk <= nv - 1 + EDGE_TOL):
        ok = False
    if not ok:
        return np.nan, np.nan, np.nan, False
    i = int(np.floor(uk))
    if i > nu - 2:
        i = nu - 2
    if i < 0:
        i = 0
    j = int(np.floor(vk))
    jmax = nv - 1 if periodic else nv - 2
    if j > jmax:
        j = jmax
    if j < 0:
        j = 0
    tu = uk - i
    tv = vk - j
    a0, a1, a2, a3, da0, da1, da2, da3 = _weights(tu)
    b0, b1, b2, b3, db0, db1, db2, db3 = _weights(tv)
    f = 0.0
    fu = 0.0
    fv = 0.0
    for r in range(4):
        if r == 0:
            wa = a0
            dwa = da0
        elif r == 1:
            wa = a1
            dwa = da1
        elif r == 2:
            wa = a2
            dwa = da2
        else:
            wa = a3
            dwa = da3
        row = i + 1 + r  # padded row of node i - 1 + r
        g0 = grid[row, j + 1]
        g1 = grid[row, j + 2]
        g2 = grid[row, j + 3]
        g3 = grid[row, j + 4]
        s = b0 * g0 + b1 * g1 + b2 * g2 + b3 * g3
        ds = db0 * g0 + db1 * g1 + db2 * g2 + db3 * g3
        f += wa * s
        fu += dwa * s
        fv += wa * ds
    return f, fu, fv, not np.isnan(f)


@numba.njit(cache=True, nogil=True)
def bicubic(grid, u, v, nu, nv, periodic, out_f, out_fu, out_fv, out_ok):
    """Evaluate the interpolant at fractional node indices, into the output arrays.

    Parameters
    ----------
    grid : ndarray, shape (nu + 4, nv + 4)
        Node values (grid units, mGal) padded by `pad`: node (i, j) of the original grid is grid[i + 2, j + 2].
    u, v : ndarray, shape (n,)
        Fractional node indices along the rows (latitude) and the columns (longitude).
    nu, nv, periodic : int, int, bool
        Node counts of the original grid; its columns wrap around (360 degrees of longitude).
    out_f, out_fu, out_fv, out_ok : ndarray, shape (n,)
        Written: the value (grid units), d/du, d/dv (grid units per index step; NaN outside) and the validity.
    """
    for k in range(u.shape[0]):
        out_f[k], out_fu[k], out_fv[k], out_ok[k] = _point(grid, u[k], v[k], nu, nv, periodic)


@numba.njit(cache=True, nogil=True)
def _mod(a, b):
    """numpy's float remainder a mod b (`np.mod`: fmod, then the sign of b), the same bits."""
    mod = np.fmod(a, b)
    if b == 0.0:
        return mod
    if mod != 0.0:
        if (b < 0.0) != (mod < 0.0):
            mod += b
    else:
        mod = math.copysign(0.0, b)
    return mod


@numba.njit(cache=True, nogil=True)
def bicubic_geo(grid, lat_rad, lon_rad, lat0_deg, dlat_deg, lon0_deg, dlon_deg, nu, nv, periodic,
                out_f, out_fu, out_fv, out_ok, out_lat):
    """`bicubic` at geodetic positions: the node indices of `interp.MapSampler` computed here, operation for
    operation as its numpy expressions (degrees, the offset from the first node, the longitude mod 360 with the edge
    tolerance), in one compiled call.

    Parameters
    ----------
    grid : ndarray, shape (nu + 4, nv + 4)
        Node values padded by `pad` (grid units, mGal).
    lat_rad, lon_rad : ndarray, shape (n,)
        Geodetic latitude and longitude, rad.
    lat0_deg, dlat_deg, lon0_deg, dlon_deg : float
        The first node and the node spacing, degrees.
    nu, nv, periodic : int, int, bool
        As in `bicubic`.
    out_f, out_fu, out_fv, out_ok : ndarray, shape (n,)
        Written as by `bicubic`.
    out_lat : ndarray, shape (n,)
        Written: the latitude back in radians from its degrees (rad), where the gradient's radii are taken.

    Returns
    -------
    int
        The first point whose |latitude| exceeds pi/2 (then nothing is written), -1 if none.
    """
    n = lat_rad.shape[0]
    lim = 0.5 * np.pi * (1 + 1e-12)
    for k in range(n):
        if abs(lat_rad[k]) > lim:
            return k
    to_deg = 180.0 / np.pi
    to_rad = np.pi / 180.0
    tol = EDGE_TOL * dlon_deg
    for k in range(n):
        lat_deg = lat_rad[k] * to_deg
        u = (lat_deg - lat0_deg) / dlat_deg
        v = (_mod(lon_rad[k] * to_deg - lon0_deg + tol, 360.0) - tol) / dlon_deg
        out_f[k], out_fu[k], out_fv[k], out_ok[k] = _point(grid, u, v, nu, nv, periodic)
        out_lat[k] = lat_deg * to_rad
    return -1


@numba.njit(cache=True, nogil=True)
def _axis_weights(x, n_last, upper_open, cell_max):
    """Per fractional index x (K, M) along one axis: the Catmull-Rom weights (K, M, 4), the cell (clamped to
    cell_max) and whether x is on the grid (-EDGE_TOL <= x <= n_last + EDGE_TOL, or < with `upper_open`), computed
    as `bicubic` computes them."""
    nk, m_pts = x.shape
    w = np.empty((nk, m_pts, 4))
    cell = np.empty((nk, m_pts), dtype=np.int64)
    ok = np.empty((nk, m_pts), dtype=np.bool_)
    for k in range(nk):
        for m in range(m_pts):
            xk = x[k, m]
            if upper_open:
                ok[k, m] = xk >= -EDGE_TOL and xk < n_last + EDGE_TOL
            else:
                ok[k, m] = xk >= -EDGE_TOL and xk <= n_last + EDGE_TOL
            i = int(np.floor(xk))
            if i > cell_max:
                i = cell_max
            if i < 0:
                i = 0
            cell[k, m] = i
            w0, w1, w2, w3, _, _, _, _ = _weights(xk - i)
            w[k, m, 0], w[k, m, 1], w[k, m, 2], w[k, m, 3] = w0, w1, w2, w3
    return w, cell, ok


@numba.njit(cache=True, nogil=True)
def bicubic_outer(grid, u, v, nu, nv, periodic, out_f, out_ok):
    """The interpolant's value (no derivatives) at every pairing of a row index u[a, m] with a column index v[b, m].

    The same arithmetic as `bicubic`, so the same values to the last bit, for the (A, B, M) points of a
    tensor-product set (e.g. a grid of offsets of M points, whose latitude depends only on the north offset a and
    whose longitude only on the east offset b): the weights of each row and column are computed once.

    Parameters
    ----------
    grid : ndarray, shape (nu + 4, nv + 4)
        Node values padded by `pad` (grid units, mGal).
    u : ndarray, shape (A, M)
        Fractional row (latitude) indices.
    v : ndarray, shape (B, M)
        Fractional column (longitude) indices.
    nu, nv, periodic : int, int, bool
        As in `bicubic`.
    out_f, out_ok : ndarray, shape (A, B, M)
        Written: the value (grid units; NaN outside) and the validity.
    """
    na, m_pts = u.shape
    nb = v.shape[0]
    wa, ia, oka = _axis_weights(u, nu - 1, False, nu - 2)
    if periodic:
        wb, jb, okb = _axis_weights(v, nv, True, nv - 1)
    else:
        wb, jb, okb = _axis_weights(v, nv - 1, False, nv - 2)
    for a in range(na):
        for b in range(nb):
            for m in range(m_pts):
                if not (oka[a, m] and okb[b, m]):
                    out_f[a, b, m] = np.nan
                    out_ok[a, b, m] = False
                    continue
                i = ia[a, m]
                j = jb[b, m]
                b0, b1, b2, b3 = wb[b, m, 0], wb[b, m, 1], wb[b, m, 2], wb[b, m, 3]
                f = 0.0
                for r in range(4):
                    row = i + 1 + r
                    s = b0 * grid[row, j + 1] + b1 * grid[row, j + 2] + b2 * grid[row, j + 3] + b3 * grid[row, j + 4]
                    f += wa[a, m, r] * s
                out_f[a, b, m] = f
                out_ok[a, b, m] = not np.isnan(f)

def pad(values: np.ndarray, periodic: bool) -> np.ndarray:
    """The node values with 2 ghost nodes on each side, as `bicubic` reads them.

    Parameters
    ----------
    values : ndarray, shape (ny, nx)
        Node values (grid units, mGal), rows along latitude.
    periodic : bool
        The columns wrap around: the ghost columns are the other edge's columns, not extrapolated.

    Returns
    -------
    ndarray, shape (ny + 4, nx + 4)
        C-contiguous float64 copy; ghost nodes by Keys' quadratic extrapolation f[-1] = 3 f[0] - 3 f[1] + f[2]
        (applied twice), or wrap-around in a periodic longitude.
    """
    z = np.asarray(values, dtype=np.float64)
    ny, nx = z.shape
    out = np.empty((ny + 4, nx + 4))
    out[2:-2, 2:-2] = z
    if periodic:
        out[2:-2, :2] = z[:, -2:]
        out[2:-2, -2:] = z[:, :2]
    else:
        out[2:-2, 1] = 3 * z[:, 0] - 3 * z[:, 1] + z[:, 2]
        out[2:-2, 0] = 3 * out[2:-2, 1] - 3 * z[:, 0] + z[:, 1]
        out[2:-2, -2] = 3 * z[:, -1] - 3 * z[:, -2] + z[:, -3]
        out[2:-2, -1] = 3 * out[2:-2, -2] - 3 * z[:, -1] + z[:, -2]
    out[1, :] = 3 * out[2, :] - 3 * out[3, :] + out[4, :]
    out[0, :] = 3 * out[1, :] - 3 * out[2, :] + out[3, :]
    out[-2, :] = 3 * out[-3, :] - 3 * out[-4, :] + out[-5, :]
    out[-1, :] = 3 * out[-2, :] - 3 * out[-3, :] + out[-4, :]
    return np.ascontiguousarray(out)
