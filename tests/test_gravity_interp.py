"""MapSampler: exactness, analytic gradients, C1 continuity, coverage errors, longitude conventions, speed."""

import math

import numpy as np
import pytest
import xarray as xr

from rapins_grav.ins.earth import radii
from rapins_grav.errors import InputError
from rapins_grav.gravity.interp import MapSampler, benchmark_interp

LAT = np.linspace(20.0, 21.0, 31)     # 2' nodes
LON = np.linspace(130.0, 131.5, 46)


def grid(f, lat=LAT, lon=LON):
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    return xr.DataArray(f(la, lo), dims=("lat", "lon"), coords={"lat": lat, "lon": lon}, attrs={"units": "mGal"})


def quad(la, lo):
    """Biquadratic in (lat, lon) degrees: the scheme reproduces it exactly."""
    y, x = la - 20.5, lo - 130.7
    return 3.0 + 10 * y - 7 * x + 25 * x * y + 40 * y**2 - 30 * x**2 + 90 * x**2 * y**2


def quad_grad(la, lo):
    """(d/dlat, d/dlon) of `quad`, per degree."""
    y, x = la - 20.5, lo - 130.7
    return 10 + 25 * x + 80 * y + 180 * x**2 * y, -7 + 25 * y - 60 * x + 180 * x * y**2


def per_metre(d_dlat_deg, d_dlon_deg, lat_deg):
    r_m, r_n = radii(np.radians(lat_deg))
    return d_dlat_deg / (math.radians(1) * r_m), d_dlon_deg / (math.radians(1) * r_n * np.cos(np.radians(lat_deg)))


def rand_points(n, rng, lat=LAT, lon=LON):
    return rng.uniform(lat[0], lat[-1], n), rng.uniform(lon[0], lon[-1], n)


def test_exact_on_biquadratic_including_edge_cells():
    s = MapSampler.from_dataarray(grid(quad))
    rng = np.random.default_rng(1)
    la, lo = rand_points(5000, rng)
    # also the edge cells and the corners, where the ghost nodes are used
    la = np.concatenate([la, [LAT[0], LAT[-1], LAT[0], LAT[-1], 20.001, 20.999]])
    lo = np.concatenate([lo, [LON[0], LON[-1], LON[-1], LON[0], 131.499, 130.001]])
    v, dn, de = s.sample(np.radians(la), np.radians(lo))
    scale = np.abs(quad(la, lo)).max()
    assert np.max(np.abs(v - quad(la, lo))) < 1e-10 * scale
    gn, ge = per_metre(*quad_grad(la, lo), la)
    assert np.max(np.abs(dn - gn)) < 1e-9 * np.abs(gn).max()
    assert np.max(np.abs(de - ge)) < 1e-9 * np.abs(ge).max()


def test_gradient_is_derivative_of_interpolant_finite_differences():
    rng = np.random.default_rng(2)
    da = grid(lambda la, lo: rng.normal(0, 30, la.shape))
    s = MapSampler.from_dataarray(da)
    la, lo = rand_points(2000, rng, lat=LAT[1:-1], lon=LON[1:-1])
    la_r, lo_r = np.radians(la), np.radians(lo)
    _, dn, de = s.sample(la_r, lo_r)
    h = 1e-7  # rad, about 0.6 m: far below a cell (3.7 km), far above round-off
    r_m, r_n = radii(la_r)
    fd_n = (s.sample(la_r + h, lo_r)[0] - s.sample(la_r - h, lo_r)[0]) / (2 * h * r_m)
    fd_e = (s.sample(la_r, lo_r + h)[0] - s.sample(la_r, lo_r - h)[0]) / (2 * h * r_n * np.cos(la_r))
    # the 2nd derivative of the interpolant is bounded (~ 30 mGal / cell^2), so the FD error is ~1e-9 mGal/m
    # except where the stencil straddles a cell edge (a jump of f'' gives an O(h) error: still ~1e-9 mGal/m)
    assert np.max(np.abs(fd_n - dn)) < 1e-6 * np.abs(dn).max()
    assert np.max(np.abs(fd_e - de)) < 1e-6 * np.abs(de).max()


