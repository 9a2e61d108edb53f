"""Fault injection and the map blunder screen (gravity.faults, gravity.screening): detection and repair on
synthetic fields, calibration of the repair sigma, no cascade on a sharp real feature, and the navigation ratio
faulty / clean on the survey."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rapins_grav.errors import InputError
from rapins_grav.gravity.faults import blunder_map, outlier_readings
from rapins_grav.gravity.screening import screen_map, screen_readings
from rapins_grav.mission.config import load_scenario
from rapins_grav.mission.run import run_scenario

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"


def _field(n=160, length_nodes=6.0, sigma=25.0, seed=0):
    """A band-limited random field (mGal) on an n x n grid: white noise low-passed by a Gaussian of 1/e radius
    `length_nodes`, scaled to `sigma`."""
    rng = np.random.default_rng(seed)
    k = np.fft.fftfreq(n)
    kk = np.hypot(*np.meshgrid(k, k, indexing="ij"))
    f = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * np.exp(-(np.pi * kk * length_nodes) ** 2)))
    return sigma * f / f.std()


def test_clean_field_is_left_alone():
    """A clean band-limited field (sigma 25 mGal, 1/e radius 6 nodes): under 0.3 % of the nodes are flagged (a
    4-sigma test on ~25 600 LOO residuals with heavy-tailed local curvature; 43 measured on seed 0) and the soft
    repair moves none of them by more than 0.05 sigma (the posterior P of a flagged clean node is small); unflagged
    nodes are returned bit for bit."""
    for seed in range(3):
        v = _field(seed=seed)
        s = screen_map(v)
        assert s.flagged.mean() < 3e-3, s.flagged.sum()
        assert np.max(np.abs(s.repaired - v)) < 0.05 * 25.0, np.max(np.abs(s.repaired - v))
        assert np.array_equal(s.repaired[~s.flagged], v[~s.flagged])


@pytest.mark.parametrize("fraction,mgal", [(0.05, 20.0), (0.01, 20.0)])
def test_blunders_found_and_repaired(fraction, mgal):
    """Blunders of 20 mGal (a node's LOO prediction error here is ~0.1 mGal) are found, false flags stay under
    0.5 % of the nodes, and away from the grid's outer two rows (one-sided windows; in a run the screened region
    extends >= 120 km beyond the track) the repaired map is within 2 % of the blunders' RMS of the clean one."""
    v = _field(seed=1)
    vb, mask = blunder_map(v, fraction, mgal, np.random.default_rng(7))
    s = screen_map(vb)
    inner = (slice(2, -2), slice(2, -2))
    assert np.sum((s.flagged & mask)[inner]) >= 0.995 * mask[inner].sum()   # misses: outer rows only (7 of 1243)
    assert np.sum(s.flagged & ~mask) <= 0.005 * v.size
    rms_before = np.sqrt(np.mean((vb - v)[inner] ** 2))
    assert np.sqrt(np.mean((s.repaired - v)[inner] ** 2)) < 0.02 * rms_before


def test_repair_sigma_is_calibrated():
    """|repair error| / fill sigma over the replaced nodes has the median of |N(0,1)| (0.674) within 25 % and its
    90th percentile (1.645) within 30 %."""
    v = _field(seed=2, length_nodes=4.0)
    vb, mask = blunder_map(v, 0.05, 20.0, np.random.default_rng(3))
    s = screen_map(vb)
    r = np.abs(s.repaired - v)[s.flagged] / s.fill_sigma_mgal[s.flagged]
    assert abs(np.median(r) / 0.674 - 1) < 0.25, np.median(r)
    assert abs(np.percentile(r, 90) / 1.645 - 1) < 0.30, np.percentile(r, 90)


@pytest.mark.parametrize("radius_nodes", [2.0, 2.5, 3.0, 4.0])
@pytest.mark.parametrize("amplitude_mgal", [60.0, -60.0])
def test_sharp_feature_does_not_cascade(radius_nodes, amplitude_mgal):
    """A seamount-like bump (1/e radius 2-4 nodes, +-60 mGal) on a smooth background is a real feature: the peak
    region may be flagged (the quadratic LOO fit cannot follow a radius-2 peak; 26 nodes measured) but the first-round
    rule stops a cascade down the flanks, and the soft repair changes the map by under 1 % of the amplitude
    (0.16 % measured at radius 2, nothing from radius 3)."""
    n = 120
    yy, xx = np.mgrid[:n, :n]
    bump = amplitude_mgal * np.exp(-((xx - 60) ** 2 + (yy - 60) ** 2) / radius_nodes ** 2)
    v = _field(n=n, length_nodes=10.0, sigma=3.0, seed=4) + bump
    s = screen_map(v)
    assert s.flagged.sum() <= 40, s.flagged.sum()
    assert np.max(np.abs(s.repaired - v)) < 0.01 * abs(amplitude_mgal)


