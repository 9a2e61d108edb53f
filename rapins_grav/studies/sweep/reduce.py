"""The sweep's records reduced to sweep.nc (dims: one per grid key, run, estimator) and sweep.csv."""

from __future__ import annotations

import csv
import io
import itertools
import math
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write
from rapins_grav.mission import estimators as registry
from rapins_grav.studies.sweep.records import EST_FIELDS, _num, read_records
from rapins_grav.studies.sweep.figures import RES_KEY, plot_resolution_effect, plot_sweep_summary
from rapins_grav.studies.sweep.spec import SweepSpec, _label, run_seed


EXTRA_LONG_NAMES = {  # the per-run figures that records.py takes from a run summary besides the estimators
    "map_minus_true_rms_mgal": "RMS of map - truth along the true track",
    "gravimeter_minus_true_std_mgal": "standard deviation of processed gravimeter - truth",
    "ins_drift_rate_nmi_per_h": "INS-alone drift rate (least-squares slope of the horizontal error)",
}


def _units_of(key: str) -> str:
    leaf = key.rsplit(".", 1)[-1]
    for suffix, units in (("_arcmin", "arcmin"), ("_arcsec", "arcsec"), ("_deg_per_h", "degree h-1"),
                          ("_mgal", "mGal"), ("_km", "km"), ("_m_s", "m s-1"), ("_min", "min"), ("_ppm", "1e-6"),
                          ("_ug", "1e-6 g"), ("_deg", "degree"), ("_m", "m"), ("_s", "s"), ("_h", "h")):
        if leaf.endswith(suffix):
            return units
    return ""


def _coord(values: tuple) -> np.ndarray:
    if all(isinstance(v, bool) for v in values):
        return np.array(values, dtype=bool)
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return np.array(values, dtype=float)
    return np.array([_label(v) for v in values], dtype=object)


def collect(spec: SweepSpec, out_dir: str | Path):
    """The sweep's run records as an xarray Dataset: dims (*spec.keys, run, estimator); missing runs are NaN."""
    import xarray as xr

    from rapins_grav.version import __version__

    recs = read_records(out_dir)
    shape = spec.shape + (spec.runs,)
    names: list[str] = []
    extras: list[str] = []
    seeds = np.zeros(shape, dtype=np.int64)
    status = np.full(shape, "missing", dtype=object)
    error = np.full(shape, "", dtype=object)
    rtime = np.full(shape, np.nan)
    for p in range(spec.n_points):
        idx = np.unravel_index(p, spec.shape)
        for r in range(spec.runs):
            seeds[idx + (r,)] = run_seed(spec.seed, p, r, common=spec.common_seeds)
    keep = {}
    for (p, r), rec in recs.items():
        if p >= spec.n_points or r >= spec.runs or rec.get("seed") != run_seed(spec.seed, p, r,
                                                                                 common=spec.common_seeds):
            continue
        keep[(p, r)] = rec
        for n in rec.get("estimators", {}):
            if n not in names:
                names.append(n)
        for n in rec.get("extra", {}):
            if n not in extras:
                extras.append(n)
    # the INS alone, the factor graph's solvers in registry order (mission.estimators), the others by name
    order = {"ins": 0, **{n: 1 + i for i, n in enumerate(registry.graph_outputs())}}
    names.sort(key=lambda n: (order.get(n, len(order)), n))
    est = {f: np.full(shape + (len(names),), np.nan) for f in EST_FIELDS}
    ext = {f: np.full(shape, np.nan) for f in extras}
    for (p, r), rec in keep.items():
        i = np.unravel_index(p, spec.shape) + (r,)
        status[i] = rec.get("status", "failed")
        error[i] = rec.get("error", "") or ""
        rtime[i] = _num(rec.get("run_time_s"))
        for j, n in enumerate(names):
            for f in EST_FIELDS:
                est[f][i + (j,)] = _num(rec.get("estimators", {}).get(n, {}).get(f, math.nan))
        for f in extras:
            ext[f][i] = _num(rec.get("extra", {}).get(f, math.nan))

    dims = spec.keys + ("run",)
    coords = {k: (k, _coord(v), {"units": _units_of(k), "long_name": f"swept scenario key {k}"} if _units_of(k)
                  else {"long_name": f"swept scenario key {k}"}) for k, v in zip(spec.keys, spec.values)}
    coords["run"] = ("run", np.arange(spec.runs), {"long_name": "Monte Carlo run index"})
    coords["estimator"] = ("estimator", np.array(names, dtype=object),
                           {"long_name": "estimator (summary block)",
                            "note": "; ".join(f"{e.output}: the {e.description}" + (
                                f" (configured as \"{e.name}\")" if e.output != e.name else "")
                                for e in registry.registered())})
    ds = xr.Dataset(coords=coords)
    for f, (var, units, long) in EST_FIELDS.items():
        ds[var] = (dims + ("estimator",), est[f], {"units": units, "long_name": long})
    for f in extras:
        units = "nmi h-1" if f.endswith("_nmi_per_h") else (_units_of(f) or "1")
        ds[f] = (dims, ext[f], {"units": units, "long_name": EXTRA_LONG_NAMES.get(f, f"run summary figure {f}")})
    ds["seed"] = (dims, seeds, {"long_name": "run seed (SeedSequence(root, spawn_key=(point, run)))"})
    ds["status"] = (dims, status, {"long_name": "ok, failed or missing"})
    ds["error"] = (dims, error, {"long_name": "error message of a failed run"})
    ds["run_time_s"] = (dims, rtime, {"units": "s", "long_name": "wall-clock time of the run on its worker"})
    ds.attrs.update({"title": f"rapins-grav sweep {spec.name}", "sweep_file": spec.path, "base_scenario": spec.base,
                     "fixed_overrides": "; ".join(spec.fixed), "root_seed": spec.seed,
                     "common_seeds": int(spec.common_seeds), "package_version": __version__,
                     "Conventions": "CF-1.8", "error_convention": "error = computed - true"})
    return ds


