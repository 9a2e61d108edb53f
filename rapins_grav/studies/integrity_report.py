"""The integrity table of a sweep (scenarios/integrity_sweep.toml, real_field_sweep.toml, real_resolution_sweep.toml):
per grid point and solver (the factor graph's `batch` and `online`, and the INS alone), from the per-run records of
sweep.nc:

- the runs that finished ("ok") and failed (a failed run is in no statistic: count it as a failure);
- coverage of the 95 % ellipse pooled over the runs' epochs, the per-run NEES median and maximum;
- misleading epochs (error > protection level) pooled over the epochs, and the runs above MISLEADING_RUN_LIMIT;
- the runs with a NEES above NEES_RUN_LIMIT;
- the median RMS beside the INS-alone median RMS, the worst run's RMS / its own INS RMS and the runs above
  HARM_RATIO of their own INS RMS;
- the PCRB median (RMS over the mission of the bound, median over the runs);
- alerts: runs with consistency-monitor alerts, runs with an integrity alert (the summary's
  `<solver>.integrity.alert`, when the sweep records one), the flagged runs that were good (no epoch with the error
  above the protection level), and the bad runs (misleading fraction above MISLEADING_RUN_LIMIT, NEES above
  NEES_RUN_LIMIT, or RMS above HARM_RATIO x its own INS) that carry no alert.

A run "carries an alert" when its integrity block says so; in a sweep that records no integrity block at all (the
solver has none), when its consistency monitor raised at least one alert. The table says which was used.

    python -m rapins_grav.studies.integrity_report out/integrity_sweep/sweep.nc [--markdown]
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys

import numpy as np

from rapins_grav.mission import estimators as registry

SOLVERS = registry.graph_outputs() + ("ins",)     # the factor graph's solvers (mission.estimators) and the INS
MISLEADING_RUN_LIMIT = 0.05     # a run with more than 5 % misleading epochs is a failed run (issue 17)
NEES_RUN_LIMIT = 8.0            # per-run NEES above 8 (2 dof: 4 x its expectation) is a failed run (issue 17)
HARM_RATIO = 1.5                # a run worse than 1.5 x its own INS error does harm (issue 17)


def _short(label) -> str:
    """A grid value for a table cell: an inline table (e.g. a route or a residual) by its first two entries."""
    text = str(label)
    if not text.startswith("{"):
        return text
    try:
        import tomllib

        table = tomllib.loads(f"v = {text}")["v"]
    except ValueError:
        return text[:40]
    return ", ".join(f"{k}={v}" for k, v in list((k, v) for k, v in table.items() if not isinstance(v, list))[:2])


def _pooled(values: np.ndarray, weights: np.ndarray) -> float:
    good = np.isfinite(values) & np.isfinite(weights) & (weights > 0)
    return float(np.sum(values[good] * weights[good]) / np.sum(weights[good])) if good.any() else math.nan


def _nan_stat(fn, v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(fn(v)) if v.size else math.nan


def integrity_rows(ds) -> tuple[list[dict], str]:
    """(rows, alert source): one row per (grid point, solver) with the statistics of the module docstring; the
    alert source is "integrity" or "monitor" (see the module docstring)."""
    keys = [d for d in ds["status"].dims if d != "run"]
    names = [str(n) for n in ds["estimator"].values]
    has_integrity = "integrity_alert" in ds and bool(np.isfinite(ds["integrity_alert"].values).any())
    source = "integrity" if has_integrity else "monitor"
    rows = []
    for idx in itertools.product(*(range(ds.sizes[k]) for k in keys)):
        pt = ds.isel(dict(zip(keys, idx)))
        ok = pt["status"].values == "ok"
        ins = pt["rms_m"].sel(estimator="ins").values[ok] if "ins" in names else np.full(int(ok.sum()), np.nan)
        for est in SOLVERS:
            if est not in names:
                continue
            s = pt.sel(estimator=est)
            get = lambda v: (s[v].values[ok].astype(float) if v in s else np.full(int(ok.sum()), np.nan))
            w = get("epochs")
            nees, mis, rms, cov = get("nees_mean"), get("misleading_fraction"), get("rms_m"), get("coverage_95")
            mon, integ = get("monitor_alerts"), get("integrity_alert")
            u_nees, u_mis = get("unchecked_nees_mean"), get("unchecked_misleading_fraction")
            alert = (integ == 1) if has_integrity else (mon > 0)
            ratio = rms / ins
            bad = (mis > MISLEADING_RUN_LIMIT) | (nees > NEES_RUN_LIMIT) | (ratio > HARM_RATIO)
            worst = int(np.nanargmax(ratio)) if np.isfinite(ratio).any() else -1
            solver = est != "ins"
            rows.append({
                **{k: _short(pt[k].item()) for k in keys}, "solver": est, "runs": int(ok.sum()),
                "runs_failed": int(np.sum(pt["status"].values == "failed")),
                "coverage_95": _pooled(cov, w), "nees_median": _nan_stat(np.median, nees),
                "nees_mean": _nan_stat(np.mean, nees),
                "nees_max": _nan_stat(np.max, nees), "misleading": _pooled(mis, w),
                "unchecked_misleading": _pooled(u_mis, w), "unchecked_nees_max": _nan_stat(np.max, u_nees),
                "unchecked_runs_nees_over": int(np.sum(u_nees > NEES_RUN_LIMIT)) if solver else 0,
                "runs_misleading_over": int(np.sum(mis > MISLEADING_RUN_LIMIT)),
                "runs_nees_over": int(np.sum(nees > NEES_RUN_LIMIT)),
                "rms_median_m": _nan_stat(np.median, rms), "ins_rms_median_m": _nan_stat(np.median, ins),
                "worst_ratio": float(ratio[worst]) if worst >= 0 else math.nan,
                "worst_run": int(pt["run"].values[ok][worst]) if worst >= 0 else -1,
                "runs_harm": int(np.sum(ratio > HARM_RATIO)),
                "pcrb_median_m": _nan_stat(np.median, get("pcrb_rms_m")),
                "runs_monitor_alert": int(np.sum(mon > 0)) if solver else 0,
                "runs_integrity_alert": int(np.sum(integ == 1)) if solver else 0,
                "runs_alert_good": int(np.sum(alert & (mis == 0))) if solver else 0,
                "runs_bad_unflagged": int(np.sum(bad & ~alert)) if solver else int(np.sum(bad)),
                "runs_misleading_unflagged": int(np.sum((mis > MISLEADING_RUN_LIMIT) & ~alert)) if solver else 0,
            })
    return rows, source


COLUMNS = (  # (row key, header, format)
    ("runs", "runs", "{}"), ("runs_failed", "failed", "{}"), ("coverage_95", "coverage 95 %", "{:.3f}"), ("nees_median", "NEES median", "{:.2f}"),
    ("nees_mean", "NEES mean", "{:.2f}"), ("nees_max", "NEES max", "{:.1f}"), ("misleading", "misleading", "pct"),
    ("runs_misleading_over", "runs > 5 % misl.", "{}"), ("runs_nees_over", "runs NEES > 8", "{}"),
    ("rms_median_m", "RMS median (m)", "{:.0f}"), ("ins_rms_median_m", "INS RMS median (m)", "{:.0f}"),
    ("worst_ratio", "worst RMS / own INS", "{:.2f}"), ("runs_harm", "runs > 1.5 x INS", "{}"),
    ("pcrb_median_m", "PCRB median (m)", "{:.0f}"), ("runs_monitor_alert", "runs w/ monitor alert", "{}"),
    ("runs_integrity_alert", "runs w/ integrity alert", "{}"), ("runs_alert_good", "alerts on good runs", "{}"),
    ("runs_misleading_unflagged", "runs > 5 % misl. w/o alert", "{}"),
    ("runs_bad_unflagged", "bad runs w/o alert", "{}"),
    ("unchecked_misleading", "unchecked: misleading", "pct"), ("unchecked_nees_max", "unchecked: NEES max", "{:.1f}"),
    ("unchecked_runs_nees_over", "unchecked: runs NEES > 8", "{}"),
)


def _cell(v, fmt: str) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return "—"
    if fmt == "pct":
        return f"{100.0 * v:.2f} %"
    return fmt.format(v)


def markdown(rows: list[dict], source: str) -> str:
    if not rows:
        return "(no grid point has a solver)"
    keys = [k for k in rows[0] if k not in {c[0] for c in COLUMNS} | {"solver", "worst_run"}]
    head = keys + ["solver"] + [c[1] for c in COLUMNS]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [_cell(r[c], f) for c, _, f in COLUMNS]
        if r["worst_run"] >= 0:     # the worst run's index beside its ratio
            i = [c[0] for c in COLUMNS].index("worst_ratio")
            cells[i] += f" (run {r['worst_run']})"
        out.append("| " + " | ".join([str(r[k]) for k in keys] + [r["solver"]] + cells) + " |")
    out.append("")
    how = ("<solver>.integrity.alert" if source == "integrity" else
           "no run records an integrity block: a run with at least one consistency-monitor alert counts as flagged")
    out.append(f"Alert source: {source} ({how}). A good run: no epoch with the error above the protection level. "
               f"A bad run: misleading fraction above {100 * MISLEADING_RUN_LIMIT:g} %, NEES above "
               f"{NEES_RUN_LIMIT:g} or RMS above {HARM_RATIO:g} x its own INS RMS.")
    return "\n".join(out)


def nees_figure(ds, path) -> None:
    """Per run, the NEES before the false-fix check against after it, one panel per grid point, batch and online;
    runs with an integrity alert filled. Written atomically (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rapins_grav.atomic import atomic_write
    from rapins_grav.mission.palette import color as colour, label

    keys = [d for d in ds["status"].dims if d != "run"]
    points = list(itertools.product(*(range(ds.sizes[k]) for k in keys)))
    ncol = min(4, len(points))
    nrow = int(math.ceil(len(points) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 3.0 * nrow), squeeze=False, sharex=True, sharey=True)
    for ax, idx in zip(axes.ravel(), points):
        pt = ds.isel(dict(zip(keys, idx)))
        ok = pt["status"].values == "ok"
        for est in registry.graph_outputs():
            if est not in [str(n) for n in ds["estimator"].values]:
                continue
            s = pt.sel(estimator=est)
            x, y = s["unchecked_nees_mean"].values[ok], s["nees_mean"].values[ok]
            a = s["integrity_alert"].values[ok] == 1
            ax.scatter(x[~a], y[~a], s=10, facecolors="none", edgecolors=colour(est), label=f"{label(est)}")
            ax.scatter(x[a], y[a], s=10, color=colour(est), label=f"{label(est)}, alert")
        ax.axhline(8.0, color="0.5", lw=0.8, ls="--")
        ax.axvline(8.0, color="0.5", lw=0.8, ls="--")
        ax.plot([1e-2, 1e3], [1e-2, 1e3], color="0.7", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(", ".join(_short(pt[k].item()) for k in keys), fontsize=8)
    for ax in axes.ravel()[len(points):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("per-run NEES before the check")
    for ax in axes[:, 0]:
        ax.set_ylabel("per-run NEES after")
    axes[0, 0].legend(fontsize=6, loc="upper left")
    fig.suptitle("False-fix check: per-run NEES before and after\n(filled: the run carries an alert; dashed: NEES 8)",
                 fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def main(argv=None) -> int:
    import xarray as xr

    from rapins_grav.errors import InputError

    ap = argparse.ArgumentParser(prog="python -m rapins_grav.studies.integrity_report",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("sweep_nc", help="sweep.nc of a `rapins-grav sweep` with the batch and online solvers")
    ap.add_argument("--figure", metavar="PNG", help="also draw the per-run NEES before and after the check")
    args = ap.parse_args(argv)
    try:
        with xr.open_dataset(args.sweep_nc) as ds:
            for v in ("status", "rms_m", "estimator"):
                if v not in ds.variables:
                    raise ValueError(f"no variable {v!r}: not a sweep.nc")
            ds = ds.load()
            rows, source = integrity_rows(ds)
    except (OSError, ValueError) as exc:
        print(f"rapins-grav: error: {InputError(f'cannot read the sweep ({exc})', file=args.sweep_nc)}",
              file=sys.stderr)
        return 2
    print(markdown(rows, source))
    if args.figure:
        if "unchecked_nees_mean" not in ds:
            print("rapins-grav: error: the sweep records no figures before the false-fix check (unchecked_*)",
                  file=sys.stderr)
            return 2
        nees_figure(ds, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
