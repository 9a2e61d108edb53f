"""One estimator registry (mission.estimators, issue 19 item 5): an estimator registered from a test -- the INS alone
as a "null" estimator (zero correction, the INS covariance, no bound) -- reaches result.nc, summary.json, the
figures and a sweep's records and sweep.nc without a change to any other module. Each assertion fails if a list
of estimators somewhere bypasses the registry."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rapins_grav.errors import InputError
from rapins_grav.mission import estimators

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey_lawnmower.toml"
NULL_LABEL = "null estimator (INS, no correction)"


def null_runner(inp: estimators.EstimatorInput):
    """The INS alone: error estimate zero at every epoch, covariance the filtering bound without a measurement (the
    INS error model's own covariance propagated from the prior)."""
    from rapins_grav.estimation.pcrb import pcrb_filter
    from rapins_grav.estimation.problem import FusionSolution

    t0 = time.perf_counter()
    p = inp.parts.problem
    q = inp.parts.temporal
    cov = pcrb_filter(q, np.zeros((q.n_meas, q.n_states)))
    ij = [q.i_north, q.i_east]
    var = np.zeros((p.n_epochs, p.n_states))
    var[:, ij] = np.einsum("kii->ki", cov[:, ij][:, :, ij])
    return FusionSolution(epoch_time_s=p.epoch_time_s.copy(), mean=np.zeros((p.n_epochs, p.n_states)),
                          pos_cov=cov[:, ij][:, :, ij], var=var, iterations=0, converged=True, message="",
                          timing_s=time.perf_counter() - t0)


@pytest.fixture
def null():
    entry = estimators.register_estimator(estimators.Estimator(
        "null", null_runner, bound="none", label=NULL_LABEL, short_label="null", color="tab:olive", linestyle=":",
        cost=(0.0, 1e-5), description="null estimator"))
    yield entry
    estimators.unregister_estimator("null")
    assert "null" not in estimators.names()


def test_null_estimator_in_result_summary_and_figures(null, tmp_path, monkeypatch):
    from rapins_grav.mission import figures
    from rapins_grav.mission.outputs import run_to_folder
    from rapins_grav.mission.run import run_stages

    legends = {}
    save = figures.save_figure

    def spy(fig, path):   # the legend texts of every figure before it is written
        legends[Path(path).name] = [t.get_text() for ax in fig.axes if ax.get_legend() is not None
                                    for t in ax.get_legend().get_texts()]
        return save(fig, path)

    monkeypatch.setattr(figures, "save_figure", spy)
    sets = ["duration_h=2", "fusion.estimators=['batch', 'null']"]
    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.scenario import parse_scenario

    assert dict(run_stages(parse_scenario(load_scenario(SURVEY, sets))))[null.stage] > 0   # its stage on the bar
    res, out = run_to_folder(SURVEY, tmp_path / "run", overrides=sets, seed=3)

    ds = xr.open_dataset(out / "result.nc")
    for var in ("lat", "lon", "err_north", "err_east", "sigma_north", "sigma_east", "pcrb_north", "nees", "cov_ne"):
        assert f"{var}_null" in ds, var
    # zero correction: the null estimator's error is the INS error at the fusion epochs
    np.testing.assert_allclose(ds["err_north_null"].values, ds["err_north_ins_epoch"].values, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(ds["err_east_null"].values, ds["err_east_ins_epoch"].values, rtol=1e-6, atol=1e-3)
    assert np.all(ds["sigma_north_null"].values > 0)
    assert np.all(np.isnan(ds["pcrb_north_null"].values))          # bound "none": no PCRB
    assert np.all(np.isfinite(ds["pcrb_north_batch"].values))      # the batch smoother keeps its smoothing bound
    assert "hpl_null" not in ds                                    # not a factor-graph solver

    s = json.loads((out / "summary.json").read_text())
    blk = s["null"]
    ins_epoch = np.hypot(ds["err_north_ins_epoch"].values, ds["err_east_ins_epoch"].values)
    assert blk["position_error_m"]["rms"] == pytest.approx(float(np.sqrt(np.mean(ins_epoch ** 2))), rel=1e-6)
    assert blk["bound"] == "none" and blk["ambiguity"] is None
    assert np.isfinite(blk["nees_mean"]) and blk["nees_mean"] > 0  # against the INS covariance
    assert "estimator_null" in s["timing_s"]
    assert s["fusion"]["estimators"] == ["batch", "null"]
    assert s["online"] is None                                     # a default block not run stays null
    # the batch smoother corrects the INS; the null estimator does not
    assert s["batch"]["position_error_m"]["rms"] < blk["position_error_m"]["rms"]

    assert (out / "estimators.png").is_file()
    assert any(t.startswith(NULL_LABEL) for t in legends["estimators.png"]), legends["estimators.png"]
    ds.close()


def test_null_estimator_in_a_sweep(null, tmp_path):
    from rapins_grav.studies import sweep as sw

    path = tmp_path / "null_sweep.toml"
    path.write_text(f'name = "null_sweep"\nbase = "{SURVEY}"\nruns = 2\nseed = 5\n\n'
                    '[grid]\n"gravity.gravimeter.noise_mgal" = [0.5]\n\n'
                    '[set]\nduration_h = 1.5\n"fusion.estimators" = ["null"]\n"output.figures" = false\n')
    oc = sw.run_sweep(sw.load_sweep(path), tmp_path / "out", workers=1, progress=False)
    assert oc.n_failed == 0
    recs = sw.read_records(tmp_path / "out")
    assert len(recs) == 2 and all("null" in r["estimators"] for r in recs.values())
    with xr.open_dataset(tmp_path / "out" / "sweep.nc") as ds:
        names = [str(n) for n in ds["estimator"].values]
        assert names == ["ins", "null"]
        null_rms = ds["rms_m"].sel(estimator="null").values
        assert np.all(np.isfinite(null_rms)) and np.all(np.isnan(ds["pcrb_rms_m"].sel(estimator="null").values))


def test_register_refuses_a_taken_name_and_the_config_knows_the_new_one(null):
    from rapins_grav.mission.fusion_config import fusion_config

    fc = fusion_config({"estimators": ["null", "batch"]}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)
    assert fc.estimators == ("batch", "null") and fc.solvers == ("batch",)
    for name in ("null", "batch", "fused", "ins"):  # keep: fused
        with pytest.raises(ValueError, match="taken"):
            estimators.register_estimator(estimators.Estimator(name, null_runner))
    with pytest.raises(ValueError, match="bound"):
        estimators.Estimator("x", null_runner, bound="sometimes")


def test_unregistered_name_is_refused():
    from rapins_grav.mission.fusion_config import fusion_config

    with pytest.raises(InputError):
        fusion_config({"estimators": ["null"]}, "s.toml", step_s=1.0, gravimeter_interval_s=30.0)


def test_every_estimator_list_comes_from_the_registry():
    """No module of the package but the registry spells an estimator name as a list entry: the palette, the
    configuration's choices, the progress stages, the reports' columns and the sweep's order derive from it."""
    from rapins_grav.mission import palette
    from rapins_grav.mission.fusion_config import SOLVERS
    from rapins_grav.studies.sweep_report import columns

    assert SOLVERS == estimators.graph_names() == ("batch", "online")
    assert [c[0] for c in columns()][1:] == list(estimators.outputs())
    assert set(palette.PALETTE) >= set(estimators.outputs()) and set(palette.LABELS) >= set(estimators.outputs())
