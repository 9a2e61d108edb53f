"""The integrity report (rapins_grav.studies.integrity_report) against the run records it reads, computed by hand,
on a tiny sweep (scenarios/sweeps/tiny_integrity.toml: 1 h of the survey, batch and online, 2 runs); and its alert
bookkeeping on the same sweep with alerts and failures written into the records."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rapins_grav.studies import sweep as sw
from rapins_grav.studies.integrity_report import integrity_rows, main, markdown
from rapins_grav.studies.sweep.records import read_records

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenarios" / "sweeps" / "tiny_integrity.toml"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny_integrity")
    oc = sw.run_sweep(sw.load_sweep(TINY), out, workers=1, progress=False)
    assert oc.n_failed == 0
    return out


def _by_hand(recs: list[dict], solver: str) -> dict:
    e = [r["estimators"][solver] for r in recs]
    ins = np.array([r["estimators"]["ins"]["rms_m"] for r in recs])
    w = np.array([x["epochs"] for x in e])
    rms = np.array([x["rms_m"] for x in e])
    return {"coverage_95": float(np.sum([x["coverage_95"] for x in e] * w) / w.sum()),
            "misleading": float(np.sum([x["misleading_fraction"] for x in e] * w) / w.sum()),
            "nees_median": float(np.median([x["nees_mean"] for x in e])),
            "nees_max": float(np.max([x["nees_mean"] for x in e])),
            "rms_median_m": float(np.median(rms)), "ins_rms_median_m": float(np.median(ins)),
            "worst_ratio": float(np.max(rms / ins)), "pcrb_median_m": float(np.median([x["pcrb_rms_m"] for x in e])),
            "runs_monitor_alert": int(sum(x["monitor_alerts"] > 0 for x in e)),
            "runs_integrity_alert": int(sum(x["integrity_alert"] > 0 for x in e))}


def test_report_numbers_are_the_records(tiny):
    recs = [r for _, r in sorted(read_records(tiny).items())]
    assert len(recs) == 2 and all(r["status"] == "ok" for r in recs)
    with xr.open_dataset(tiny / "sweep.nc") as ds:
        rows, source = integrity_rows(ds.load())
    assert source == "integrity"                            # every factor-graph block has its integrity check
    assert [r["solver"] for r in rows] == ["batch", "online", "ins"]
    for row in rows[:2]:
        want = _by_hand(recs, row["solver"])
        for k, v in want.items():
            assert row[k] == pytest.approx(v, rel=1e-12), k
        assert row["runs"] == 2 and row["runs_failed"] == 0
    ins = rows[2]
    assert ins["rms_median_m"] == pytest.approx(_by_hand(recs, "batch")["ins_rms_median_m"], rel=1e-12)
    assert ins["worst_ratio"] == pytest.approx(1.0) and np.isnan(ins["nees_median"])


def test_alert_bookkeeping(tiny, tmp_path, capsys):
    """Run 0 of the batch made a failure (20 % misleading, NEES 12) with an integrity alert, run 1 good (no
    misleading epoch) with an alert too; online: run 0 a failure without an alert. The counts follow."""
    with xr.open_dataset(tiny / "sweep.nc") as ds:
        ds = ds.load()
    ia = np.zeros(ds["integrity_alert"].shape)                # (area, run, estimator)
    names = list(ds["estimator"].values)
    f, o = names.index("batch"), names.index("online")
    mis = ds["misleading_fraction"].values.copy()
    nees = ds["nees_mean"].values.copy()
    ia[:, :, f] = 1.0
    mis[:, 0, f], nees[:, 0, f], mis[:, 1, f] = 0.2, 12.0, 0.0
    mis[:, 0, o], mis[:, 1, o] = 0.3, 0.0
    ds["integrity_alert"].values[:] = ia
    ds["misleading_fraction"].values[:] = mis
    ds["nees_mean"].values[:] = nees
    rows, source = integrity_rows(ds)
    assert source == "integrity"
    fused, online = rows[0], rows[1]
    assert (fused["runs_integrity_alert"], fused["runs_alert_good"], fused["runs_misleading_unflagged"]) == (2, 1, 0)
    assert fused["runs_misleading_over"] == 1 and fused["runs_nees_over"] == 1 and fused["nees_max"] == 12.0
    assert (online["runs_integrity_alert"], online["runs_misleading_unflagged"]) == (0, 1)
    assert online["runs_bad_unflagged"] >= 1
    # the command line prints the table
    p = tmp_path / "sweep.nc"
    ds.to_netcdf(p)
    assert main([str(p)]) == 0
    out = capsys.readouterr().out
    assert "Alert source: integrity" in out and "| philippine_sea_rough | batch | 2 | 0 |" in out
    assert main([str(tmp_path / "missing.nc")]) == 2
    assert "missing.nc" in capsys.readouterr().err


def test_study_sweep_files_are_valid():
    """The three study sweeps resolve and pass every pre-run check (routes on their maps, a product's margin inside
    the model region) at every point, with the grids docs/integrity.md describes."""
    spec = sw.load_sweep(ROOT / "scenarios" / "integrity_sweep.toml")
    assert spec.shape == (4, 2) and spec.runs == 100 and spec.common_seeds
    cfgs = [sc.table for sc in sw.validate_sweep(spec)]
    assert {c["gravity"]["area"] for c in cfgs} == {"abyssal_plain", "near_flat", "seamount_chain",
                                                    "philippine_sea_rough"}
    assert all(c["duration_h"] == 8.0 and c["fusion"]["estimators"] == ["batch", "online"] for c in cfgs)

    spec = sw.load_sweep(ROOT / "scenarios" / "real_field_sweep.toml")
    assert spec.keys == ("route", "gravity") and spec.shape == (2, 3) and spec.runs == 20
    cfgs = [sc.table for sc in sw.validate_sweep(spec)]
    assert [c["route"]["kind"] for c in cfgs] == ["waypoints"] * 3 + ["lawnmower"] * 3
    assert [c["gravity"]["residual_model"] for c in cfgs[:3]] == ["tscherning_rapp", "markov2", "none"]
    assert all(c["gravity"]["model"] == "egm96" and c["gravity"].get("map_product", "grid") == "grid" for c in cfgs)

    spec = sw.load_sweep(ROOT / "scenarios" / "real_resolution_sweep.toml")
    assert spec.shape == (1, 4) and spec.runs == 20 and spec.seed == sw.load_sweep(
        ROOT / "scenarios" / "real_field_sweep.toml").seed
    cfgs = [sc.table for sc in sw.validate_sweep(spec)]
    assert [c["gravity"].get("map_resolution_arcmin") for c in cfgs] == [None, 1.0, 2.0, 5.0]
    assert all(c["gravity"]["residual_model"] == "tscherning_rapp" for c in cfgs)
