"""Writing a run's outputs atomically: result.nc, summary.json and the figures.

Every file is written under a temporary name in the output folder and renamed into place, so an interrupted or
failed run never leaves a half-written file under a final name.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o)}")


def strict_json(obj):
    """`obj` with every NaN or infinite number replaced by None (JSON null), numpy scalars and arrays as Python."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(obj: dict, path: Path) -> None:
    """Standard JSON (allow_nan=False): a missing or non-finite number is null."""
    text = json.dumps(strict_json(obj), indent=2, default=_json_default, allow_nan=False) + "\n"

    def w(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
    atomic_write(path, w)


def write_netcdf(ds, path: Path) -> None:
    encoding = {v: {"zlib": True, "complevel": 4} for v in ds.data_vars}
    atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding))


def write_outputs(result, out_dir: str | Path, *, figures: bool = True) -> list[Path]:
    """Write result.nc, summary.json and (if `figures`) the PNG figures of a RunResult into out_dir."""
    from rapins_grav.mission.figures import run_figures

    out = Path(out_dir)
    written = [out / "result.nc", out / "summary.json"]
    write_netcdf(result.dataset, written[0])
    write_json(result.summary, written[1])
    if figures:
        written += run_figures(result.dataset, result.summary, out)
    return written


def run_to_folder(scenario, out_dir=None, *, seed: int | None = None, overrides=None, progress: bool = False):
    """`rapins-grav run`: load the scenario (with `overrides`), run it, write every output into `out_dir`
    (default out/<scenario name>). Returns (RunResult, out_dir)."""
    import time

    from rapins_grav.mission.config import load_scenario
    from rapins_grav.mission.run import run_scenario

    from rapins_grav.files import check_output_dir

    cfg = load_scenario(scenario, overrides or [])
    out = check_output_dir(out_dir or f"out/{cfg['name']}", "--out")  # before the run, not after it
    t0 = time.perf_counter()
    result = run_scenario(cfg, seed=seed, progress=progress)
    write_outputs(result, out, figures=cfg["output"]["figures"])
    result.summary["timing_s"]["run_and_outputs"] = round(time.perf_counter() - t0, 3)
    write_json(result.summary, out / "summary.json")
    return result, out
