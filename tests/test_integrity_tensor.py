"""The false-fix checks' fast paths give the numbers of their plain forms to the last bit.

- `MapSampler.sample_outer` (the value alone on a tensor-product set of points) against `MapSampler.sample` at the
  same points, with points off the grid and a NaN node; `SumSampler.sample_outer` likewise.
- The offset grid's chi^2 (`_Window.chi2_grid`, read through `sample_outer`) against `_Window.chi2` on the
  meshgrid's points, with a grid that runs off the map (those offsets are inf in both).
- `gravity_costs_along` (several tracks sharing the filter's covariance pass) against one `gravity_cost_along` per
  track, also when one track leaves the map (its own pass). That the split filter is the fused one it replaced is
  tests/test_reproducible.py's (the runs' checks go through it).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import xarray as xr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from analytic_map import LAT0, LON0, R0, AnalyticMap, cv_model  # noqa: E402

from rapins_grav.estimation.departure import gravity_cost_along, gravity_costs_along  # noqa: E402
from rapins_grav.estimation.integrity import _Window  # noqa: E402
from rapins_grav.estimation.problem import FusionProblem  # noqa: E402
from rapins_grav.gravity.interp import MapSampler, SumSampler  # noqa: E402
from rapins_grav.ins.earth import radii  # noqa: E402


def _sampler(half_deg=0.3, step_deg=1 / 60, nan_node=True, seed=0):
    """A 1' grid of the analytic 'waves' field plus noise around (LAT0, LON0), one node NaN."""
    lat = np.rad2deg(LAT0) + np.arange(-half_deg, half_deg + 1e-9, step_deg)
    lon = np.rad2deg(LON0) + np.arange(-half_deg, half_deg + 1e-9, step_deg)
    la, lo = np.meshgrid(np.deg2rad(lat), np.deg2rad(lon), indexing="ij")
    vals = AnalyticMap("waves")(la, lo)[0] + np.random.default_rng(seed).normal(0, 1.0, la.shape)
    if nan_node:
        vals[5, 7] = np.nan
    return MapSampler.from_dataarray(xr.DataArray(vals, dims=("lat", "lon"), coords={"lat": lat, "lon": lon}))


def _tensor_points(rng, A=7, B=5, M=9, spread_rad=0.007):
    """(A, M) latitudes and (B, M) longitudes, some beyond the grid's 0.3 deg half-width."""
    lat = LAT0 + rng.uniform(-spread_rad, spread_rad, (A, M))
    lon = LON0 + rng.uniform(-spread_rad, spread_rad, (B, M))
    return lat, lon


def test_sample_outer_is_sample_to_the_last_bit():
    rng = np.random.default_rng(1)
    s = _sampler()
    lat, lon = _tensor_points(rng)
    v, ok = s.sample_outer(lat, lon)
    la = np.broadcast_to(lat[:, None, :], v.shape)
    lo = np.broadcast_to(lon[None, :, :], v.shape)
    ref, _, _, ref_ok = s.sample(la, lo, outside="flag")
    assert (~ok).any() and ok.any()                    # both kinds of points are exercised
    np.testing.assert_array_equal(ok, ref_ok)
    np.testing.assert_array_equal(v, ref)              # NaN where not valid in both, else the same bits
    both = SumSampler((s, _sampler(nan_node=False, seed=2)))
    v2, ok2 = both.sample_outer(lat, lon)
    ref2, _, _, ref_ok2 = both.sample(la, lo, outside="flag")
    np.testing.assert_array_equal(ok2, ref_ok2)
    np.testing.assert_array_equal(v2, ref2)


def _problem(map_sample, *, hours=2.0, err=(400.0, -300.0), seed=3):
    """A 2 h eastward track at 5 m/s through the grid's centre, a constant INS error, measurements every 60 s."""
    rng = np.random.default_rng(seed)
    dt = 60.0
    K = int(hours * 3600 / dt) + 1
    phi, q = cv_model(dt, q_v=1e-9, q_b=1e-9)
    t = np.arange(K) * dt
    lat_t = LAT0 + 0 * t
    lon_t = LON0 + (5.0 * t - 18e3) / (R0 * np.cos(LAT0))
    r_m, r_n = radii(lat_t)
    lat_i = lat_t + err[0] / r_m
    lon_i = lon_t + err[1] / (r_n * np.cos(lat_i))
    z = map_sample(lat_t, lon_t)[0] + 0.5 * rng.standard_normal(K)
    c = np.zeros((K, 5))
    c[:, 4] = 1.0
    c[:, 2] = 1e-3 * rng.standard_normal(K)            # a linear term in the velocity error
    p0 = np.diag([2e3 ** 2, 2e3 ** 2, 1e-2, 1e-2, 0.01])
    return FusionProblem(epoch_time_s=t, transition=np.repeat(phi[None], K - 1, 0),
                         process_cov=np.repeat(q[None], K - 1, 0), prior_mean=np.zeros(5), prior_cov=p0,
                         meas_epoch=np.arange(K), meas_time_s=t, meas_value_mgal=z, meas_lat_ins_rad=lat_i,
                         meas_lon_ins_rad=lon_i, meas_linear=c, meas_sigma_mgal=np.full(K, 0.5), i_north=0,
                         i_east=1, map_sample=map_sample, robust="none")


def test_grid_chi2_is_the_pointwise_chi2_to_the_last_bit():
    s = _sampler(nan_node=False)
    p = _problem(s.sample)
    rng = np.random.default_rng(4)
    x = np.zeros((p.n_epochs, 5))
    x[:, :2] = rng.normal(0.0, 50.0, (p.n_epochs, 2))
    j = np.arange(p.n_meas)
    C = np.diag(p.meas_sigma_mgal ** 2) + 0.1 ** 2 + 1e-9 * np.eye(j.size)
    win = _Window(p, x[p.meas_epoch], j, C)
    gn = np.linspace(-40e3, 30e3, 23)        # the north side runs off the 0.3 deg (33 km) grid
    ge = np.linspace(-9e3, 12e3, 17)
    S = np.stack(np.meshgrid(gn, ge, indexing="ij"), axis=-1).reshape(-1, 2)
    ref = win.chi2(S)
    got = win.chi2_grid(gn, ge)
    assert np.isinf(ref).any() and np.isfinite(ref).any()
    np.testing.assert_array_equal(got, ref)


def test_tracks_sharing_the_covariance_pass_cost_what_each_costs_alone():
    s = _sampler(nan_node=False, half_deg=0.2)
    p = _problem(s.sample)
    K = p.n_epochs
    rng = np.random.default_rng(5)
    tracks = [np.zeros((K, 2)), np.cumsum(rng.normal(0, 20.0, (K, 2)), axis=0),
              np.column_stack([np.linspace(0, 30e3, K), np.zeros(K)])]     # the last one leaves the map
    pins = np.linspace(1.0, 200.0, K)
    shared = gravity_costs_along(p, tracks, pin_sigma_m=pins)
    assert shared[0][2].all() and not shared[2][2].all()
    for e, got in zip(tracks, shared):                 # each track alone: its own covariance pass
        for a, b in zip(got, gravity_cost_along(p, e, pin_sigma_m=pins)):
            np.testing.assert_array_equal(a, b)
    mixed = gravity_costs_along(p, tracks[::-1], pin_sigma_m=pins)   # the off-map track first
    for a, b in zip(mixed[-1], shared[0]):
        np.testing.assert_array_equal(a, b)
