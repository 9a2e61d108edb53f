"""The processed gravimeter noise as a shaping-filter state (estimation.gravimeter_noise): the discretized process
against the processing filter's own autocorrelation, the readings off their epoch, the layout and the option's
assembly into a FusionProblem."""

from __future__ import annotations

import numpy as np
import pytest

from rapins_grav.estimation.gravimeter_noise import ShapingFilter
from rapins_grav.gravity.gravimeter import GravimeterConfig
from rapins_grav.gravity.gravimeter_filter import processed_noise_autocorrelation
from rapins_grav.ins.state_layout import INS

LAGS_S = np.arange(0.0, 601.0, 10.0)
# The continuous cascade against the filter at its 1 s processing step: the poles agree exactly (exp(-dt / tau_s)),
# the sections' gains to O((dt / tau_s)^2), i.e. ~1e-4 for the defaults; 2e-3 leaves a factor 10 and still fails for
# a section time constant off by 1 % (checked below).
RHO_ATOL = 2e-3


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
