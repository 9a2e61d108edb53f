"""Map products of a real field (gravity.map_product = "from_truth"): on a real grid with a residual beneath it, the
navigator's map is the truth (grid + residual) low-passed to the product's resolution, within the interpolation
error, plus the requested correlated map error; the fusion's map sigma is the product's budget, as on a synthetic
area."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rapins_grav.gravity.environment import build_environment, gravity_config
from rapins_grav.gravity.environment_base import product_margin_km
from rapins_grav.gravity.maps import lowpass_sigma_arcmin
from rapins_grav.mission.config import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "scenarios" / "gravity_demo.toml"       # a scenario with a [gravity] table; the map is replaced below
RES = 2.0                                              # arcmin: the product's spacing (3.7 km)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """EGM96 to degree 120 over 3 x 3 deg around 30 N, 135 E (2' nodes) as a GMT NetCDF grid."""
    from rapins_grav.gravity import models as M
    from rapins_grav.gravity import model_grids as MG
    from rapins_grav.gravity.grids import write_gmt_grid

    ds = MG.model_grid(M.GridRequest("egm96", (28.5, 31.5, 133.5, 136.5), 2.0, "anomaly", 120))
    p = tmp_path_factory.mktemp("product") / "grid.nc"
    write_gmt_grid(ds["dg"], p)
    return p


def _env(grid, map_error_mgal: float, map_seed: int = 7):
    """A from_truth product of grid + a 3 mGal markov2 residual (half-value 2 km: much of it finer than 2 x RES)
    along a 60 km east-west track at 30 N."""
    cfg = load_scenario(DEMO, [f"gravity.map_file={grid}", 'gravity.residual_model="markov2"',
                               "gravity.residual_sigma_mgal=3.0", "gravity.residual_corr_km=2.0",
                               'gravity.map_product="from_truth"', f"gravity.map_resolution_arcmin={RES}",
                               f"gravity.map_error_mgal={map_error_mgal}", "gravity.map_error_corr_km=10.0"])
    gc = gravity_config(cfg["gravity"], cfg["_source"])
    n = 400
    lat, lon = np.radians(np.full(n, 30.0)), np.radians(np.linspace(134.7, 135.3, n))
    return build_environment(gc, map_seed, cfg["_source"], track=(lat, lon, np.arange(n) * 60.0),
                             residual_seed=11), lat, lon


def _gaussian_lowpass_at(sampler, lat_deg, lon_deg, res_arcmin):
    """The truth convolved with the product's Gaussian kernel (sigma in arcmin on both axes), by direct quadrature
    of the sampler (bicubic) on a +-4 sigma stencil at sigma / 4: independent of gravity.maps.lowpass."""
    s = lowpass_sigma_arcmin(res_arcmin) / 60.0
    u = np.arange(-16, 17) * (s / 4.0)
    w = np.exp(-0.5 * (u / s) ** 2)
    w2 = np.outer(w, w) / np.sum(w) ** 2
    out = np.empty(len(lat_deg))
    for i, (la, lo) in enumerate(zip(lat_deg, lon_deg)):
        LA, LO = np.meshgrid(np.radians(la + u), np.radians(lo + u), indexing="ij")
        out[i] = np.sum(w2 * sampler.sample(LA, LO)[0])
    return out


def test_product_is_the_low_passed_truth(grid):
    """Map error 0: at the product's nodes the map is the truth low-passed to the product's resolution (within the
    reading of the ~0.9 km truth grid); between them it is off by the bicubic reading of 3.7 km nodes, which the
    product's interp_error_mgal states; it holds the residual (it is not the grid) but not its finest part (it is
    not the raw truth), and the fusion's sigma is that budget."""
    env, lat, lon = _env(grid, 0.0)
    assert env.source["map_product"] == "from_truth" and env.residual is None    # the residual is in the map
    mp = env.map["dg"]
    # the product's nodes within 10 km of the track
    nla = mp["lat"].values[np.abs(mp["lat"].values - 30.0) < 0.09]
    nlo = mp["lon"].values[(mp["lon"].values > 134.75) & (mp["lon"].values < 135.25)]
    NLA, NLO = np.meshgrid(nla, nlo, indexing="ij")
    at_nodes = mp.sel(lat=nla, lon=nlo).values.ravel()
    ref_nodes = _gaussian_lowpass_at(env.truth_dg, NLA.ravel(), NLO.ravel(), RES)
    node_err = float(np.sqrt(np.mean((at_nodes - ref_nodes) ** 2)))
    # along the track, between the nodes
    pts = slice(20, None, 6)
    la, lo = np.degrees(lat[pts]), np.degrees(lon[pts])
    ref = _gaussian_lowpass_at(env.truth_dg, la, lo, RES)
    between = float(np.sqrt(np.mean((env.map_sampler.sample(lat[pts], lon[pts])[0] - ref) ** 2)))
    truth = env.truth_dg.sample(lat[pts], lon[pts])[0]
    model = env.truth_dg.parts[0].sample(lat[pts], lon[pts])[0]                  # the grid alone
    omitted = float(np.sqrt(np.mean((truth - ref) ** 2)))                       # what a 2' map cannot hold
    held = float(np.sqrt(np.mean((ref - model) ** 2)))                          # the residual the map holds
    interp, omission = env.map.attrs["interp_error_mgal"], env.map.attrs["omission_error_mgal"]
    # a tenth of what separates the low-passed truth from the raw truth (the omitted part) and from the grid alone
    # (the residual the map holds): the map is neither of them
    assert node_err < 0.1 * min(omitted, held), (node_err, omitted, held)
    # make_map's estimates over the whole product against these ~60 track points: within a factor of 2
    assert 0.5 * interp < between < 2.0 * interp, (between, interp)
    assert 0.5 * omission < omitted < 2.0 * omission, (omitted, omission)
    assert held > 1.0 and omitted > 0.2
    assert env.map_sigma_mgal == pytest.approx(math.hypot(interp, omission), rel=1e-9)


def test_product_error_has_the_requested_statistics(grid):
    """Map error 2 mGal, 1/e length 10 km: map(err) - map(0) on the product's nodes has sigma 2 mGal and a Gaussian
    correlation exp(-(r/L)^2) (0.37 at r = L), and the fusion's sigma adds it to the product's budget."""
    env0, _, _ = _env(grid, 0.0)
    env2, _, _ = _env(grid, 2.0)
    e = env2.map["dg"].values - env0.map["dg"].values
    # the product box: ~60 km of track + 2 x product_margin_km (~47 km) -> ~150 x 95 km, ~140 error patches of
    # 10 km: the sample sigma is within ~10 % (1 / sqrt(2 N_eff)); 20 % is ~3 standard errors
    assert product_margin_km(RES) == pytest.approx(47.1, abs=0.5)
    assert np.std(e) == pytest.approx(2.0, rel=0.2)
    lag = int(round(10.0 / (RES * 1.852)))                       # nodes along latitude at ~10 km (3 x 3.7 km)
    r_km = lag * RES * 1.852
    rho = float(np.mean(e[lag:, :] * e[:-lag, :]) / np.mean(e * e))
    assert rho == pytest.approx(math.exp(-(r_km / 10.0) ** 2), abs=0.15), (rho, r_km)
    assert env2.map_sigma_mgal == pytest.approx(math.hypot(2.0, env0.map_sigma_mgal), rel=1e-9)


def test_grid_product_is_unchanged(grid):
    """The default map_product = "grid": the map is the grid (no residual, no error here), as before."""
    cfg = load_scenario(DEMO, [f"gravity.map_file={grid}", "gravity.map_error_mgal=0.0"])
    gc = gravity_config(cfg["gravity"], cfg["_source"])
    assert gc.map_product == "grid"
    lat, lon = np.radians(np.full(50, 30.0)), np.radians(np.linspace(134.9, 135.2, 50))
    env = build_environment(gc, 1, cfg["_source"], track=(lat, lon, np.arange(50.0)))
    d = env.map_sampler.sample(lat, lon)[0] - env.truth_dg.sample(lat, lon)[0]
    assert np.max(np.abs(d)) < 1e-9 and env.source["map_product"] == "grid"


def test_product_covers_the_drift_and_fits_the_shipped_transit(grid):
    """The product reaches PRODUCT_DRIFT_KM beyond the true track on every side (the navigator reads it at its own
    drifting position), at 2' and at 5'; and the shipped transit, 49 km inside its model region, takes a 5' product
    (the pre-run checks pass)."""
    from rapins_grav.gravity.environment_base import PRODUCT_DRIFT_KM
    from rapins_grav.mission.run import check_scenario

    for res in (RES, 5.0):
        cfg = load_scenario(DEMO, [f"gravity.map_file={grid}", 'gravity.residual_model="markov2"',
                                   "gravity.residual_sigma_mgal=3.0", "gravity.residual_corr_km=2.0",
                                   'gravity.map_product="from_truth"', f"gravity.map_resolution_arcmin={res}"])
        gc = gravity_config(cfg["gravity"], cfg["_source"])
        lat, lon = np.radians(np.full(50, 30.0)), np.radians(np.linspace(134.9, 135.2, 50))
        env = build_environment(gc, 3, cfg["_source"], track=(lat, lon, np.arange(50.0)), residual_seed=5)
        d_lat = PRODUCT_DRIFT_KM / 110.9                              # km per degree of latitude at 30 N
        d_lon = PRODUCT_DRIFT_KM / (111.3 * math.cos(math.radians(30.0)))
        la, lo = env.map["lat"].values, env.map["lon"].values
        assert la[0] <= 30.0 - d_lat and la[-1] >= 30.0 + d_lat, (res, la[0], la[-1])
        assert lo[0] <= 134.9 - d_lon and lo[-1] >= 135.2 + d_lon, (res, lo[0], lo[-1])
    cfg = load_scenario(ROOT / "scenarios" / "real_egm96_philippine_sea.toml",
                        ['gravity.map_product="from_truth"', "gravity.map_resolution_arcmin=5.0"])
    check_scenario(cfg)
