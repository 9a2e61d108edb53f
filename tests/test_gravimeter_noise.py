"""The processed gravimeter noise as a shaping-filter state (estimation.gravimeter_noise): the discretized process
against the processing filter's own autocorrelation, the readings off their epoch, the layout and the option's
assembly into a FusionProblem."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rapins_grav.estimation.gravimeter_noise import ShapingFilter
from rapins_grav.gravity.gravimeter import GravimeterConfig
from rapins_grav.gravity.gravimeter_filter import processed_noise_autocorrelation
from rapins_grav.ins.state_layout import INS

ROOT = Path(__file__).resolve().parents[1]
LAGS_S = np.arange(0.0, 601.0, 10.0)
# The continuous cascade against the filter at its 1 s processing step: the poles agree exactly (exp(-dt / tau_s)),
# the sections' gains to O((dt / tau_s)^2), 2e-5 for the defaults; 2e-4 leaves a factor 10 and fails for
# a section time constant off by 1 % (checked below).
RHO_ATOL = 2e-4


@pytest.mark.parametrize("order, tau_s", [(1, 60.0), (2, 120.0), (3, 200.0)])
def test_shaping_process_reproduces_the_processed_noise(order, tau_s):
    g = GravimeterConfig(noise_mgal=0.7, filter_order=order, filter_time_constant_s=tau_s)
    sf = ShapingFilter.of_gravimeter(g, g.noise_mgal)
    rho = processed_noise_autocorrelation(g, LAGS_S, 1.0)
    # the discretized process, propagated from its stationary covariance, at the lags
    phi, q = sf.discretize(np.full(LAGS_S.size - 1, 10.0))
    P = [sf.stationary_covariance()]
    cross = [P[0]]                       # E[s(t + L) s(t)^T] = Phi(L) P
    for k in range(phi.shape[0]):
        P.append(phi[k] @ P[-1] @ phi[k].T + q[k])
        cross.append(phi[k] @ cross[-1])
    P, cross = np.array(P), np.array(cross)
    np.testing.assert_allclose(P[:, -1, -1], g.noise_mgal ** 2, rtol=1e-9)       # stationary: the variance stays
    np.testing.assert_allclose(cross[:, -1, -1] / g.noise_mgal ** 2, rho, atol=RHO_ATOL)
    np.testing.assert_allclose(sf.autocorrelation(LAGS_S), rho, atol=RHO_ATOL)
    off = ShapingFilter(sf.order, 1.01 * sf.section_time_constant_s, sf.noise_mgal)
    assert np.max(np.abs(off.autocorrelation(LAGS_S) - rho)) > RHO_ATOL         # the tolerance can fail


def test_a_reading_off_its_epoch():
    sf = ShapingFilter.of_gravimeter(GravimeterConfig(), 0.5)
    P = sf.stationary_covariance()
    rows, var = sf.reading_rows([-30.0, 0.0, 30.0])
    np.testing.assert_allclose(rows[1], np.eye(sf.order)[-1])
    assert var[1] == 0.0
    rho30 = sf.autocorrelation(30.0)[0]
    # either side: the row's covariance with the output at the epoch is rho(30) sigma^2, and the row's variance
    # plus the residual is sigma^2 (the reading's variance)
    for j in (0, 2):
        assert rows[j] @ P[:, -1] == pytest.approx(rho30 * 0.25, rel=1e-9)
        assert rows[j] @ P @ rows[j] + var[j] == pytest.approx(0.25, rel=1e-9)
    assert var[0] == pytest.approx(var[2], rel=1e-6)
    assert 0.0 < var[0] < 0.1 * 0.25


def test_layout_block():
    lay = INS.with_gravimeter_noise(2).with_map_error(("emap",), ("mGal",))
    assert lay.names[INS.size:] == ("gn1", "gn2", "emap")
    assert lay.gravimeter_noise == slice(INS.size, INS.size + 2)
    assert lay.gravimeter_noise_output == INS.size + 1 and lay.emap == INS.size + 2
    assert INS.gravimeter_noise.start == INS.gravimeter_noise.stop
    with pytest.raises(ValueError):
        INS.with_map_error(("emap",), ("mGal",)).with_gravimeter_noise(2)


def _demo_parts(mode: str):
    """The ProblemParts of a 1.5 h demo run (seed 1) with fusion.gravimeter_noise = `mode` (no solver runs), at the
    zero-frequency white levels (with the equivalent-information levels the other terms' levels depend on whether
    the gravimeter term is in the white budget, `noise_levels.information_levels`)."""
    from types import SimpleNamespace

    import rapins_grav as rg
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.measurement import build_problem
    from rapins_grav.mission.run import simulate

    sc = check_scenario(rg.load_scenario(ROOT / "scenarios" / "gravity_demo.toml",
                                         ["duration_h=1.5", "output.figures=false",
                                          f'fusion.gravimeter_noise="{mode}"',
                                          'fusion.noise_levels="zero_frequency"']))
    sim = simulate(sc, 1, SimpleNamespace(step=lambda label: None), {})
    return build_problem(sc, nav=sim.nav, env=sim.env, meas=sim.meas, gains=sim.gains)


def test_the_option_assembles_the_shaping_states():
    """The problem with fusion.gravimeter_noise = "shaping": the block after the INS states (before emap in the
    temporal twin), its stationary prior, its exact transitions, the readings' rows on it, and no gravimeter term in
    the white budget; "inflated" (the default) leaves the problem as it was."""
    off, on = _demo_parts("inflated"), _demo_parts("shaping")
    po, pn = off.problem, on.problem
    assert pn.n_states == po.n_states + 2 and pn.state_names[-2:] == ("gn1", "gn2")
    assert on.temporal.state_names[-3:] == ("gn1", "gn2", "emap")
    assert on.temporal_streamed.transition[0].shape == (27, 27)
    gn = slice(po.n_states, pn.n_states)
    np.testing.assert_array_equal(pn.transition[:, :po.n_states, :po.n_states], po.transition)
    sf = ShapingFilter.of_gravimeter(GravimeterConfig(noise_mgal=0.5), 0.5)   # the demo's gravimeter
    np.testing.assert_allclose(pn.prior_cov[gn, gn], sf.stationary_covariance(), rtol=1e-12)
    np.testing.assert_allclose(pn.transition[0, gn, gn], sf.discretize([60.0])[0][0], rtol=1e-12)
    rows, resid = sf.reading_rows(pn.meas_time_s - pn.epoch_time_s[pn.meas_epoch])
    np.testing.assert_allclose(pn.meas_linear[:, gn], rows, rtol=1e-12)
    np.testing.assert_allclose(pn.meas_linear[:, :po.n_states], po.meas_linear, rtol=1e-12)
    inflated = 0.5 ** 2 * off.noise["gravimeter_inflation"] ** 2
    np.testing.assert_allclose(pn.meas_sigma_mgal ** 2, po.meas_sigma_mgal ** 2 - inflated + resid, rtol=1e-9)
    assert on.noise["gravimeter_inflation"] == 0.0 and "gravimeter_noise" not in off.noise


@pytest.mark.slow
def test_shaping_raises_the_pooled_ratio_toward_two():
    """Mission 2 of the map chain on the stock map (studies.map_chain; seeds 101-103, batch): the inflated white
    model's sigma is conservative (pooled 2 E[err^2] / E[sigma^2] below 2, docs/map_learning.md); the shaping states
    lower the sigma on every seed and bring the pooled ratio closer to 2."""
    import rapins_grav as rg
    from rapins_grav.studies.map_chain import COMMON, M2_ROUTE, RACETRACK

    pooled, sig = {}, {}
    for mode in ("inflated", "shaping"):
        e2, s2 = [], []
        for seed in (101, 102, 103):
            sets = [c for c in COMMON if "map_posterior" not in c] + M2_ROUTE + [
                'fusion.estimators=["batch"]', f'fusion.gravimeter_noise="{mode}"',
                'fusion.noise_levels="zero_frequency"']
            b = rg.run_scenario(rg.load_scenario(RACETRACK, sets), seed=seed).summary["batch"]
            e2.append(b["position_error_m"]["rms"] ** 2)
            s2.append(b["sigma_m_rms"] ** 2)
        pooled[mode], sig[mode] = 2 * np.mean(e2) / np.mean(s2), np.sqrt(s2)
    assert pooled["inflated"] < 2.0
    assert np.all(sig["shaping"] < sig["inflated"])
    assert abs(pooled["shaping"] - 2.0) < abs(pooled["inflated"] - 2.0)


def test_the_measurement_reads_the_output_state():
    """h(x) adds the shaping filter's output, with coefficient 1 in the rows (finite difference of the full h)."""
    from rapins_grav.estimation.measurement_model import measurement_function, measurement_linear

    lay = INS.with_gravimeter_noise(2).with_map_error(("emap",), ("mGal",))
    track = (np.array([0.5]), np.array([-100.0]), np.array([3.0]), np.array([1.0]))
    c = measurement_linear(*track, lay)
    assert c[0, lay.index("gn2")] == 1.0 and c[0, lay.index("gn1")] == 0.0
    flat = lambda lat, lon: (np.full(np.shape(lat), 10.0), 0.0, 0.0)   # noqa: E731
    x = np.zeros((2, lay.size))
    x[1, lay.index("gn2")] = 0.3
    x[:, lay.index("gn1")] = 5.0                                       # a state the reading does not see
    h = measurement_function(x, track[0], np.array([2.3]), track[1], track[2], track[3], flat, lay)
    assert h[1] - h[0] == pytest.approx(0.3, rel=1e-12)
