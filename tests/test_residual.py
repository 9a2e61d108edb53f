"""The residual a real map omits (gravity.residual): Tscherning & Rapp's degree variances as published, the
realization's variance and correlation as specified, only over the track's corridor, within the cost budget
(5 s, 1 GB for a 24 h mission), reproducible from its seed."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from rapins_grav.errors import InputError
from rapins_grav.gravity import residual as R


def test_tscherning_rapp_model_4_as_published():
    """Tscherning & Rapp (1974, OSU report 208): the model's degree variances sum to the point anomaly variance
    they fitted, 1795 mGal^2 (with c_2 = 7.5 mGal^2), on the 6371 km sphere with a Bjerhammar sphere of 6369.8 km."""
    c = R.tscherning_rapp_degree_variances(np.arange(0, 1_000_001))
    assert c[0] == c[1] == 0.0 and c[2] == 7.5
    assert float(np.sum(c)) == pytest.approx(1795.0, rel=2e-3)
    assert R.TR_RADIUS_M * math.sqrt(R.TR_S) == pytest.approx(6369.8e3, abs=0.1e3)
    # what a degree-360 and a degree-120 model omit
    assert math.sqrt(float(np.sum(c[361:]))) == pytest.approx(25.21, abs=0.01)
    assert math.sqrt(float(np.sum(c[121:]))) == pytest.approx(31.93, abs=0.01)


def _track(lat0, lon0, lat1, lon1, n=4000):
    return np.radians(np.linspace(lat0, lat1, n)), np.radians(np.linspace(lon0, lon1, n))


def _row_correlation(a: np.ndarray, lag: int) -> float:
    a = a - a.mean()
    return float(np.mean(a[:, :-lag] * a[:, lag:]) / np.mean(a * a))


@pytest.mark.parametrize("spec, lat", [(R.ResidualSpec("tscherning_rapp", None, None, 360), 25.0),
                                       (R.ResidualSpec("markov2", 4.0, 6.0), 25.0)])
def test_realizations_have_the_specified_variance_and_correlation(spec, lat):
    """Over 4 seeds on a 400 km x 200 km corridor: the variance within 6 % of the resolved band's, the correlation
    at the half-value distance within 0.06 of 1/2 (along east-west rows)."""
    la, lo = _track(lat, 128.0, lat + 1.8, 132.0)
    var, corr = [], []
    for seed in range(4):
        ds, st = R.synthesize_residual(spec, la, lo, seed=seed)
        v = ds["dg"].values
        var.append(np.var(v))
        dx = math.radians(float(ds.lon[1] - ds.lon[0])) * 6378137.0 * math.cos(math.radians(lat + 0.9))
        corr.append(_row_correlation(v, int(round(st.half_value_km * 1e3 / dx))))
    assert math.sqrt(np.mean(var)) == pytest.approx(st.sigma_mgal, rel=0.06)     # measured: +1.2 %, -0.6 %
    assert abs(np.mean(corr) - 0.5) < 0.06                                      # measured: 0.504, 0.497
    if spec.kind == "tscherning_rapp":
        assert st.sigma_mgal == pytest.approx(25.21, abs=0.05) and 5.0 < st.half_value_km < 12.0
        assert st.spacing_m == 1000.0 and st.resolved_fraction > 0.999
    else:
        assert st.half_value_km == 6.0
    # deflections come from the same potential: isotropic, a few arcsec for this spectrum
    assert 0.7 < float(ds["xi"].std() / ds["eta"].std()) < 1.4 and float(ds["xi"].std()) > 0.5


def test_only_the_corridor_is_kept_and_the_cost_is_bounded():
    """The 24 h route of scenarios/real_egm96_philippine_sea.toml (690 km, diagonal): the residual grid covers the
    track's box plus the margin, and its synthesis stays far inside 1 GB (measured: ~70 MB, 0.4-1.8 s; the timed
    figure is `rapins-grav bench --real`)."""
    la, lo = _track(27.4, 128.5, 24.0, 134.2, 86_400)
    tracemalloc.start()
    try:
        ds, st = R.synthesize_residual(R.ResidualSpec("tscherning_rapp", None, None, 360), la, lo, seed=7)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1e9 / 4
    assert st.nodes < 2_000_000
    m_lat = R.CORRIDOR_MARGIN_KM / 111.0
    assert float(ds.lat.min()) == pytest.approx(24.0 - m_lat, abs=0.01)
    assert 27.4 + m_lat - 0.01 <= float(ds.lat.max()) <= 27.4 + m_lat + 0.02
    assert float(ds.lon.min()) == pytest.approx(128.5 - R.CORRIDOR_MARGIN_KM / 101.0, abs=0.02)


def test_reproducible_from_the_seed():
    la, lo = _track(24.0, 130.0, 24.5, 131.0, 100)
    spec = R.ResidualSpec("tscherning_rapp", 10.0, None, 360)       # rescaled to 10 mGal
    a, st = R.synthesize_residual(spec, la, lo, seed=11)
    b, _ = R.synthesize_residual(spec, la, lo, seed=11)
    c, _ = R.synthesize_residual(spec, la, lo, seed=12)
    assert np.array_equal(a["dg"].values, b["dg"].values) and not np.allclose(a["dg"].values, c["dg"].values)
    assert st.sigma_mgal == pytest.approx(10.0, rel=1e-3)


@pytest.mark.parametrize("kwargs", [dict(kind="kriging"), dict(kind="markov2", sigma_mgal=0.0, half_value_km=3.0),
                                    dict(kind="tscherning_rapp")])
def test_bad_specs(kwargs):
    with pytest.raises(InputError):
        R.ResidualSpec(**kwargs)
