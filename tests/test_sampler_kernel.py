"""`MapSampler.sample`'s one compiled call (`bicubic.bicubic_geo`) gives the numbers of its numpy index arithmetic
followed by the `bicubic` kernel (the reference, `MapSampler._indices` and `_eval`), bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.gravity.bicubic import _mod
from rapins_grav.gravity.interp import MapSampler
from rapins_grav.ins.earth import radii


def _reference(s: MapSampler, lat_rad, lon_rad):
    """The sampler's numpy route: indices by numpy, the bicubic kernel, the gradient per metre."""
    shape, lat_deg, _, u, v = s._indices(lat_rad, lon_rad)
    f, fu, fv, ok = s._eval(u, v)
    lat = np.radians(lat_deg.ravel())
    r_m, r_n = radii(lat)
    dn = fu / (np.radians(s.dlat_deg) * r_m)
    de = fv / (np.radians(s.dlon_deg) * r_n * np.cos(lat))
    return [a.reshape(shape) for a in (f, dn, de, ok)]


def _sampler(periodic: bool, holes: bool, rng) -> MapSampler:
    if periodic:
        lat, lon = np.linspace(-60.0, 60.0, 61), np.arange(0.0, 360.0, 4.0)
    else:
        lat, lon = np.linspace(10.0, 12.0, 41), np.linspace(-179.5, -177.0, 51)
    z = rng.normal(0.0, 30.0, (lat.size, lon.size))
    if holes:
        z[rng.random(z.shape) < 0.02] = np.nan
    return MapSampler.from_dataarray(xr.DataArray(z, dims=("lat", "lon"), coords={"lat": lat, "lon": lon}))


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("holes", [False, True])
def test_sample_is_the_numpy_route_bit_for_bit(periodic, holes):
    """Random points over and beyond the grid, in every longitude convention, on cell edges, non-finite ones,
    and 2-D and broadcast inputs: the value, both gradients and the validity are the reference's bits."""
    rng = np.random.default_rng(11 + 2 * periodic + holes)
    s = _sampler(periodic, holes, rng)
    n = 4000
    lat = np.radians(rng.uniform(s.lat0_deg - 0.3, s.lat_max_deg + 0.3, n))
    lon = np.radians(rng.uniform(s.lon0_deg - 0.3, s.lon_max_deg + 0.3, n) + 360.0 * rng.integers(-2, 3, n))
    lat[:50] = np.radians(s.lat0_deg + s.dlat_deg * rng.integers(0, s.nlat, 50))     # on node rows
    lon[50:100] = np.radians(s.lon0_deg + s.dlon_deg * rng.integers(0, s.nlon, 50))  # on node columns
    lat[100:103], lon[103:106] = np.nan, np.inf
    for la, lo in ((lat, lon), (lat.reshape(40, 100), lon.reshape(40, 100)), (lat[:7, None], lon[None, :9])):
        want = _reference(s, la, lo)
        got = s.sample(la, lo, outside="flag")
        for a, b in zip(got, want):
            assert a.shape == b.shape and a.tobytes() == b.tobytes()


def test_outside_and_implausible_latitudes_raise_as_before():
    """The error path: a point off the map names its position and time; degrees passed for radians are refused."""
    s = _sampler(False, False, np.random.default_rng(2))
    lat = np.radians([11.0, 11.0, 13.0])
    lon = np.radians([-178.0, -178.5, -178.0])
    with pytest.raises(InputError, match=r"t = 3\.000 s, lat 13\.000000 deg.*is outside the map"):
        s.sample(lat, lon, times_s=[1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="not a latitude in radians"):
        s.sample(np.array([0.1, 11.0]), np.radians([-178.0, -178.0]))


def test_mod_is_numpys_remainder():
    """The kernel's remainder is np.mod's, signed zeros and non-finite values included."""
    rng = np.random.default_rng(4)
    a = np.concatenate([rng.uniform(-2000.0, 2000.0, 20000), 360.0 * rng.integers(-5, 6, 200),
                        [0.0, -0.0, 1e-300, -1e-300, np.nan, np.inf, -np.inf, 359.99999999999994]])
    for b in (360.0, -360.0):
        want = np.mod(a, b)
        got = np.array([_mod(x, b) for x in a])
        assert got.tobytes() == want.tobytes()