def test_gradient_of_smooth_function_converges_to_analytic():
    # f = A sin(2 pi lat / 0.2 deg) cos(2 pi lon / 0.3 deg): wavelength 10 and 15 cells of 1.2' .. 2'
    A = 50.0
    def f(la, lo):
        return A * np.sin(2 * np.pi * la / 0.2) * np.cos(2 * np.pi * lo / 0.3)
    def g(la, lo):
        return (A * 2 * np.pi / 0.2 * np.cos(2 * np.pi * la / 0.2) * np.cos(2 * np.pi * lo / 0.3),
                -A * 2 * np.pi / 0.3 * np.sin(2 * np.pi * la / 0.2) * np.sin(2 * np.pi * lo / 0.3))
    rng = np.random.default_rng(3)
    errs = []
    for n in (61, 121):   # halve the spacing: the O(h^2) gradient error drops by ~4
        lat = np.linspace(20.0, 21.0, n)
        lon = np.linspace(130.0, 131.0, n)
        s = MapSampler.from_dataarray(grid(f, lat, lon))
        la, lo = rand_points(4000, rng, lat, lon)
        v, dn, de = s.sample(np.radians(la), np.radians(lo))
        gn, ge = per_metre(*g(la, lo), la)
        gmax = max(np.abs(gn).max(), np.abs(ge).max())
        errs.append(max(np.abs(dn - gn).max(), np.abs(de - ge).max()) / gmax)
        assert np.abs(v - f(la, lo)).max() < 0.02 * A
    print("gradient rel. errors", errs)
    assert errs[0] < 0.10          # 12-18 nodes per wavelength: gradient within 10 % (max over the grid)
    assert errs[1] < errs[0] / 3.0  # O(h^2): ratio -> 4 (first order would give 2)


def test_c1_continuity_across_cell_edges():
    rng = np.random.default_rng(4)
    s = MapSampler.from_dataarray(grid(lambda la, lo: rng.normal(0, 30, la.shape)))
    eps = 1e-9  # deg
    # crossing latitude nodes (constant-lat cell edges) at random longitudes, and longitude nodes likewise
    lo = rng.uniform(LON[0], LON[-1], LAT.size - 2)
    la = LAT[1:-1]
    a = s.sample(np.radians(la - eps), np.radians(lo))
    b = s.sample(np.radians(la + eps), np.radians(lo))
    for x, y in zip(a, b):
        assert np.max(np.abs(x - y)) < 1e-6 * np.abs(x).max()
    la2 = rng.uniform(LAT[0], LAT[-1], LON.size - 2)
    lo2 = LON[1:-1]
    a = s.sample(np.radians(la2), np.radians(lo2 - eps))
    b = s.sample(np.radians(la2), np.radians(lo2 + eps))
    for x, y in zip(a, b):
        assert np.max(np.abs(x - y)) < 1e-6 * np.abs(x).max()


def test_outside_raises_naming_position_and_time():
    s = MapSampler.from_dataarray(grid(quad), name="test.nc")
    la = np.radians([20.5, 20.6, 21.2])
    lo = np.radians([130.5, 130.6, 130.7])
    with pytest.raises(InputError) as e:
        s.sample(la, lo, times_s=np.array([0.0, 10.0, 20.0]))
    msg = str(e.value)
    assert "test.nc" in msg and "21.200000" in msg and "130.700000" in msg and "t = 20.000 s" in msg
    assert "outside" in msg


def test_degrees_given_for_radians_get_a_message_naming_the_unit():
    """A latitude in degrees passed where radians are expected (|lat| > pi/2) is refused with the unit named, in
    both outside modes; sample_deg takes degrees and gives the same numbers as sample on radians."""
    s = MapSampler.from_dataarray(grid(quad), name="test.nc")
    for outside in ("raise", "flag"):
        with pytest.raises(InputError, match="radians") as e:
            s.sample(np.array([20.5]), np.array([130.7]), outside=outside)
        assert "sample_deg" in str(e.value) and "20.5" in str(e.value)
    with pytest.raises(InputError, match="radians"):
        s.covers(20.5, 130.7)
    la, lo = np.array([20.5, 20.61]), np.array([130.7, 130.9])
    np.testing.assert_array_equal(np.array(s.sample_deg(la, lo)), np.array(s.sample(np.radians(la), np.radians(lo))))
    with pytest.raises(InputError, match="degrees"):
        s.sample_deg(np.array([120.0]), np.array([130.7]))
    # the edge of the valid range is a latitude, not a unit error (outside this map, so flagged)
    assert not s.sample(np.array([np.pi / 2]), np.array([2.28]), outside="flag")[3][0]


