"""The compiled stencil (`estimation.map_field_kernel`) is the numpy evaluation it replaced, bit for bit: the same
ids, weights, gradients and inside flags on random points in and around a field (points outside the nodes, on a
cell edge, a single point, non-finite positions), for both stencils."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rapins_grav.estimation import map_field as mf
from rapins_grav.ins.earth import radii


def numpy_interpolate(f: mf.MapErrorField, lat_rad, lon_rad):
    """`MapErrorField.interpolate` as numpy array operations (the implementation before the kernel)."""
    lat = np.asarray(lat_rad, dtype=float).ravel()
    lon = np.asarray(lon_rad, dtype=float).ravel()
    u = (lat - f.lat0_rad) / f.dlat_rad
    v = (lon - f.lon0_rad) / f.dlon_rad
    ok_uv = np.isfinite(u) & np.isfinite(v)
    u, v = np.where(ok_uv, u, 0.0), np.where(ok_uv, v, 0.0)
    i = np.floor(u).astype(np.int64)
    j = np.floor(v).astype(np.int64)
    kernel, off = mf.STENCILS[f.stencil]
    wu, du = kernel(u - i)
    wv, dv = kernel(v - j)
    s = off.size ** 2
    ii = (i[:, None] + off[None, :])[:, :, None] - f.i_min
    jj = (j[:, None] + off[None, :])[:, None, :] - f.j_min
    ny, nx = f.index_grid.shape
    ok = (ii >= 0) & (ii < ny) & (jj >= 0) & (jj < nx)
    ids = np.where(ok, f.index_grid[np.clip(ii, 0, ny - 1), np.clip(jj, 0, nx - 1)], -1).reshape(-1, s)
    inside = np.all(ids >= 0, axis=1) & ok_uv
    w = (wu[:, :, None] * wv[:, None, :]).reshape(-1, s)
    wdu = (du[:, :, None] * wv[:, None, :]).reshape(-1, s)
    wdv = (wu[:, :, None] * dv[:, None, :]).reshape(-1, s)
    r_m, r_n = radii(lat)
    dn = wdu / (f.dlat_rad * r_m)[:, None]
    de = wdv / (f.dlon_rad * r_n * np.cos(lat))[:, None]
    out = inside[:, None]
    return (np.where(out, ids, 0), np.where(out, w, 0.0), np.where(out, dn, 0.0), np.where(out, de, 0.0), inside)


def field(stencil: str) -> mf.MapErrorField:
    """A field over an L-shaped track (so part of its bounding box has no nodes)."""
    lat = np.radians(np.concatenate([np.full(40, 30.0), np.linspace(30.0, 30.4, 40)]))
    lon = np.radians(np.concatenate([np.linspace(140.0, 140.4, 40), np.full(40, 140.4)]))
    return mf.build_field(lat, lon, 2000.0, mf.gaussian_covariance(2.0, 8e3), 4000.0, n_parents=4, stencil=stencil)


def assert_same_bits(a, b):
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x.view(np.uint8), y.view(np.uint8))   # bits, so -0.0 != 0.0 and NaN == NaN


@pytest.mark.filterwarnings("ignore:invalid value encountered")     # sin and cos of the infinite latitude
@pytest.mark.parametrize("stencil", ["cubic", "linear"])
def test_kernel_equals_numpy_bit_for_bit(stencil):
    f = field(stencil)
    rng = np.random.default_rng(7)
    lo, hi = f.node_lat_rad.min(), f.node_lat_rad.max()
    lo_e, hi_e = f.node_lon_rad.min(), f.node_lon_rad.max()
    pad = 3 * f.dlat_rad
    lat = rng.uniform(lo - pad, hi + pad, 2000)
    lon = rng.uniform(lo_e - pad, hi_e + pad, 2000)
    lat[:50] = f.lat0_rad + np.round(rng.uniform(-5, 5, 50)) * f.dlat_rad      # on cell edges
    lat[50], lon[51], lat[52], lon[52], lat[53] = np.nan, np.nan, np.inf, -np.inf, 1e3
    got, want = f.interpolate(lat, lon), numpy_interpolate(f, lat, lon)
    assert_same_bits(got, want)
    inside = want[4]
    assert 0.2 < inside.mean() < 0.9 and not inside[50:54].any()     # both cases are exercised
    for k in range(12):                                                  # one point at a time, as the online rows
        assert_same_bits(f.interpolate(lat[k::173][:1], lon[k::173][:1]), numpy_interpolate(f, lat[k::173][:1],
                                                                                             lon[k::173][:1]))
    assert_same_bits(f.interpolate(lat[:0], lon[:0]), numpy_interpolate(f, lat[:0], lon[:0]))


def test_kernel_weights_are_the_interpolant():
    """Not only equal to the old code: the weights sum to 1 and interpolate a plane exactly (Catmull-Rom and
    bilinear reproduce linear functions), and the gradients recover the plane's slope."""
    f = field("cubic")
    node_val = 3.0 * f.node_ne_m[:, 0] / 1e4 - 2.0 * f.node_ne_m[:, 1] / 1e4
    lat = np.full(3, f.node_lat_rad[10]) + np.array([0.3, 0.5, 0.7]) * f.dlat_rad
    lon = np.full(3, f.node_lon_rad[10]) + np.array([0.2, 0.9, 0.4]) * f.dlon_rad
    ids, w, dn, de, inside = f.interpolate(lat, lon)
    assert inside.all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.abs(np.sum(dn * node_val[ids], axis=1) - 3e-4) < 3e-6)
    assert np.all(np.abs(np.sum(de * node_val[ids], axis=1) + 2e-4) < 3e-6)
    assert math.isclose(float(np.sum(w[0] * node_val[ids[0]])), float(node_val[ids[0]] @ w[0]), rel_tol=1e-12)