def _processed_series(seed, n=2000, dt_s=30.0):
    """A processed-gravimeter-like series (mGal) every dt_s: a field signal along the track (random walk smoothed
    over ~10 min, 0.5-1 mGal per reading) plus 0.7 mGal white sensor noise at 1 s, both through the gravimeter's
    two first-order 120 s lags, sampled every dt_s."""
    rng = np.random.default_rng(seed)
    m = int(n * dt_s)
    x = np.cumsum(rng.standard_normal(m)) * 0.03 + 0.7 * rng.standard_normal(m)
    for _ in range(2):
        a = 1.0 / 120.0
        y = np.empty(m)
        acc = x[0]
        for i in range(m):   # 60 000 samples: fine in a test
            acc += a * (x[i] - acc)
            y[i] = acc
        x = y
    return x[::int(dt_s)]


@pytest.mark.parametrize("mgal", [2.0, 5.0, 20.0])
def test_reading_outliers_found(mgal):
    """Processed readings (low-passed, so a reading differs from its neighbours' prediction by ~0.1 mGal): no clean
    reading is flagged on a clean series, and 5 % outliers of 2-20 mGal are all found with at most 2 % of the clean
    readings left out with them (neighbours of outlier pairs; measured 0-1 % on the simulated survey)."""
    v = _processed_series(seed=int(mgal))
    assert not screen_readings(v).any()
    vb, hit = outlier_readings(v, 0.05, mgal, np.random.default_rng(5))
    f = screen_readings(vb)
    assert np.all(f[hit]), (hit & ~f).sum()
    assert (f & ~hit).sum() <= 0.02 * v.size


def test_fault_draws_are_seeded_and_sized():
    rng = np.random.default_rng(0)
    v = np.zeros((300, 300))
    vb, mask = blunder_map(v, 0.05, 20.0, rng)
    assert abs(mask.mean() - 0.05) < 0.005 and set(np.unique(np.abs(vb[mask]))) == {20.0}
    d, hit = outlier_readings(np.zeros(10000), 0.05, 20.0, np.random.default_rng(1))
    assert abs(hit.mean() - 0.05) < 0.01 and abs(d[hit].mean()) < 2.0   # random signs


def test_fault_fraction_above_one_is_rejected():
    cfg = load_scenario(SURVEY, ["duration_h=1", "faults.map_blunder_fraction=1.5"])
    with pytest.raises(InputError, match="faults.map_blunder_fraction"):
        run_scenario(cfg, seed=1)


def _rms(overrides, seed):
    r = run_scenario(load_scenario(SURVEY, ["duration_h=6", "output.figures=false", *overrides]), seed=seed)
    return r.summary["batch"]["position_error_m"]["rms"], r.summary


def test_map_blunders_do_not_break_the_survey():
    """5 % of the map's nodes off by +-20 mGal: with the screen the batch RMS stays within 1.3 x the clean run's
    (10 seeds at 8 h: median 1.0x, see docs/robustness.md); without it the same seed is several times worse."""
    blunders = ["faults.map_blunder_fraction=0.05", "faults.map_blunder_mgal=20"]
    clean, _ = _rms([], 2)
    faulty, summ = _rms(blunders, 2)
    unscreened, _ = _rms(blunders + ["fusion.map_screening=false", "fusion.estimators=['batch']"], 2)
    assert faulty <= 1.3 * clean, (faulty, clean)
    assert unscreened > 2.0 * clean, (unscreened, clean)
    ms = summ["map_screening"]
    assert ms["injected_flagged"] >= 0.99 * ms["injected_in_region"] and ms["false_flags"] < 0.01 * ms["nodes_screened"]


def test_gravimeter_outliers_do_not_break_the_survey():
    """5 % of the readings off by +-20 mGal on the 8 h survey: with the reading screen the batch RMS is within
    1.05 x the clean run's and every outlier is found. Over seeds 1-10 the ratio was 0.86-1.024 with the screen and
    0.86-1.21 (median 1.03) with the Huber kernel alone (`python -m rapins_grav.studies.robustness`); two seeds here,
    not the worst one picked."""
    out = ["faults.gravimeter_outlier_fraction=0.05", "faults.gravimeter_outlier_mgal=20"]
    batch = ["duration_h=8", "fusion.estimators=['batch']"]
    for seed in (1, 2):
        clean, _ = _rms(batch, seed)
        faulty, summ = _rms(batch + out, seed)
        assert faulty <= 1.05 * clean, (seed, faulty, clean)
        rs = summ["reading_screening"]
        assert rs["injected_flagged"] == rs["injected"] and rs["false_flags"] <= 0.02 * rs["readings_screened"]


def test_screen_applies_only_to_maps_that_oversample_their_field():
    """field_length_nodes (robust std / gradient std, nodes) separates oversampled maps from coarse ones whatever
    the blunders: a field of 1/e radius 6 nodes is above MIN_LENGTH_NODES clean and with 5 % +-20 mGal blunders; one
    of radius 1.2 nodes (a 5' map of a seamount field) is below it."""
    from rapins_grav.gravity.screening import MIN_LENGTH_NODES, field_length_nodes

    smooth, coarse = _field(seed=3, length_nodes=6.0), _field(seed=3, length_nodes=1.2)
    bad, _ = blunder_map(smooth, 0.05, 20.0, np.random.default_rng(1))
    assert field_length_nodes(smooth) > MIN_LENGTH_NODES and field_length_nodes(bad) > MIN_LENGTH_NODES
    assert field_length_nodes(coarse) < MIN_LENGTH_NODES
    assert abs(field_length_nodes(bad) / field_length_nodes(smooth) - 1) < 0.15
