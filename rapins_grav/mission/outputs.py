"""Writing a run's outputs atomically: result.nc, summary.json and the figures.

Every file is written under a temporary name in the output folder and renamed into place, so an interrupted or
failed run never leaves a half-written file under a final name.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write


atomic_path_write = atomic_write  # the name used by the figure writers


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o)}")


def write_json(obj: dict, path: Path) -> None:
    def w(tmp):
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=2, default=_json_default, allow_nan=True)
            fh.write("\n")
    atomic_path_write(path, w)


def write_netcdf(ds, path: Path) -> None:
    encoding = {v: {"zlib": True, "complevel": 4} for v in ds.data_vars}
    atomic_path_write(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding))


def write_outputs(result, out_dir: str | Path, *, figures: bool = True) -> list[Path]:
    """Write result.nc, summary.json and (if `figures`) the PNG figures of a RunResult into out_dir."""
    from rapins_grav.mission import figures as plots

    out = Path(out_dir)
    written = [out / "result.nc", out / "summary.json"]
    write_netcdf(result.dataset, written[0])
    write_json(result.summary, written[1])
    if figures:
        written += plots.run_figures(result.dataset, result.summary, out)
    return written
