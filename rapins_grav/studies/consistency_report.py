"""The consistency table of a sweep (`scenarios/consistency_sweep.toml`): per area and map-error model, for the
batch and online solutions, the coverage of the 95 % ellipse pooled over all runs' epochs, the median and
maximum per-run NEES, the pooled fraction of misleading epochs (error > protection level), the monitor's
failed-window fraction and the median RMS beside the INS alone's.

    python -m rapins_grav.studies.consistency_report out/consistency_sweep/sweep.nc [--markdown]
"""

from __future__ import annotations

import argparse
import itertools
import sys

import numpy as np

from rapins_grav.mission import estimators as registry

ESTIMATORS = registry.graph_outputs()     # the factor graph's solvers, by output name (mission.estimators)


def consistency_rows(ds) -> list[dict]:
    """One row per (grid point, estimator) with the pooled statistics."""
    keys = [d for d in ds["status"].dims if d != "run"]
    names = [str(n) for n in ds["estimator"].values]
    rows = []
    for idx in itertools.product(*(range(ds.sizes[k]) for k in keys)):
        pt = ds.isel(dict(zip(keys, idx)))
        ok = pt["status"].values == "ok"
        ins = pt["rms_m"].sel(estimator="ins").values[ok] if "ins" in names else np.array([np.nan])
        for est in ESTIMATORS:
            if est not in names:
                continue
            s = pt.sel(estimator=est)
            w = s["epochs"].values[ok]
            good = np.isfinite(w) & (w > 0)
            pooled = lambda v: float(np.sum(v[ok][good] * w[good]) / np.sum(w[good])) if good.any() else float("nan")
            nees = s["nees_mean"].values[ok]
            rows.append({**{k: pt[k].item() for k in keys}, "estimator": est, "runs": int(ok.sum()),
                         "coverage_95": pooled(s["coverage_95"].values),
                         "nees_median": float(np.nanmedian(nees)) if nees.size else float("nan"),
                         "nees_max": float(np.nanmax(nees)) if nees.size else float("nan"),
                         "misleading": pooled(s["misleading_fraction"].values),
                         "monitor_failed": float(np.nanmean(s["monitor_failed_fraction"].values[ok]))
                         if "monitor_failed_fraction" in s else float("nan"),
                         "rms_median_m": float(np.nanmedian(s["rms_m"].values[ok])),
                         "ins_rms_median_m": float(np.nanmedian(ins))})
    return rows


def markdown(rows: list[dict]) -> str:
    keys = [k for k in rows[0] if k not in ("estimator", "runs", "coverage_95", "nees_median", "nees_max",
                                             "misleading", "monitor_failed", "rms_median_m", "ins_rms_median_m")]
    head = keys + ["estimator", "runs", "coverage 95 %", "NEES median", "NEES max", "misleading", "monitor failed",
                   "RMS median (m)", "INS RMS median (m)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r[k]) for k in keys] + [r["estimator"], str(r["runs"]), f"{r['coverage_95']:.3f}",
                                             f"{r['nees_median']:.2f}", f"{r['nees_max']:.1f}",
                                             f"{100 * r['misleading']:.2f} %", f"{100 * r['monitor_failed']:.1f} %",
                                             f"{r['rms_median_m']:.0f}", f"{r['ins_rms_median_m']:.0f}"]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    import xarray as xr

    from rapins_grav.errors import InputError

    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.consistency_report",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("sweep_nc", help="sweep.nc of a sweep over gravity.area and fusion.map_error_model")
    args = ap.parse_args(argv)
    try:
        with xr.open_dataset(args.sweep_nc) as ds:
            rows = consistency_rows(ds.load())
    except (OSError, ValueError) as exc:
        print(f"rapins-grav: error: {InputError(f'cannot read the sweep ({exc})', file=args.sweep_nc)}",
              file=sys.stderr)
        return 2
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
