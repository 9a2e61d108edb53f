"""Behaviour guard: short runs of two shipped scenarios reproduce a stored fingerprint of their result.nc.

The fingerprint (tests/reference/fingerprints.json) holds, per variable, the sum, the sum of squares and 17 evenly
spaced samples. A refactoring must leave it unchanged; an intended change of the numbers regenerates it with
`python tests/test_reproducible.py --update` and says why in its commit.

The tolerances are relative to the variable's scale (its rms) and come from a measurement of the last-bit spread,
`python tests/test_reproducible.py --spread` (each variant in a fresh process against the default run, on an AMD
EPYC with OpenBLAS 0.3.31):

- the simulation (truth, sensors, INS, gravimeter, map; no iterative solver, no BLAS in its path): 0 under every
  BLAS variant, 1.7e-12 for a one-ulp change of the start latitude. RTOL_SIMULATION = 1e-9 leaves a factor 600
  for other libm and compilers (numba's sin/cos, fused multiply-adds on ARM).
- the estimators (batch and fixed-lag smoothers, bounds, NEES, protection levels: BLAS and GTSAM's linear algebra
  inside iterations): up to 3.0e-6 under OpenBLAS's Sandybridge kernels, 2.3e-6 SkylakeX, 3.6e-7 Nehalem, 0 for
  Zen, Haswell and 1 or 2 BLAS threads, 8.8e-7 for the one-ulp change of the start latitude (the smoother amplifies a
  last-bit change about 1e6 times: its iterations stop on a tolerance). RTOL_ESTIMATION = 3e-5 leaves a factor 10.
- the smallest intended changes measured: the gravimeter noise 0.700 -> 0.707 mGal (1 %) moves the fused track by
  4.3e-3 of its scale, the map error 2.00 -> 2.02 mGal by 1.1e-2: the guard still fails on a change of a parameter
  by about 0.01 %.
"""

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
RTOL_SIMULATION = 1e-9
RTOL_ESTIMATION = 3e-5


def rtol(name: str) -> float:
    """The tolerance of variable `name`: the estimators' outputs live on the fusion epochs (`epoch_time`)."""
    estimated = name.endswith(("_batch", "_online")) or name in ("pcrb_north", "pcrb_east")
    return RTOL_ESTIMATION if estimated else RTOL_SIMULATION


def fingerprint(case: str, extra_sets: tuple[str, ...] = ()) -> dict:
    import rapins_grav as rg

    scen, sets = CASES[case]
    ds = rg.run_scenario(rg.load_scenario(ROOT / "scenarios" / scen, sets + list(extra_sets))).dataset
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
        tol = rtol(name)
        np.testing.assert_allclose(n["samples"], r["samples"], rtol=tol, atol=tol * scale, equal_nan=True,
                                   err_msg=name)
        np.testing.assert_allclose(n["sum"], r["sum"], rtol=tol, atol=tol * scale * r["n"], err_msg=name)


def deviation(new: dict, ref: dict) -> dict:
    """Per variable, the largest |new - ref| over the samples and the sum, in units of the variable's scale (the
    rms of its finite values); the quantity RTOL bounds."""
    out = {}
    for name, r in ref.items():
        n = new[name]
        scale = max(np.sqrt(r["sumsq"] / max(r["n_finite"], 1)), 1e-12)
        a, b = np.asarray(n["samples"]), np.asarray(r["samples"])
        d = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b))
        dev = float(np.nanmax(d, initial=0.0)) / scale
        out[name] = max(dev, abs(n["sum"] - r["sum"]) / (scale * max(r["n"], 1)))
    return out


# The variants of --spread: BLAS kernels of other CPUs (OpenBLAS core types this machine can run), BLAS thread
# counts, and a one-ulp change of an input (the start latitude), the strongest of the three.
SPREAD_VARIANTS = {
    "threads=1": ({"OPENBLAS_NUM_THREADS": "1"}, ()),
    "threads=2": ({"OPENBLAS_NUM_THREADS": "2"}, ()),
    "core=Haswell": ({"OPENBLAS_CORETYPE": "Haswell"}, ()),
    "core=SkylakeX": ({"OPENBLAS_CORETYPE": "SkylakeX"}, ()),
    "core=Zen": ({"OPENBLAS_CORETYPE": "Zen"}, ()),
    "core=Sandybridge": ({"OPENBLAS_CORETYPE": "Sandybridge"}, ()),
    "core=Nehalem": ({"OPENBLAS_CORETYPE": "Nehalem"}, ()),
    "start_lat+1ulp": ({}, ("ulp",)),
}


def _ulp_sets(case: str) -> tuple[str, ...]:
    """--set that moves the start latitude of `case` by one unit in the last place."""
    import tomllib

    scen, _ = CASES[case]
    lat = tomllib.loads((ROOT / "scenarios" / scen).read_text())["route"]["start_lat_deg"]
    return (f"route.start_lat_deg={float(np.nextafter(float(lat), 90.0))!r}",)


def spread() -> None:
    """Measure the last-bit spread of the fingerprint: each variant in a fresh process, against this process's
    default run. Prints, per case and variant, the largest deviation over all variables (units of the scale)."""
    import os
    import subprocess

    base = {c: fingerprint(c) for c in sorted(CASES)}
    only = [a.split("=", 1)[1] for a in sys.argv if a.startswith("--only=")]
    for label, (env, extra) in SPREAD_VARIANTS.items():
        if only and label not in only:
            continue
        for case in sorted(CASES):
            sets = _ulp_sets(case) if extra == ("ulp",) else ()
            code = (f"import json, sys; sys.path.insert(0, {str(ROOT / 'tests')!r}); import test_reproducible as t; "
                    f"print(json.dumps(t.fingerprint({case!r}, {sets!r})))")
            res = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True,
                                 text=True)
            if res.returncode != 0:
                print(f"{label:18s} {case:20s} failed: {res.stderr.strip().splitlines()[-1:]}")
                continue
            dev = deviation(json.loads(res.stdout.strip().splitlines()[-1]), base[case])
            parts = []
            for tier, tol in (("simulation", RTOL_SIMULATION), ("estimation", RTOL_ESTIMATION)):
                names = [k for k in dev if rtol(k) == tol]
                if names:
                    worst = max(names, key=dev.get)
                    parts.append(f"{tier} {dev[worst]:.2e} ({worst})")
            print(f"{label:18s} {case:20s} max deviation / scale: {'; '.join(parts)}", flush=True)


if __name__ == "__main__":
    if "--update" in sys.argv:
        REF.write_text(json.dumps({c: fingerprint(c) for c in sorted(CASES)}, indent=1) + "\n")
        print(f"wrote {REF}")
    elif "--spread" in sys.argv:
        spread()
