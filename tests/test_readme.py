"""The README holds: its library snippet runs verbatim, and its demo table and noise budget are what the demo run
writes to summary.json.

The demo (`make demo`: scenarios/survey_lawnmower.toml, 24 h, seed 1) is run once with figures off and its summary
cached in out/readme_check/ under a digest of the package sources, the scenario and the area presets, so the test
costs one demo run (~15 s on 2 idle cores) after a code change and ~0 s otherwise.

Tolerance: a README number may differ from the run's by half a unit of its last printed digit plus 0.2 % of the
value (rounding, and last-bit BLAS differences between machines); anything else is an edit or a change of results.

When the numbers change on purpose, regenerate the README's blocks from a fresh run and commit them:

    python tests/test_readme.py --update        (or: make readme-numbers)
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CACHE = ROOT / "out" / "readme_check"
DEMO_SCENARIO = ROOT / "scenarios" / "survey_lawnmower.toml"
DEMO_SETS = ["output.figures=false"]
BLOCKS = ("demo-table", "noise-budget")
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?")
REL_TOL = 2e-3


# --- the demo run, cached by the digest of what determines it ---------------------------------------------------

def _digest() -> str:
    h = hashlib.sha256()
    files = sorted((ROOT / "rapins_grav").rglob("*.py")) + [DEMO_SCENARIO] + sorted((ROOT / "maps").glob("*.toml"))
    for f in files:
        h.update(str(f.relative_to(ROOT)).encode())
        h.update(f.read_bytes())
    h.update(repr(DEMO_SETS).encode())
    return h.hexdigest()[:20]


def demo_summary() -> dict:
    """summary.json of the demo run (seed 1, figures off), from the cache when the sources have not changed."""
    path = CACHE / f"summary-{_digest()}.json"
    if path.is_file():
        return json.loads(path.read_text())
    import rapins_grav as rg

    summary = rg.run_scenario(rg.load_scenario(DEMO_SCENARIO, DEMO_SETS)).summary
    CACHE.mkdir(parents=True, exist_ok=True)
    for old in CACHE.glob("summary-*.json"):
        old.unlink()
    tmp = path.with_suffix(".part")
    tmp.write_text(json.dumps(summary, default=float, allow_nan=True))
    os.replace(tmp, path)
    return summary


# --- the README blocks, rendered from a summary -------------------------------------------------------------------

def render_demo_table(s: dict) -> str:
    ins = s["ins"]["position_error_m"]
    rows = ["| estimator | horizontal RMS | max | final | bound RMS | RMS / bound | NEES mean (2 dof: expect 2) "
            "| gain over the INS |", "|---|---:|---:|---:|---:|---:|---:|---:|",
            f"| INS alone (damped RAPINS) | {ins['rms']:.0f} m | {ins['max']:.0f} m | {ins['final']:.0f} m | | | | |"]
    for block, name, bound in (("batch", "**batch smoother** (`batch`)", "smoothing PCRB"),
                               ("online", "**fixed-lag, online** (`online`)", "filtering PCRB")):
        b = s.get(block)
        if not b:
            continue
        e = b["position_error_m"]
        rows.append(f"| {name} | **{e['rms']:.0f} m** | {e['max']:.0f} m | {e['final']:.0f} m | {b['pcrb_m_rms']:.0f} m "
                    f"({bound}) | {e['rms'] / b['pcrb_m_rms']:.2f} | {b['nees_mean']:.2f} | "
                    f"{ins['rms'] / e['rms']:.1f} x |")
    q = s["quarter_rms_m"]
    quarters = "; ".join(f"{lab} {', '.join(f'{v:.0f}' for v in q[k])} m" for k, lab in
                         (("ins", "INS alone"), ("batch", "batch"), ("online", "online")) if k in q)
    rows += ["", f"RMS per quarter of the 24 h: {quarters}."]
    return "\n".join(rows)


def render_noise_budget(s: dict) -> str:
    g, n = s["gravity"], s["fusion"]["noise"]
    thinned = n["gravimeter_sigma_mgal"] * n["gravimeter_inflation"]
    rows = [f"Along the track, processed gravimeter − truth is {g['meas_minus_true_mgal']['mean']:.2f} ± "
            f"{g['meas_minus_true_mgal']['std']:.2f} mGal (mean ± std) and map − truth {g['map_minus_true_rms_mgal']:.2f} "
            f"mGal RMS, against a field of {g['truth_std_mgal']:.1f} mGal std. The gravity factors' noise per "
            f"measurement (one per {n['measurement_interval_s']:.0f} s):", "",
            "| term | sigma | inflation | per measurement |", "|---|---:|---:|---:|",
            f"| gravimeter noise (correlated over {n['gravimeter_corr_time_s']:.0f} s by the processing filter) | "
            f"{n['gravimeter_sigma_mgal']:.2f} mGal | {n['gravimeter_inflation']:.2f} | {thinned:.2f} mGal |",
            f"| map interpolation + omission | {n['map_white_sigma_mgal']:.2f} mGal | {n['map_white_inflation']:.2f} | "
            f"{n['map_white_sigma_mgal'] * n['map_white_inflation']:.2f} mGal |"]
    if "node_interpolation_sigma_mgal" in n:
        rows.append(f"| reading the map-error field between its nodes | {n['node_interpolation_sigma_mgal']:.2f} mGal | "
                    f"{n['node_interpolation_inflation']:.2f} | "
                    f"{n['node_interpolation_sigma_mgal'] * n['node_interpolation_inflation']:.2f} mGal |")
    rows.append(f"| **white noise in all** | | | **{n['white_sigma_mgal']:.2f} mGal** |")
    rows += ["", f"Estimated, not white: the map error as a field of {n.get('map_nodes', 0)} nodes "
                 f"({n.get('map_node_spacing_m', float('nan')) / 1e3:.2f} km apart, sigma "
                 f"{n['map_error_state_sigma_mgal']:.2f} mGal after the Wiener filter, "
                 f"{n['error_sigma_in_mgal']:.2f} before), and the gravimeter bias (prior "
                 f"{n['gravimeter_bias_prior_mgal']:.2f} mGal, random walk {n['gravimeter_rw_mgal_per_sqrt_h']:.2f} "
                 f"mGal/√h)."]
    return "\n".join(rows)


RENDER = {"demo-table": render_demo_table, "noise-budget": render_noise_budget}


def _markers(name: str) -> tuple[str, str]:
    return (f"<!-- BEGIN {name}: generated by `python tests/test_readme.py --update` -->", f"<!-- END {name} -->")


def block(text: str, name: str) -> str:
    begin, end = _markers(name)
    if begin not in text or end not in text:
        raise AssertionError(f"README has no {name} block ({begin} ... {end})")
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n")


def replace_block(text: str, name: str, new: str) -> str:
    begin, end = _markers(name)
    head, rest = text.split(begin, 1)
    return head + begin + "\n" + new + "\n" + end + rest.split(end, 1)[1]


def mismatches(readme_block: str, fresh_block: str) -> list[str]:
    """Numbers of `readme_block` that differ from those at the same place of `fresh_block` beyond the tolerance
    (or a different count of numbers: the block's text was changed)."""
    a, b = NUMBER.findall(readme_block), NUMBER.findall(fresh_block)
    if len(a) != len(b):
        return [f"the block has {len(a)} numbers, a fresh rendering {len(b)}: its text differs"]
    bad = []
    for x, y in zip(a, b):
        digits = len(x.split(".")[1]) if "." in x else 0
        tol = 0.5 * 10.0 ** -digits + REL_TOL * abs(float(y))
        if abs(float(x) - float(y)) > tol:
            bad.append(f"README {x} vs run {y}")
    return bad


def check(text: str, summary: dict) -> dict[str, list[str]]:
    return {name: mismatches(block(text, name), RENDER[name](summary)) for name in BLOCKS}


# --- tests ----------------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def summary():
    return demo_summary()


def test_readme_demo_numbers_match_a_fresh_run(summary):
    bad = {k: v for k, v in check(README.read_text(encoding="utf-8"), summary).items() if v}
    assert not bad, (f"README numbers differ from the demo run: {bad}. If the change is intended, run "
                     f"`python tests/test_readme.py --update` and commit the README.")


def test_an_edited_readme_number_fails(summary):
    """A modified copy of the README: the batch smoother's RMS raised by 10 % (and, separately, a NEES edited)."""
    text = README.read_text(encoding="utf-8")
    rms = f"**{summary['batch']['position_error_m']['rms']:.0f} m**"
    assert rms in block(text, "demo-table")
    edited = text.replace(rms, f"**{summary['batch']['position_error_m']['rms'] * 1.1:.0f} m**", 1)
    assert check(edited, summary)["demo-table"]
    white = f"**{summary['fusion']['noise']['white_sigma_mgal']:.2f} mGal**"
    edited = text.replace(white, f"**{summary['fusion']['noise']['white_sigma_mgal'] + 0.05:.2f} mGal**", 1)
    assert check(edited, summary)["noise-budget"]


def _snippet(text: str) -> str:
    part = text.split("## Using it as a library", 1)[1]
    return part.split("```python\n", 1)[1].split("```", 1)[0]


def test_library_snippet_runs_verbatim(tmp_path, monkeypatch, capsys):
    """The README's library snippet, exactly as written, in a scratch folder that sees the repository's scenarios."""
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    (tmp_path / "maps").symlink_to(ROOT / "maps")
    monkeypatch.chdir(tmp_path)
    code = _snippet(README.read_text(encoding="utf-8"))
    namespace: dict = {}
    exec(compile(code, "README.md (library snippet)", "exec"), namespace)
    assert (tmp_path / "out" / "my_run" / "result.nc").is_file()
    assert set(namespace["res"].summary["batch"]["position_error_m"]) == {"rms", "max", "final"}
    assert abs(float(namespace["value"])) < 200.0     # an anomaly in mGal at a point of the seamount area
    out = capsys.readouterr().out
    assert "rms" in out


if __name__ == "__main__":
    if "--update" in sys.argv:
        s = demo_summary()
        text = README.read_text(encoding="utf-8")
        for name in BLOCKS:
            text = replace_block(text, name, RENDER[name](s))
        README.write_text(text, encoding="utf-8")
        print(f"rewrote the {', '.join(BLOCKS)} blocks of {README} from the demo run "
              f"(cached in {CACHE.relative_to(ROOT)})")
    else:
        print(__doc__)