def test_nan_hole_raises_and_flag_mask_matches_stencil():
    v = quad(*np.meshgrid(LAT, LON, indexing="ij"))
    i, j = 15, 20
    v[i, j] = np.nan
    da = xr.DataArray(v, dims=("lat", "lon"), coords={"lat": LAT, "lon": LON})
    s = MapSampler.from_dataarray(da, name="holey.nc")
    dlat, dlon = LAT[1] - LAT[0], LON[1] - LON[0]
    with pytest.raises(InputError, match=r"NaN.*holey|holey.*NaN"):
        s.sample(np.radians(LAT[i] + 0.3 * dlat), np.radians(LON[j] - 0.4 * dlon))
    # the Catmull-Rom stencil of a point in cell k uses nodes k-1..k+2: node i spoils u in [i-2, i+2)
    u = np.array([i - 2.5, i - 1.5, i - 0.5, i + 0.5, i + 1.5, i + 2.5])
    la = LAT[0] + u * dlat
    lo = np.full(u.shape, LON[j] + 0.25 * dlon)
    val, dn, de, ok = s.sample(np.radians(la), np.radians(lo), outside="flag")
    assert ok.tolist() == [True, False, False, False, False, True]
    assert np.all(np.isnan(val[~ok])) and np.all(np.isnan(dn[~ok])) and np.all(np.isfinite(val[ok]))
    assert s.covers(np.radians(la), np.radians(lo)).tolist() == ok.tolist()
    assert np.allclose(val[ok], quad(la[ok], lo[ok]))
    # outside points are flagged too
    _, _, _, ok2 = s.sample(np.radians([19.9, 20.5]), np.radians([130.5, 131.6]), outside="flag")
    assert ok2.tolist() == [False, False]


def test_longitude_conventions_and_dateline():
    lat = np.linspace(-5, 5, 21)
    lon = np.linspace(170, 190, 41)            # across the date line, continuous range
    f = lambda la, lo: 2.0 * la + 0.5 * (lo - 180.0) ** 2  # noqa: E731
    s = MapSampler.from_dataarray(grid(f, lat, lon))
    v1 = s.sample(np.radians(1.0), np.radians(185.0))[0]
    v2 = s.sample(np.radians(1.0), np.radians(-175.0))[0]
    v3 = s.sample(np.radians(1.0), np.radians(185.0 - 720.0))[0]
    assert v1 == pytest.approx(f(1.0, 185.0), abs=1e-9) and v2 == pytest.approx(v1, abs=1e-9)
    assert v3 == pytest.approx(v1, abs=1e-9)
    # a grid in -180..180 queried in 0..360
    s2 = MapSampler.from_dataarray(grid(lambda la, lo: la * lo, lat, np.linspace(-10, 10, 41)))
    assert s2.sample(np.radians(2.0), np.radians(355.0))[0] == pytest.approx(2.0 * -5.0, abs=1e-9)


def test_global_grid_is_periodic_in_longitude():
    lat = np.linspace(-30, 30, 61)
    lon = np.arange(0.0, 360.0, 2.0)          # no duplicated seam column
    f = lambda la, lo: 10 * np.cos(np.radians(lo)) + la  # noqa: E731
    s = MapSampler.from_dataarray(grid(f, lat, lon))
    assert s.periodic
    lo = np.radians(np.array([359.0, 359.9999, 0.0001, 1.0, -1.0]))
    v, dn, de = s.sample(np.radians(np.full(5, 10.0)), lo)
    assert np.allclose(v, f(10.0, np.degrees(lo)), atol=2e-3)   # 2 deg nodes on a 360 deg cosine
    assert abs(v[1] - v[2]) < 1e-3 and abs(de[1] - de[2]) < 1e-3 * abs(de).max() + 1e-12


def test_rejects_irregular_grid():
    da = grid(quad, LAT, np.concatenate([LON[:10], LON[10:] + 0.01]))
    with pytest.raises(InputError, match="regularly"):
        MapSampler.from_dataarray(da, name="irregular.nc")


def test_benchmark_one_million_points():
    t = benchmark_interp(1_000_000, repeats=2)
    print(f"1e6 interpolations with gradients: {t:.3f} s")
    assert t < 4.0
