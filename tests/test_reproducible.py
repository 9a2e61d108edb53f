"""Behaviour guard: short runs of two shipped scenarios reproduce a stored fingerprint of their result.nc.

The fingerprint (tests/reference/fingerprints.json) holds, per variable, the sum, the sum of squares and 17 evenly
spaced samples. A refactoring must leave it unchanged; an intended change of the numbers regenerates it with
`python tests/test_reproducible.py --update` and says why in its commit. The tolerance (1e-7 relative to the
variable's scale) absorbs last-bit differences of BLAS kernels between machines, not a change of the model: the
smallest intended change seen so far moved the fused track by metres (1e-4 of its scale)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "tests" / "reference" / "fingerprints.json"
CASES = {"survey_lawnmower_2h": ("survey_lawnmower.toml", ["duration_h=2", "output.figures=false"]),
         "paper_damped_6h": ("paper_damped.toml", ["duration_h=6", "output.figures=false"])}
RTOL = 1e-7


def fingerprint(case: str) -> dict:
    import rapins_grav as rg

    scen, sets = CASES[case]
    ds = rg.run_scenario(rg.load_scenario(ROOT / "scenarios" / scen, sets)).dataset
    out = {}
    for name in sorted(ds.variables):
        a = np.asarray(ds[name].values)
        if a.dtype.kind not in "fiu":
            continue
        a = a.astype(float).ravel()
        fin = np.where(np.isfinite(a), a, 0.0)
        idx = np.linspace(0, a.size - 1, 17).astype(int) if a.size else np.array([], int)
        out[name] = {"n": int(a.size), "n_finite": int(np.isfinite(a).sum()), "sum": float(fin.sum()),
                     "sumsq": float((fin * fin).sum()), "samples": [float(v) for v in a[idx]]}
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_result_matches_stored_fingerprint(case):
    ref = json.loads(REF.read_text())[case]
    new = fingerprint(case)
    assert sorted(new) == sorted(ref), f"variables differ: {sorted(set(new) ^ set(ref))}"
    for name, r in ref.items():
        n = new[name]
        assert (n["n"], n["n_finite"]) == (r["n"], r["n_finite"]), name
        scale = max(np.sqrt(r["sumsq"] / max(r["n_finite"], 1)), 1e-12)
        np.testing.assert_allclose(n["samples"], r["samples"], rtol=RTOL, atol=RTOL * scale, equal_nan=True,
                                   err_msg=name)
        np.testing.assert_allclose(n["sum"], r["sum"], rtol=RTOL, atol=RTOL * scale * r["n"], err_msg=name)


if __name__ == "__main__":
    if "--update" in sys.argv:
        REF.write_text(json.dumps({c: fingerprint(c) for c in sorted(CASES)}, indent=1) + "\n")
        print(f"wrote {REF}")
