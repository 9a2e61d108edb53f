"""What makes `predict` cheaper than the run leaves its numbers alone: the truth synthesized without deflections has
the same anomaly, in single precision the same to rounding, the bound's environment (`build_environment(map_only=
True)`) carries the run's map to rounding, and the prediction's bounds do not depend on which environment they are
computed from. `against_run` measures a prediction against the run it predicts (slow: three subprocesses) and holds
its bounds to 2 % of the run's."""

from __future__ import annotations

import numpy as np
import pytest

from rapins_grav.gravity.area import load_area
from rapins_grav.gravity.field import synthesize_truth

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("area", ["philippine_sea_rough", "transit_rough_flat_rough", "seamount_chain"])
def test_truth_without_deflections_has_the_same_anomaly(area):
    """Spectral (periodic), zoned (tapered) and geological (Parker) fields, at a coarse spacing."""
    a = load_area(area)
    full = synthesize_truth(a, spacing_m=2000.0)
    dg = synthesize_truth(a, spacing_m=2000.0, deflections=False)
    assert set(dg.data_vars) == {"dg"} and {"xi", "eta"} <= set(full.data_vars)
    np.testing.assert_array_equal(dg["dg"].values, full["dg"].values)
    assert dg.attrs == full.attrs
    single = synthesize_truth(a, spacing_m=2000.0, deflections=False, single=True)
    assert single["dg"].dtype == np.float64 and single.attrs == full.attrs
    scale = float(np.std(full["dg"].values))
    err = np.abs(single["dg"].values - full["dg"].values).max()
    if a.field["kind"] == "spectral":
        assert 0 < err < 1e-5 * scale                   # single-precision rounding, not another realization
    else:
        assert err == 0.0                               # (a geological field's Parker series stays in double)


def _short_survey(hours: float = 2.0):
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.scenario import parse_scenario

    return parse_scenario(load_scenario(ROOT / "scenarios" / "survey_lawnmower.toml", [f"duration_h={hours}"]))


def test_bound_environment_carries_the_runs_map_and_the_same_bounds():
    from rapins_grav.gravity.environment import build_environment
    from rapins_grav.mission.predict import predict_scenario
    from rapins_grav.mission.run import map_seed

    sc = _short_survey()
    full = build_environment(sc.gravity, map_seed(3), sc.source)
    lean = build_environment(sc.gravity, map_seed(3), sc.source, map_only=True)
    # the same map to single-precision rounding of the truth's FFTs (mGal), its error budget to 1e-6
    np.testing.assert_allclose(lean.map["dg"].values, full.map["dg"].values, rtol=0, atol=2e-4)
    assert lean.map.attrs.keys() == full.map.attrs.keys()
    for key in ("interp_error_mgal", "omission_error_mgal"):
        assert abs(lean.map.attrs[key] - full.map.attrs[key]) < 1e-6 * full.map.attrs[key]
    assert abs(lean.map_sigma_mgal - full.map_sigma_mgal) < 1e-6 * full.map_sigma_mgal
    assert lean.truth_xi is None and full.truth_xi is not None
    a = predict_scenario(sc, seed=3)                # its own (map_only) environment
    b = predict_scenario(sc, seed=3, env=full)      # the run's whole environment
    np.testing.assert_allclose(a.sigma_smoothing_m, b.sigma_smoothing_m, rtol=1e-5)
    np.testing.assert_allclose(a.sigma_filtering_m, b.sigma_filtering_m, rtol=1e-5)
    assert a.smoothing.shape == (a.epoch_time_s.size, 2, 2)
    assert set(a.timing_s["cpu"]) == {"trajectory", "map", "problem", "bounds", "total"}


@pytest.mark.slow
def test_against_run_reports_both_costs_and_bounds():
    from rapins_grav.studies.prediction_check import against_run

    r = against_run(ROOT / "scenarios" / "survey_lawnmower.toml", ["duration_h=2"])
    assert set(r["bound_relative_difference"]) == {"batch", "online"}
    for what in ("predict", "run"):
        assert r[what]["call_cpu_s"] > 0 and r[what]["process_cpu_s"] > r[what]["call_cpu_s"]
    assert r["cpu_ratio"] < 1.0
    assert all(abs(d) < 0.02 for d in r["bound_relative_difference"].values())    # the 2 %
