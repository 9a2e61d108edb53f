"""The classical baselines as selectable estimators of a run (`[fusion].estimators`): every baseline runs on the
same FusionProblem as the factor graph and produces its dataset variables and summary block; the factor graph is at
least as accurate as every baseline on a shortened survey, pooled over seeds; the estimators figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rapins_grav.mission.config import load_scenario
from rapins_grav.errors import InputError
from rapins_grav.mission.run import run_scenario
from rapins_grav.studies.sweep import summary_figures
from rapins_grav.mission import estimators as registry
from rapins_grav.mission import fusion_config as fcm
from rapins_grav.mission import measurement as pl
from rapins_grav.mission.figures import fusion_figures

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"
BASELINES = tuple(e.name for e in registry.registered() if not e.graph)
ALL = "fusion.estimators=['batch','online','tercom','iccp','pmf','ekf']"


@pytest.fixture(scope="module")
def runs():
    """Two seeds of a 6 h survey with every estimator (about 6 s each)."""
    return [run_scenario(load_scenario(SURVEY, ["duration_h=6", ALL]), seed=s) for s in (1, 2)]


def test_every_baseline_has_its_block_and_variables(runs):
    r = runs[0]
    ds, s = r.dataset, r.summary
    for name in BASELINES:
        b = s[name]
        assert set(b["position_error_m"]) == {"rms", "max", "final"}
        assert b["bound"] == "filtering PCRB"
        # the filtering bound is the online solver's
        assert b["pcrb_m_rms"] == pytest.approx(s["online"]["pcrb_m_rms"], rel=1e-12)
        assert np.isfinite(b["nees_mean"]) and b["nees_mean"] > 0
        assert f"estimator_{name}" in s["timing_s"]
        for var, unit in (("lat", "degrees_north"), ("lon", "degrees_east"), ("err_north", "m"), ("err_east", "m"),
                          ("sigma_north", "m"), ("sigma_east", "m")):
            v = ds[f"{var}_{name}"]
            assert v.dims == ("epoch_time",) and v.attrs["units"] == unit
            assert np.all(np.isfinite(v.values)), (name, var)
        # a map-matching estimate: better than nothing, i.e. its RMS over the run below the INS's, on both seeds
        # (not its final error on one seed: TERCOM's windows can end on the search edge, docs/fusion.md)
        for rr in runs:
            ins_rms = float(np.sqrt(np.mean(rr.dataset["err_north_ins_epoch"].values ** 2
                                            + rr.dataset["err_east_ins_epoch"].values ** 2)))
            assert rr.summary[name]["position_error_m"]["rms"] < ins_rms, (name, rr.summary[name], ins_rms)
    # the sweep collects each of them as an estimator, with a CEP50 from the dataset
    est, _ = summary_figures(s, ds)
    assert set(BASELINES) | {"batch", "online"} <= set(est)
    assert all(np.isfinite(est[n]["cep50_m"]) for n in BASELINES)


def test_factor_graph_at_least_as_accurate_as_every_baseline(runs):
    """Pooled over seeds (RMS of the per-seed RMS), the batch smoother beats every baseline; the fixed-lag
    smoother beats TERCOM and ICCP, and comes within 25 % of the two causal filters on the full state (PMF, EKF).
    Measured on seeds 1-2: online 604 / 402 m, PMF 614 / 267 m, EKF 668 / 468 m, batch 169 / 214 m: the fixed-lag
    smoother does not beat the point-mass filter on every seed (issue 17, docs/false_fix.md)."""
    pooled = lambda blk: float(np.sqrt(np.mean([r.summary[blk]["position_error_m"]["rms"] ** 2 for r in runs])))
    batch = pooled("batch")
    online = pooled("online")
    table = {n: pooled(n) for n in BASELINES}
    print({"batch": batch, "online": online, **table})
    for n, v in table.items():
        assert batch <= v, (n, batch, table)
    for n in ("tercom", "iccp"):
        assert online <= table[n], (n, online, table)
    for n in ("pmf", "ekf"):
        assert online <= 1.25 * table[n], (n, online, table)


def test_estimators_figure(runs, tmp_path):
    r = runs[0]
    figs = fusion_figures(r.dataset, r.summary, tmp_path)
    names = {f.name for f in figs}
    assert {"track_map.png", "fused_errors.png", "estimators.png"} <= names
    assert (tmp_path / "estimators.png").stat().st_size > 10_000


def test_default_estimators_are_the_factor_graph():
    fc = fcm.fusion_config({}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert fc.estimators == ("batch", "online") and fc.solvers == ("batch", "online")
    fc = fcm.fusion_config({"estimators": ["ekf", "batch"]}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert fc.estimators == ("batch", "ekf") and fc.solvers == ("batch",)
    fc = fcm.fusion_config({"solvers": ["online"]}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert fc.estimators == ("online",)


@pytest.mark.parametrize("value", [["batch", "kalman"], [], ["pmf", "pmf"], "tercom2", 3])
def test_bad_estimators_name_the_key(value):
    with pytest.raises(InputError) as ei:
        fcm.fusion_config({"estimators": value}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert ei.value.key == "fusion.estimators" and ei.value.file == "s.toml"


def test_flat_map_fused_not_worse_than_ins_and_consistent():
    """abyssal_plain (sigma 4 mGal, 30 km half-value distance) with a 0.25' map, 6 h, 4 seeds: pooled over seeds
    the batch smoother's RMS is below the INS RMS, the mean 2-D NEES of its own covariance (before the false-fix
    check, `integrity.unchecked`) lies within [0.5, 2] x 2, and the reported one (after the check, whose fallback
    covariance is the INS's where it raises an alert, on all four seeds here) is not above 2 x 2.
    (Measured at 8 h over 12 seeds: pooled RMS 1.54 km vs INS 2.92 km, NEES mean 3.8 with two seeds at 11-15: the
    current-driven drift is then a 2.6-sigma draw, or the Eotvos signal of the current is taken up by the
    map-error state; see the report of issue 4.)"""
    ov = ["duration_h=6", 'gravity.area="abyssal_plain"', "gravity.map_resolution_arcmin=0.25",
          "fusion.estimators=['batch']"]
    rs = [run_scenario(load_scenario(SURVEY, ov), seed=s).summary for s in (1, 2, 3, 4)]
    pooled = lambda blk: float(np.sqrt(np.mean([s[blk]["position_error_m"]["rms"] ** 2 for s in rs])))
    nees = [s["batch"]["nees_mean"] for s in rs]
    own = [((s["batch"].get("integrity") or {}).get("unchecked") or s["batch"])["nees_mean"] for s in rs]
    print("batch", pooled("batch"), "ins", pooled("ins"), "nees", nees, "before the check", own)
    assert pooled("batch") < pooled("ins")
    assert 0.5 <= np.mean(own) / 2 <= 2.0, own
    assert np.mean(nees) / 2 <= 2.0, nees
