"""Figures of a sweep: error against map resolution, per area, every estimator (median and 25-75 % band)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write
from rapins_grav.mission import estimators as registry
from rapins_grav.mission.palette import color, label
from rapins_grav.studies.sweep.spec import _label

RES_KEY = "gravity.map_resolution_arcmin"
AREA_KEY = "gravity.area"


def _band(a: np.ndarray, axis: int = -1):
    """(median, 25 %, 75 %) over `axis`, NaN-aware (all-NaN -> NaN without a warning)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        q = np.nanpercentile(a, [50, 25, 75], axis=axis)
    return q[0], q[1], q[2]


def plot_resolution_effect(ds, out_dir: str | Path) -> list[Path]:
    """Horizontal position error against map resolution: columns = area presets, rows = RMS and CEP50; one line per
    estimator (median over runs, 25-75 % band), the PCRB and the INS-only error for reference. One figure per
    combination of the other swept keys (resolution_effect.png if there are none)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator

    out = Path(out_dir)
    other = [d for d in ds["status"].dims if d not in (RES_KEY, AREA_KEY, "run")]
    combos = list(itertools.product(*(range(ds.sizes[d]) for d in other)))
    res = np.asarray(ds[RES_KEY].values, dtype=float)
    order = np.argsort(res)
    areas = list(ds[AREA_KEY].values) if AREA_KEY in ds.dims else [None]
    names = [str(n) for n in ds["estimator"].values]
    ests = [n for n in names if n != "ins"]
    files = []
    for ci, combo in enumerate(combos):
        sub = ds.isel(dict(zip(other, combo)))
        fig, axes = plt.subplots(2, len(areas), figsize=(4.2 * len(areas) + 0.8, 7.2), squeeze=False,
                                 sharex=True, sharey="row")
        for ai, area in enumerate(areas):
            a = sub.sel({AREA_KEY: area}) if area is not None else sub
            for row, (var, title) in enumerate((("rms_m", "RMS"), ("cep50_m", "CEP50"))):
                ax = axes[row, ai]
                for k, n in enumerate(ests):
                    y = a[var].sel(estimator=n).transpose(RES_KEY, "run").values[order]
                    med, lo, hi = _band(y)
                    c = color(n, default=f"C{k % 10}")
                    ax.plot(res[order], med, "o-", color=c, label=f"{label(n)} (median)")
                    ax.fill_between(res[order], lo, hi, color=c, alpha=0.2, lw=0)
                pc_src = [n for n in registry.graph_outputs() if n in ests] + ests
                for n in pc_src:
                    pc = a["pcrb_rms_m"].sel(estimator=n).transpose(RES_KEY, "run").values[order]
                    if np.isfinite(pc).any():
                        ax.plot(res[order], _band(pc)[0], "k:", lw=1.5, label=f"PCRB rms of {n} (median)")
                        break
                if "ins" in names:
                    y = a[var].sel(estimator="ins").transpose(RES_KEY, "run").values[order]
                    med, lo, hi = _band(y)
                    ax.plot(res[order], med, "-.", color=color("ins"), label=f"{label('ins')} (median)")
                    ax.fill_between(res[order], lo, hi, color=color("ins"), alpha=0.12, lw=0)
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.xaxis.set_major_locator(FixedLocator(res[order]))
                ax.xaxis.set_major_formatter(FixedFormatter([f"{v:g}" for v in res[order]]))
                ax.xaxis.set_minor_locator(NullLocator())
                ax.grid(True, which="both", alpha=0.3)
                if row == 0:
                    ax.set_title(str(area) if area is not None else "")
                if row == 1:
                    ax.set_xlabel("map resolution (arcmin)")
                if ai == 0:
                    ax.set_ylabel(f"horizontal error {title} (m)")
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), frameon=False)
        n_runs = ds.sizes["run"]
        extra = ", ".join(f"{d} = {_label(sub[d].item())}" for d in other)
        fig.suptitle(f"{ds.attrs.get('title', 'sweep')}: error vs map resolution, median and 25-75 % of {n_runs} "
                     f"runs" + (f"\n{extra}" if extra else ""), fontsize=10)
        fig.tight_layout(rect=(0, 0.06, 1, 0.96))
        path = out / ("resolution_effect.png" if len(combos) == 1 else f"resolution_effect_{ci}.png")
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        plt.close(fig)
        files.append(path)
    return files



def plot_sweep_summary(ds, out_dir: str | Path) -> Path:
    """sweep_summary.png, the figure of a sweep that does not sweep the map resolution: the horizontal RMS error of
    every estimator at every point of the grid (median over runs, the bar from 25 to 75 %), points along x labelled
    by their swept values, log y. One figure whatever the number of swept keys (the points are the grid's
    combinations in order)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    keys = [d for d in ds["status"].dims if d != "run"]
    combos = list(itertools.product(*(range(ds.sizes[d]) for d in keys)))
    names = [str(n) for n in ds["estimator"].values]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(combos) + 3.0), 4.8))
    x = np.arange(len(combos), dtype=float)
    width = 0.6 / max(len(names), 1)
    for k, n in enumerate(names):
        med, lo, hi = (np.empty(len(combos)) for _ in range(3))
        for i, combo in enumerate(combos):
            y = ds["rms_m"].isel(dict(zip(keys, combo))).sel(estimator=n).values
            med[i], lo[i], hi[i] = _band(np.asarray(y, float))
        xs = x + (k - 0.5 * (len(names) - 1)) * width
        c = color(n, default=f"C{k % 10}")
        ax.errorbar(xs, med, yerr=[np.maximum(med - lo, 0), np.maximum(hi - med, 0)], fmt="o", color=c, capsize=3,
                    label=f"{label(n)} (median, 25-75 %)")
    ax.set_xticks(x)
    ax.set_xticklabels(["\n".join(f"{d} = {_label(_item(ds[d].values[j]))}" for d, j in zip(keys, combo))
                        for combo in combos], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("horizontal position error RMS (m)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{ds.attrs.get('title', 'sweep')}: {ds.sizes['run']} runs per point", fontsize=10)
    fig.tight_layout()
    path = out / "sweep_summary.png"
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path


def _item(v):
    """A coordinate value as a Python scalar (numbers and numpy strings alike; object arrays hold them already)."""
    return v.item() if hasattr(v, "item") else v
