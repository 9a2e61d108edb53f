"""A seed names one mission: the first T hours of a mission are the same whatever its `duration_h`.

Every stochastic process draws from its own sub-stream, one sample per step in time order, and every per-sample
computation of the simulation depends only on that sample's inputs (docs/conventions.md, "Random streams"). So the
comparisons here are exact (bit for bit), not within a tolerance: any n-dependence, even in the last bit, fails.
The estimators are not covered: a smoother uses the whole record by construction, and the fixed-lag smoother's
map-error nodes and noise budget are set up from the whole INS track (stated in docs/conventions.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rapins_grav.gravity.faults import outlier_readings
from rapins_grav.gravity.gravimeter import GravimeterConfig, read_gravimeter
from rapins_grav.ins import processes as proc
from rapins_grav.mission.scenario import sensor_spec
from rapins_grav.ins.sensors import realize_sensor_errors, stream
from rapins_grav.mission.config import SCHEMA, _resolve

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("draw", [
    lambda n, rng: proc.gauss_markov(0.3, 50.0, 1.0, n, rng),
    lambda n, rng: proc.wiener(0.01, 1.0, n, rng),
    lambda n, rng: proc.white(2.0, n, rng),
], ids=["gauss_markov", "wiener", "white"])
def test_each_process_is_prefix_consistent(draw):
    short = draw(100, np.random.default_rng(5))
    long_ = draw(1000, np.random.default_rng(5))
    np.testing.assert_array_equal(short, long_[:100])


def test_gauss_markov_starts_stationary_from_its_first_draw():
    # x0 is the first standard normal times sigma: over 4000 series its variance is sigma^2 within 4.5 sigma of the
    # variance estimator (relative sampling sigma sqrt(2/4000) = 2.2 %)
    x0 = np.array([proc.gauss_markov(0.3, 50.0, 1.0, 3, np.random.default_rng(s))[0] for s in range(4000)])
    assert abs(np.var(x0) / 0.09 - 1.0) < 4.5 * np.sqrt(2.0 / 4000)


def test_sensor_errors_of_a_short_mission_are_the_start_of_a_long_one():
    raw = {"gyro": {"level": {"bias_sigma_deg_per_h": 0.01, "markov_sigma_deg_per_h": 0.01,
                              "random_walk_deg_per_h_per_sqrt_h": 0.001, "arw_deg_per_sqrt_h": 0.002},
                    "rate": {"markov_sigma_deg_per_h": 1.0, "markov_tau_h": 0.02}},
           "accelerometer": {"bias_sigma_ug": 20.0, "random_walk_ug_per_sqrt_h": 5.0, "vrw_ug_per_sqrt_hz": 10.0},
           "log": {"current_sigma_m_s": 0.1, "noise_m_s": 0.05, "tidal_amplitude_m_s": 0.05},
           "depth_gauge": {"noise_m": 0.1}}
    cfg = _resolve(raw, SCHEMA, "", "<test>")
    cfg["_source"] = "<test>"
    t = np.arange(0.0, 7200.0, 1.0)
    depth = np.full(t.size, 100.0)
    short = realize_sensor_errors(sensor_spec(cfg, "<test>"), t[:600], depth[:600], 5.0, seed=11)
    long_ = realize_sensor_errors(sensor_spec(cfg, "<test>"), t, depth, 5.0, seed=11)
    for name in ("gyro_drift", "accel_bias", "current_e", "current_n", "log_noise", "depth_meas"):
        np.testing.assert_array_equal(getattr(short, name), getattr(long_, name)[:600], err_msg=name)
    for name in ("gyro_bias", "gyro_scale", "accel_bias_const", "accel_scale", "log_scale"):
        np.testing.assert_array_equal(getattr(short, name), getattr(long_, name), err_msg=name)


def test_gravimeter_reading_and_outliers_are_prefix_consistent():
    cfg = GravimeterConfig(noise_mgal=0.7, random_walk_mgal_per_sqrt_h=0.1)
    t = np.arange(0.0, 3000.0, 1.0)
    f = np.full(t.size, 9.79)
    short = read_gravimeter(t[:500], f[:500], cfg, stream(3, "gravimeter"))
    long_ = read_gravimeter(t, f, cfg, stream(3, "gravimeter"))
    np.testing.assert_array_equal(short, long_[:500])
    dg = np.zeros(400)
    a, ma = outlier_readings(dg[:40], 0.2, 20.0, stream(3, "gravimeter_faults"))
    b, mb = outlier_readings(dg, 0.2, 20.0, stream(3, "gravimeter_faults"))
    np.testing.assert_array_equal(a, b[:40])
    np.testing.assert_array_equal(ma, mb[:40])


def _run(scenario: str, hours: float, seed: int):
    import rapins_grav as rg

    sets = [f"duration_h={hours}", "output.figures=false"]
    return rg.run_scenario(rg.load_scenario(ROOT / "scenarios" / scenario, sets), seed=seed).dataset


def _assert_prefix(short, long_, names):
    for name in names:
        a, b = short[name], long_[name]
        assert a.dims == b.dims, name
        b = b.isel({d: slice(0, a.sizes[d]) for d in a.dims})
        np.testing.assert_array_equal(a.values, b.values, err_msg=name)


def test_first_hour_of_paper_damped_is_the_one_hour_mission():
    """Every numeric variable of result.nc, bit for bit: the 1 h mission and the first hour of the 24 h one."""
    short, long_ = _run("paper_damped.toml", 1, 1), _run("paper_damped.toml", 24, 1)
    names = [n for n in short.variables if short[n].dtype.kind in "fiu"]
    assert "err_north_ins" in names and "err_pitch" in names and len(names) > 20
    _assert_prefix(short, long_, names)
    assert long_.sizes["time"] > 20 * short.sizes["time"]


def test_simulation_of_a_short_survey_is_the_start_of_a_long_one():
    """Truth, sensors, INS, gravity and the gravimeter along the 2 h survey equal the first 2 h of the 3 h survey.
    The last processed readings of the short run are missing (NaN): the processing filter's delay compensation
    needs raw data up to t + delay, which the short mission does not have."""
    short, long_ = _run("survey_lawnmower.toml", 2, 4), _run("survey_lawnmower.toml", 3, 4)
    names = [n for n in short.variables if "time" in short[n].dims and short[n].dtype.kind in "fiu"
             and n != "dg_meas"]
    assert {"err_north_ins", "lat_ins", "dg_true"} <= set(names), names
    _assert_prefix(short, long_, names)
    a, b = short["dg_meas"].values, long_["dg_meas"].values[:short.sizes["time"]]
    ok = np.isfinite(a)
    assert ok.sum() > 0.8 * a.size  # the filter's start-up (the first ~10 min) is NaN in both
    np.testing.assert_array_equal(a[ok], b[ok])
    np.testing.assert_array_equal(np.isfinite(b[:-5]), ok[:-5])  # the NaNs differ only in the last few readings
