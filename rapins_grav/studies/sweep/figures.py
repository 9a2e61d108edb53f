"""Figures of a sweep: error against map resolution, per area, every estimator (median and 25-75 % band)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write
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
                pc_src = [n for n in ("fused", "online") if n in ests] + ests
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

