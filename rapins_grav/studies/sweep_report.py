"""Markdown table of a resolution sweep (docs/sweeps.md): `python -m rapins_grav.studies.sweep_report
out/resolution_sweep/sweep.nc`. Medians over runs of the horizontal RMS error per estimator, the batch smoother's
PCRB, the median ratio RMS/PCRB and the median NEES (2 dof)."""

from __future__ import annotations

import argparse

import numpy as np
import xarray as xr

from rapins_grav.mission import estimators as registry


def columns() -> tuple[tuple[str, str], ...]:
    """(output name, column head): the INS alone and every registered estimator (mission.estimators)."""
    return (("ins", "INS"),) + tuple((e.output, e.short_label) for e in registry.registered())


def markdown_table(ds: xr.Dataset, area_key: str = "gravity.area",
                   res_key: str = "gravity.map_resolution_arcmin") -> str:
    main = registry.bound_owner("smoothing")          # the batch smoother: its PCRB beside its error
    b, lab_b = main.output, main.short_label
    est = [c for c in columns() if c[0] in ds["estimator"].values]
    head = "| area | map | " + " | ".join(lab + (" (PCRB)" if k == b else "") for k, lab in est)
    lines = [head + f" | {lab_b}/PCRB | {lab_b} NEES |", "|---|---:|" + "---:|" * (len(est) + 2)]
    for a in ds[area_key].values:
        for r in ds[res_key].values:
            sel = ds.sel({area_key: a, res_key: r})
            med = lambda e, v="rms_m": float(np.nanmedian(sel[v].sel(estimator=e).values))
            cells = []
            for k, _ in est:
                cells.append(f"**{med(k):.0f}** ({med(k, 'pcrb_rms_m'):.0f})" if k == b else f"{med(k):.0f}")
            f = sel["rms_m"].sel(estimator=b).values / sel["pcrb_rms_m"].sel(estimator=b).values
            lines.append(f"| {a} | {r:g}' | " + " | ".join(cells)
                         + f" | {float(np.nanmedian(f)):.2f} | {med(b, 'nees_mean'):.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_nc")
    args = ap.parse_args(argv)
    with xr.open_dataset(args.sweep_nc) as ds:
        print(markdown_table(ds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
