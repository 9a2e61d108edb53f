"""Missions that learn (gravity.posterior_map, map_field.with_node_scale, studies.map_chain): the nonstationary node
prior has the sigma it is given and reduces to the stock prior to the bit when the file is the prior; a chain of two
short missions runs, mission 2 reading mission 1's posterior; bad posterior files are refused naming the key."""

from __future__ import annotations

import numpy as np
import pytest

from rapins_grav.errors import InputError
from rapins_grav.estimation import map_field as mf
from rapins_grav.estimation.forward import conditional
from rapins_grav.gravity.posterior_map import SCALE_DEFICIT, apply_posterior, node_scale
from rapins_grav.mission.map_posterior import FILE_NAME
from rapins_grav.studies import map_chain as mc

from test_map_field import lawnmower  # noqa: E402

COV = mf.gaussian_covariance(2.0, 10e3)


def _scaled_field():
    lat, lon = lawnmower()
    f = mf.build_field(lat, lon, 3000.0, COV, COV.e_folding_m / 2.0)
    n_m, e_m = f.node_ne_m[:, 0], f.node_ne_m[:, 1]
    r = 0.35 + 0.65 * (0.5 + 0.5 * np.sin(2 * np.pi * n_m / 40e3) * np.cos(2 * np.pi * e_m / 30e3))
    return f, mf.with_node_scale(f, r), r


def test_nonstationary_prior_has_the_node_sigma_it_is_given():
    """Implied node sigma = r_k x the stock one (exactly D C D) and = s(p_k) to the Vecchia accuracy of the stock
    test (within 10 % at every node, median within 5 %); a conditional on fewer parents is that of D C D."""
    f, g, r = _scaled_field()
    c0, c1 = mf.implied_covariance(f), mf.implied_covariance(g)
    np.testing.assert_allclose(c1, c0 * np.outer(r, r), rtol=1e-8, atol=1e-10)
    sd = np.sqrt(np.diag(c1))
    target = r * COV.sigma_mgal
    assert np.median(np.abs(sd / target - 1)) < 0.05
    assert np.all(np.abs(sd / target - 1) < 0.10), (sd / target).min()
    # the conditional a solver recomputes on fewer parents: under the scaled surrogate covariance, exactly
    i = int(np.argmax(np.sum(g.parents >= 0, axis=1)))
    par = g.parents[i][g.parents[i] >= 0][:5]
    b, sd_i = conditional(g, i, par)
    ne = g.node_ne_m
    cs = lambda a, c: g.prior_cov(np.hypot(*(ne[a][:, None, :] - ne[c][None, :, :]).transpose(2, 0, 1))) \
        * np.outer(r[a], r[c])                                                                      # noqa: E731
    c_pp = cs(par, par) + 1e-10 * g.prior_cov(0.0) * np.outer(r[par], r[par]) * np.eye(par.size)
    b_ref = np.linalg.solve(c_pp, cs(par, np.array([i]))[:, 0])
    np.testing.assert_allclose(b, b_ref, rtol=1e-7, atol=1e-9)
    d_ref = r[i] ** 2 * g.prior_cov(0.0) - cs(np.array([i]), par)[0] @ b_ref
    assert sd_i == pytest.approx(np.sqrt(d_ref), rel=1e-6)


def test_unit_scale_is_the_stock_prior_to_the_bit():
    f, _, _ = _scaled_field()
    g = mf.with_node_scale(f, np.ones(f.n_nodes))
    assert np.array_equal(g.coef, f.coef) and np.array_equal(g.cond_sd_mgal, f.cond_sd_mgal)
    assert np.array_equal(mf.implied_covariance(g), mf.implied_covariance(f))


@pytest.fixture(scope="module")
def mission1(tmp_path_factory):
    d = tmp_path_factory.mktemp("chain")
    r1 = mc.run_mission(mc.SURVEY, 3, ["duration_h=1.5"])
    ds = r1.products[FILE_NAME]
    ds.to_netcdf(d / "m1.nc")
    mc.prior_only(ds).to_netcdf(d / "stock.nc")
    return d, r1, ds


def test_a_file_that_is_the_prior_gives_the_stock_model(mission1):
    """The same mission on its own prior-only posterior file: the map-error node prior is the stock one to the bit
    (scale exactly 1 at every node), the map is the one the file sampled, and the fused track the same."""
    d, r1, ds = mission1
    ra = mc.run_mission(mc.SURVEY, 3, ["duration_h=1.5"], str(d / "stock.nc"))
    assert ra.internals["env"].map.attrs["map_posterior_file"] == str(d / "stock.nc")
    mp = ra.internals["env"].map
    assert np.all(mp[SCALE_DEFICIT].values == 0.0)
    traj = ra.internals["traj"]
    assert np.all(node_scale(mp, traj.lat_rad[::30], traj.lon_rad[::30]) == 1.0)   # then with_node_scale: stock
    assert ra.summary["fusion"]["noise"]["map_nodes"] == r1.summary["fusion"]["noise"]["map_nodes"]
    for s in ("batch", "online"):
        assert ra.summary[s]["position_error_m"]["rms"] == pytest.approx(r1.summary[s]["position_error_m"]["rms"],
                                                                         rel=1e-6)


