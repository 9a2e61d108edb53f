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


def test_bound_track_is_the_runs_track_at_the_samples_it_keeps():
    """The planned route sampled every `track_stride` steps: the same latitude, velocity and heading at its samples,
    the longitude within 1 cm (midpoint integration over the longer step), and a bound equal to the bound along the
    track at every step (traj=) to 1e-6."""
    from rapins_grav.ins.trajectory import sample_plan, sample_times
    from rapins_grav.mission.predict import bound_track, predict_scenario, track_stride

    sc = _short_survey()
    traj, tm, stride = bound_track(sc)
    assert stride == 30                                   # epochs every 60 s, readings every 30 s at 1 s steps
    full = sample_plan(sc.route.plan, sample_times(sc.step_s, sc.duration_s))
    for name in ("lat_rad", "vel_e", "vel_n", "heading_rad", "heading_rate", "speed"):
        np.testing.assert_array_equal(getattr(traj, name), getattr(full, name)[::stride], err_msg=name)
    assert np.abs(traj.lon_rad - full.lon_rad[::stride]).max() * 6.4e6 < 0.01
    assert np.all(np.isin(np.rint(tm / sc.step_s).astype(int), np.arange(0, full.time_s.size, stride)))
    a = predict_scenario(sc, seed=3)
    b = predict_scenario(sc, seed=3, traj=full)
    assert a.epoch_time_s.tolist() == b.epoch_time_s.tolist()
    np.testing.assert_allclose(a.smoothing, b.smoothing, rtol=1e-6, atol=0)
    np.testing.assert_allclose(a.filtering, b.filtering, rtol=1e-6, atol=0)
    # readings off the coarse grid, or epoch pieces between steps: every step
    assert track_stride(sc, full.time_s, tm + 1.0) == 1
    assert track_stride(sc, full.time_s, tm) == 30 and track_stride(sc, full.time_s[:-7], tm) == 1


def test_prediction_call_imports_nothing_beyond_the_preload():
    """`against_run` times the call after PRELOAD: a prediction's call that imported a module of its own would
    bill its import as arithmetic (a fresh process, as the measurement's)."""
    import subprocess
    import sys

    code = ("import importlib, sys\n"
            "from rapins_grav.studies.prediction_check import PRELOAD\n"
            "[importlib.import_module(m) for m in PRELOAD]\n"
            "from rapins_grav.mission.config import load_scenario\n"
            "from rapins_grav.mission.predict import predict_scenario\n"
            f"cfg = load_scenario({str(ROOT / 'scenarios' / 'survey_lawnmower.toml')!r}, ['duration_h=0.5'])\n"
            "before = set(sys.modules)\n"
            "predict_scenario(cfg)\n"
            "print(sorted(m for m in set(sys.modules) - before if m.startswith('rapins_grav')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
