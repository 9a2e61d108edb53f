"""The data contract holds: on a short run with every estimator, injected map blunders and gravimeter outliers (so that every kind of
result.nc variable is there), each result.nc variable has `units` and `long_name` and is listed in
docs/data_contract.md, and so is each key of summary.json. ~8 s."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "data_contract.md"
OUTPUT_NAMES = ("batch", "online", "tercom", "iccp", "pmf", "ekf")
SETS = ["duration_h=2", "output.figures=false", 'fusion.estimators=["batch","online","tercom","iccp","pmf","ekf"]',
        "faults.map_blunder_fraction=0.01", "faults.gravimeter_outlier_fraction=0.02"]


def documented(section: str) -> set[str]:
    """First-column names (in backticks) of the tables under the `## section` heading, `<est>` expanded."""
    text = DOC.read_text()
    part = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    names = set(re.findall(r"^\| `([^`]+)` \|", part, flags=re.M))
    out = set()
    for n in names:
        out |= {n.replace("<est>", e) for e in OUTPUT_NAMES} if "<est>" in n else {n}
    return out


def flat_keys(summary: dict) -> set[str]:
    keys = set()

    def walk(d, prefix):
        for k, v in d.items():
            if isinstance(v, dict) and v and prefix + k != "timing_s":
                walk(v, f"{prefix}{k}.")
            else:
                keys.add(prefix + k)

    walk(summary, "")
    return keys


@pytest.fixture(scope="module")
def full_run():
    import rapins_grav as rg

    return rg.run_scenario(rg.load_scenario(ROOT / "scenarios" / "survey_lawnmower.toml", SETS), seed=1)


def test_every_result_variable_has_units_and_long_name_and_is_documented(full_run):
    ds = full_run.dataset
    doc = documented("result.nc")
    names = list(ds.coords) + list(ds.data_vars)
    assert {"dg_meas_m", "dg_map_true_m", "blunder_lat", "screen_lat", "hpl_batch", "nees_pmf", "map_lat"} <= set(names)
    missing_attrs = [n for n in names if not ds[n].attrs.get("units") or not ds[n].attrs.get("long_name")]
    assert not missing_attrs, f"variables without units or long_name: {missing_attrs}"
    undocumented = sorted(set(names) - doc)
    assert not undocumented, f"result.nc variables missing from docs/data_contract.md: {undocumented}"


def test_every_summary_key_is_documented(full_run):
    doc = documented("summary.json")
    undocumented = sorted(flat_keys(full_run.summary) - doc)
    assert not undocumented, f"summary.json keys missing from docs/data_contract.md: {undocumented}"


def test_the_check_sees_an_undocumented_variable(full_run):
    ds = full_run.dataset.assign(new_thing=("time", full_run.dataset["time"].values, {"units": "s"}))
    assert "new_thing" in set(ds.data_vars) - documented("result.nc")
    assert not ds["new_thing"].attrs.get("long_name")