def test_mission_2_reads_mission_1s_posterior(mission1):
    d, r1, ds = mission1
    r2 = mc.run_mission(mc.RACETRACK, 103, ["duration_h=1.5", *mc.M2_ROUTE[1:], 'fusion.map_filter="wiener"'],
                        str(d / "m1.nc"))   # the Wiener filter asked for, and refused for a posterior map
    env = r2.internals["env"]
    corrected = ds["corrected_anomaly_batch"].values
    ok = np.isfinite(corrected)
    np.testing.assert_array_equal(env.map["dg"].transpose("lat", "lon").values[ok], corrected[ok])
    assert r2.summary["fusion"]["noise"]["map_filter"] == "none"
    informed = ds["informed_batch"].values == 1
    assert informed.sum() > 50
    r_grid = np.sqrt(1.0 - env.map[SCALE_DEFICIT].values)
    assert np.all(r_grid[~informed] == 1.0) and np.median(r_grid[informed]) < 0.9
    traj = r2.internals["traj"]
    r_route = node_scale(env.map, traj.lat_rad[::60], traj.lon_rad[::60])
    assert r_route.min() < 0.9 and r_route.max() <= 1.0
    ds2 = r2.products[FILE_NAME]
    assert ds2.attrs["provenance_area"] == "philippine_sea_rough"
    assert float(ds2["prior_scale"].min()) < 0.9       # mission 2's prior is mission 1's posterior
    assert np.isfinite(r2.summary["batch"]["position_error_m"]["rms"])


def test_bad_posterior_files_are_refused(mission1, tmp_path):
    d, r1, ds = mission1
    mp = r1.internals["env"].map
    with pytest.raises(InputError, match="gravity.map_posterior_file"):
        mc.run_mission(mc.SURVEY, 3, ["duration_h=1.5"], str(tmp_path / "missing.nc"))
    ds[["prior_anomaly"]].assign_attrs(ds.attrs).to_netcdf(tmp_path / "bare.nc")
    with pytest.raises(InputError, match="map_posterior_file.*not a posterior map"):
        apply_posterior(mp, str(tmp_path / "bare.nc"), "batch", "philippine_sea_rough", 2.0, "s.toml")
    ds.isel(lat=slice(1, None)).to_netcdf(tmp_path / "cut.nc")
    with pytest.raises(InputError, match="map_posterior_file.*not on the grid"):
        apply_posterior(mp, str(tmp_path / "cut.nc"), "batch", "philippine_sea_rough", 2.0, "s.toml")
    with pytest.raises(InputError, match="gravity.area.*made on area"):
        apply_posterior(mp, str(d / "m1.nc"), "batch", "abyssal_plain", 2.0, "s.toml")
    assert node_scale(mp, np.zeros(1), np.zeros(1)) is None


def test_online_nees_on_a_posterior_map_is_its_covariance_before_the_causal_check(mission1, tmp_path):
    """Mission 2 (3 h) on mission 1's posterior, seeds 3-5: the online solver's own covariance is consistent, NEES
    median over the seeds within [0.4, 2.8] (chi-square 2 dof median 1.39: at most 3.5x conservative, the issue's
    upper bound); the reported solution's NEES is lower only where the causal false-fix check leaves the departure
    from the INS unverified and inflates the covariance, which the study reports beside it (`map_chain.fused`)."""
    d, _, _ = mission1
    own, checked = [], []
    for seed in (3, 4, 5):
        m1 = d / "m1.nc"
        if seed != 3:
            m1 = tmp_path / f"m1_{seed}.nc"
            mc.run_mission(mc.SURVEY, seed, ["duration_h=1.5"]).products[FILE_NAME].to_netcdf(m1)
        r2 = mc.run_mission(mc.RACETRACK, seed + mc.SEED_STEP, ["duration_h=3", *mc.M2_ROUTE[1:]], str(m1))
        f = mc.fused(r2)["online"]
        assert f["unverified_fraction"] > 0.5
        assert f["nees_median"] < f["nees_median_unchecked"]
        own.append(f["nees_median_unchecked"])
        checked.append(f["nees_median"])
    assert 0.4 <= np.median(own) <= 2.8, own
    assert np.median(checked) < 0.4, checked      # the check's inflation, not the solver's covariance


def test_the_table_pools_the_seeds_errors_against_their_sigmas():
    """The second table: seeds improved, and 2 E[err^2] / E[sigma^2] over the seeds (2 when each run's sigma is
    its error's): two seeds with error = sigma give 2.00 whatever the scatter of their per-run NEES medians."""
    def run(rms, sig):
        return {"rms_m": rms, "nees_median": 0.3, "nees_median_unchecked": 0.3, "unverified_fraction": 0.0,
                "nees_mean": 1.0, "sigma_m_rms": sig}

    recs = [{"seed": s, "m2": {"map_rms_mgal": {"stock": 2.0, "m1": 1.0}, "map_coverage95": {"m1": 0.95},
                               "stock": {k: run(a, a) for k in mc.SOLVERS},
                               "posterior": {k: run(b, 2 * b) for k in mc.SOLVERS}}}
            for s, a, b in ((1, 100.0, 80.0), (2, 300.0, 310.0))]
    row = [ln for ln in mc.table(recs).splitlines() if ln.startswith("| 2 | batch | 1 of 2")]
    assert row and row[0].endswith("| 2.00 / 0.50 |"), row
