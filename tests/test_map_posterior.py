"""The posterior map (estimation.node_posterior, mission.map_posterior) on a problem whose answer is known: an
analytic field as the truth and a navigation map that is the truth plus a known smooth offset field. The posterior
must recover the offset where the track passed (within 2 sigma, and far better than the prior) and leave the prior
untouched far from the track; a run with output.map_posterior writes map_posterior.nc with its units."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rapins_grav.estimation import map_field as mf
from rapins_grav.estimation.batch import smooth_batch
from rapins_grav.estimation.fixed_lag import smooth_fixed_lag
from rapins_grav.estimation.problem import FusionProblem
from rapins_grav.ins.earth import radii
from rapins_grav.mission.map_posterior import INFORMED_SIGMA_RATIO, grid_posterior

from analytic_map import LAT0, LON0, R0, AnalyticMap, cv_errors, cv_model  # noqa: E402

SIGMA_E, CORR_E = 2.0, 10e3          # the map error's prior: 2 mGal, 1/e length 10 km (Gaussian)


def offset_mgal(n_m, e_m):
    """The known map error map - truth: smooth, 2.5 mGal amplitude, wavelengths 36 and 48 km, zero mean over the
    survey box (a constant would be the gravimeter bias)."""
    return 2.5 * np.sin(2 * np.pi * n_m / 36e3 + 0.4) * np.cos(2 * np.pi * e_m / 48e3 - 0.3)


class OffsetMap:
    """The navigation map: the analytic truth plus the offset (value and exact derivatives per metre)."""

    def __init__(self, truth: AnalyticMap):
        self.truth = truth

    def __call__(self, lat, lon):
        v, dn, de = self.truth(lat, lon)
        n, e = (lat - LAT0) * R0, (lon - LON0) * R0 * np.cos(LAT0)
        k1, k2 = 2 * np.pi / 36e3, 2 * np.pi / 48e3
        a1, a2 = k1 * n + 0.4, k2 * e - 0.3
        r_m, r_n = radii(lat)
        don = 2.5 * k1 * np.cos(a1) * np.cos(a2) * R0 / r_m
        doe = -2.5 * k2 * np.sin(a1) * np.sin(a2) * R0 * np.cos(LAT0) / (r_n * np.cos(lat))
        return v + offset_mgal(n, e), dn + don, de + doe


def _survey(seed: int):
    """A 3-line north-south lawnmower (30 km lines 8 km apart, 5 m/s, one reading a minute) with a constant-
    velocity INS error and a random-walk gravimeter bias; readings of the truth at the true track."""
    rng = np.random.default_rng(seed)
    dt, speed = 60.0, 5.0
    pts, s = [], np.arange(0.0, 30e3 + 1, speed * dt)
    for k in range(3):
        n = s if k % 2 == 0 else s[::-1]
        pts.append(np.column_stack([n, np.full_like(n, k * 8e3)]))
        if k < 2:   # the cross leg to the next line
            e = np.arange(0.0, 8e3, speed * dt)[1:]
            pts.append(np.column_stack([np.full_like(e, n[-1]), k * 8e3 + e]))
    ne = np.vstack(pts)
    K = ne.shape[0]
    t = np.arange(K) * dt
    lat_t, lon_t = LAT0 + ne[:, 0] / R0, LON0 + ne[:, 1] / (R0 * np.cos(LAT0))
    phi1, q1 = cv_model(dt, q_v=1e-6, q_b=1e-7)
    sd = np.array([100.0, 100.0, 0.02, 0.02, 0.2])   # a bias tied to 0.2 mGal (with 1 mGal the bias and the
                                                      # offset's mean over the box are one unknown: 0.7 mGal shared)
    x = cv_errors(rng, phi1, q1, sd, K)
    r_m, r_n = radii(lat_t)
    lat_i, lon_i = lat_t + x[:, 0] / r_m, lon_t + x[:, 1] / (r_n * np.cos(lat_t))
    truth = AnalyticMap("waves")
    sig = 0.5
    z = truth(lat_t, lon_t)[0] + x[:, 4] + rng.normal(0, sig, K)
    c = np.zeros((K, 5))
    c[:, 4] = 1.0
    cov = mf.gaussian_covariance(SIGMA_E, CORR_E)
    field = mf.build_field(lat_i, lon_i, 1500.0, cov, CORR_E / 2.0)
    p = FusionProblem(epoch_time_s=t, transition=np.repeat(phi1[None], K - 1, 0),
                      process_cov=np.repeat(q1[None], K - 1, 0), prior_mean=np.zeros(5), prior_cov=np.diag(sd ** 2),
                      meas_epoch=np.arange(K), meas_time_s=t, meas_value_mgal=z, meas_lat_ins_rad=lat_i,
                      meas_lon_ins_rad=lon_i, meas_sigma_mgal=np.full(K, sig), i_north=0, i_east=1,
                      map_sample=OffsetMap(truth), robust="none", meas_linear=c, map_field=field)
    return p, field, cov, ne


def _grid():
    """A 1 km grid from 30 km south-west of the survey to 30 km beyond it: (lat_deg, lon_deg, n_m, e_m)."""
    n = np.arange(-30e3, 60e3 + 1, 1e3)
    e = np.arange(-30e3, 46e3 + 1, 1e3)
    lat = np.degrees(LAT0 + n / R0)
    lon = np.degrees(LON0 + e / (R0 * np.cos(LAT0)))
    nn, ee = np.meshgrid(n, e, indexing="ij")
    return lat, lon, nn, ee


@pytest.mark.parametrize("solver", ["batch", "online"])
def test_posterior_recovers_a_known_offset_where_the_track_passed_and_keeps_the_prior_elsewhere(solver):
    """Over the informed grid points the recovered offset is within 2 sigma of the true one at >= 90 % of them and
    its RMS error is below 0.8 x the offset's RMS there (the informed set reaches out to where the sigma is 0.9 x
    the prior's: 0.58-0.69 x measured on seeds 3-5); within 2 km of the track below 0.55 x (0.35-0.46 x); outside
    the nodes' corridor the correction is exactly 0 and the sigma the prior's; far from the track (> 20 km) nothing
    is informed; some points are informed at all."""
    p, field, cov, track_ne = _survey(3)
    if solver == "batch":
        sol = smooth_batch(p, max_iterations=30, node_posterior=True)
    else:
        sol = smooth_fixed_lag(p, lag_s=1800.0, node_posterior=True)
    assert sol.converged, sol.message
    post = sol.node_posterior
    assert post is not None and post.mean_mgal.shape == (field.n_nodes,)
    assert post.joint and post.cov_mgal2.shape == (field.n_nodes, field.n_nodes)
    assert np.all(np.linalg.eigvalsh(post.cov_mgal2) > -1e-9)
    lat, lon, nn, ee = _grid()
    interp = mf.interpolation_error_variance(cov, field.spacing_m)
    g = grid_posterior(field, post, lat, lon, SIGMA_E, interp, 0.0)
    true = offset_mgal(nn, ee)
    inf = g.informed
    assert inf.sum() > 300, inf.sum()
    err = g.correction_mgal[inf] - true[inf]
    within = np.mean(np.abs(err) <= 2.0 * g.sigma_mgal[inf])
    rms_err, rms_off = math.sqrt(np.mean(err ** 2)), math.sqrt(np.mean(true[inf] ** 2))
    assert within >= 0.90, (within, rms_err, rms_off)
    assert rms_err < 0.8 * rms_off, (rms_err, rms_off)
    d_track = cKDTree(track_ne).query(np.column_stack([nn.ravel(), ee.ravel()]))[0].reshape(nn.shape)
    near = d_track <= 2e3
    assert np.all(inf[near])
    err_near = g.correction_mgal[near] - true[near]
    assert math.sqrt(np.mean(err_near ** 2)) < 0.55 * math.sqrt(np.mean(true[near] ** 2))
    assert np.all(g.sigma_mgal[inf] < INFORMED_SIGMA_RATIO * SIGMA_E)
    out = ~g.corridor
    assert out.sum() > 0.3 * out.size
    assert np.all(g.correction_mgal[out] == 0.0) and np.all(g.sigma_mgal[out] == SIGMA_E)
    far = (nn < -20e3) | (nn > 50e3) | (ee < -20e3) | (ee > 36e3)
    assert not np.any(inf & far)


def test_a_run_with_output_map_posterior_writes_the_file_with_units(tmp_path):
    """`output.map_posterior = true` on a 2 h survey: map_posterior.nc beside result.nc, listed as complete, with
    mGal units and every variable in docs/data_contract.md, the prior map outside the corridor (correction 0,
    sigma = prior sigma), a posterior sigma never above the prior's inside it, and the batch and the online
    solutions both present; without the key no file."""
    import json

    import xarray as xr

    from rapins_grav.mission.outputs import run_to_folder

    scen = "scenarios/survey_lawnmower.toml"
    base = ["duration_h=2", "output.figures=false"]
    _, out = run_to_folder(scen, tmp_path / "on", overrides=base + ["output.map_posterior=true"])
    assert "map_posterior.nc" in json.loads((out / "complete.json").read_text())["files"]
    from test_data_contract import documented

    listed = documented("map_posterior.nc")
    with xr.open_dataset(out / "map_posterior.nc") as ds:
        assert ds.attrs["Conventions"].startswith("CF")
        assert set(ds.variables) <= listed, set(ds.variables) - listed
        for sfx in ("batch", "online"):
            for v in (f"corrected_anomaly_{sfx}", f"sigma_{sfx}", f"correction_{sfx}", "prior_anomaly", "prior_sigma"):
                assert ds[v].attrs["units"] == "mGal"
            corridor = ds[f"corridor_{sfx}"].values == 1
            ok = np.isfinite(ds["prior_sigma"].values)
            assert corridor.sum() > 50 and (~corridor & ok).sum() > 0.5 * ok.sum()
            out_c = ~corridor & ok
            assert np.all(ds[f"correction_{sfx}"].values[~corridor] == 0.0)
            np.testing.assert_array_equal(ds[f"sigma_{sfx}"].values[out_c], ds["prior_sigma"].values[out_c])
            np.testing.assert_array_equal(ds[f"corrected_anomaly_{sfx}"].values[out_c],
                                          ds["prior_anomaly"].values[out_c])
            assert np.all(ds[f"sigma_{sfx}"].values[corridor & ok] <= ds["prior_sigma"].values[corridor & ok] + 1e-9)
            assert ds[f"informed_{sfx}"].values.sum() > 0
    _, out2 = run_to_folder(scen, tmp_path / "off", overrides=base)
    assert not (out2 / "map_posterior.nc").exists()


@pytest.mark.parametrize("sets, words", [(['fusion.map_error_model="temporal"'], "spatial"),
                                         (["output.map_posterior=true"], "[fusion]")])
def test_a_posterior_map_without_map_error_nodes_is_refused_before_the_run(sets, words, tmp_path):
    """output.map_posterior with the temporal map-error model, or without a [fusion] table: one InputError naming
    output.map_posterior, before any simulation."""
    from rapins_grav.errors import InputError
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.config import load_scenario

    scen = "scenarios/survey_lawnmower.toml"
    if words == "[fusion]":
        text = open(scen).read().split("\n[fusion]")[0]
        scen = tmp_path / "no_fusion.toml"
        scen.write_text(text)
    cfg = load_scenario(str(scen), ["output.map_posterior=true", *sets])
    with pytest.raises(InputError, match="output.map_posterior") as exc:
        check_scenario(cfg)
    assert words in str(exc.value)


def test_node_posteriors_agree_with_their_solvers_and_the_prior_extension_is_exact():
    """The batch's joint covariance has the Bayes tree's per-node marginals on its diagonal (rtol 1e-6); extending
    the prior's own block over a subset of the nodes gives back the prior's implied covariance of all of them."""
    from rapins_grav.estimation.node_posterior import extend_by_prior

    p, field, _, _ = _survey(4)
    sol = smooth_batch(p, max_iterations=30, node_posterior=True)
    np.testing.assert_allclose(sol.node_posterior.sd_mgal, sol.node_sd_mgal, rtol=1e-6)
    np.testing.assert_allclose(sol.node_posterior.mean_mgal, sol.node_mean_mgal)
    c = mf.implied_covariance(field)
    joined = np.arange(0, field.n_nodes, 3)
    ext = extend_by_prior(field, joined, np.zeros(joined.size), c[np.ix_(joined, joined)], "prior")
    np.testing.assert_allclose(ext.cov_mgal2, c, atol=1e-8 * c.max())
    assert np.all(ext.mean_mgal == 0.0)


def _chain_graph(rng, n_epochs=6, n=3, n_nodes=5):
    """A small linear system like the batch's: an epoch chain (dimension n), nodes with a Vecchia-like prior, and
    rows on one epoch and two nodes; unit noise. Returns (graph, node keys, the dense covariance of the nodes)."""
    import gtsam

    unit = gtsam.noiseModel.Unit.Create
    g = gtsam.GaussianFactorGraph()
    g.push_back(gtsam.JacobianFactor(0, np.eye(n), np.zeros(n), unit(n)))
    for k in range(1, n_epochs):
        g.push_back(gtsam.JacobianFactor(k - 1, -np.eye(n) - 0.1 * rng.standard_normal((n, n)), k, np.eye(n),
                                         np.zeros(n), unit(n)))
    nodes = list(range(100, 100 + n_nodes))
    g.push_back(gtsam.JacobianFactor(nodes[0], np.eye(1), np.zeros(1), unit(1)))
    for i in range(1, n_nodes):
        g.push_back(gtsam.JacobianFactor(nodes[i], np.eye(1) / 0.6, nodes[i - 1], -0.8 * np.eye(1) / 0.6,
                                         np.zeros(1), unit(1)))
    for k in range(n_epochs):
        i = k % (n_nodes - 1)
        g.push_back(gtsam.JacobianFactor(k, rng.standard_normal((1, n)), nodes[i], -0.7 * np.eye(1), nodes[i + 1],
                                         -0.3 * np.eye(1), np.zeros(1), unit(1)))
    order = gtsam.Ordering()
    for k in [*range(n_epochs), *nodes]:
        order.push_back(k)
    full = np.linalg.inv(g.hessian(order)[0])
    return g, nodes, full[n * n_epochs:, n * n_epochs:]


def test_the_qr_joint_marginal_is_the_dense_inverse_and_gtsams():
    from rapins_grav.estimation.node_posterior import _joint_marginal, schur_covariance

    g, nodes, ref = _chain_graph(np.random.default_rng(0))
    c = schur_covariance(g, nodes)
    np.testing.assert_allclose(c, ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(c, _joint_marginal(g, nodes), rtol=1e-9, atol=1e-12)


def test_the_joint_marginal_where_gtsams_cholesky_fails(monkeypatch):
    """The 3 h stock survey of seed 2: GTSAM's Marginals reports an indeterminant system; the node posterior is
    still the joint one (by QR), and its node sigmas are the batch's per-node marginals (its QR Bayes tree)."""
    import rapins_grav.estimation.batch as batch
    from rapins_grav.estimation import node_posterior as npo
    from rapins_grav.mission.map_posterior import FILE_NAME
    from rapins_grav.studies import map_chain as mc

    seen = []

    def record(graph, keys, scale, mean, sd):
        with pytest.raises(RuntimeError):
            npo._joint_marginal(graph, [int(k) for k in keys])
        post = npo.joint_from_graph(graph, keys, scale, mean, sd)
        seen.append((post, np.asarray(sd)))
        return post

    monkeypatch.setattr(batch, "joint_from_graph", record)
    r = mc.run_mission(mc.SURVEY, 2, ["duration_h=3"])
    (post, sd), = seen
    assert post.joint and "QR" in post.source
    np.testing.assert_allclose(post.sd_mgal, sd, rtol=1e-6)
    assert "QR" in r.products[FILE_NAME].attrs["node_posterior"]