def sweep_rows(ds) -> tuple[list[str], list[list]]:
    """The sweep Dataset as CSV rows (one per run): grid values, run, seed, status, error, figures."""
    keys = [d for d in ds["status"].dims if d != "run"]
    names = [str(n) for n in ds["estimator"].values]
    extras = [v for v in ds.data_vars if v not in EST_FIELDS and v not in ("seed", "status", "error", "run_time_s")]
    header = keys + ["run", "seed", "status", "error", "run_time_s"] + \
        [f"{n}.{f}" for n in names for f in EST_FIELDS] + extras
    rows = []
    for idx in itertools.product(*(range(ds.sizes[k]) for k in keys), range(ds.sizes["run"])):
        sel = dict(zip(keys + ["run"], idx))
        pt = ds.isel(sel)
        row = [pt[k].item() for k in keys] + [int(idx[-1]), int(pt["seed"]), str(pt["status"].item()),
                                              str(pt["error"].item()), float(pt["run_time_s"])]
        for j in range(len(names)):
            row += [float(pt[EST_FIELDS[f][0]].values[j]) for f in EST_FIELDS]
        row += [float(pt[v]) for v in extras]
        rows.append(row)
    return header, rows


def write_results(ds, out_dir: str | Path) -> list[Path]:
    """sweep.nc, sweep.csv and the figure: resolution_effect*.png when the map resolution is swept, else
    sweep_summary.png (every sweep writes one), each written atomically."""
    from rapins_grav.mission.outputs import write_netcdf

    out = Path(out_dir)
    files = [out / "sweep.nc", out / "sweep.csv"]
    write_netcdf(ds, files[0])
    header, rows = sweep_rows(ds)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)

    def write_csv(tmp):
        with open(tmp, "w", newline="") as fh:
            fh.write(buf.getvalue())
    atomic_write(files[1], write_csv)
    if RES_KEY in ds.dims:
        files += plot_resolution_effect(ds, out)
    else:
        files.append(plot_sweep_summary(ds, out))
    return files

