"""Writing a run's outputs atomically: result.nc, summary.json, the figures and, last, complete.json.

Every file is written under a temporary name in the output folder and renamed into place, so an interrupted or
failed run never leaves a half-written file under a final name. A run killed outright (SIGKILL) cannot remove its
temporary file: the next run into the same folder does. The completion marker complete.json is written after
everything else (and removed before a folder is rewritten), so a folder without it was interrupted.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from rapins_grav.atomic import atomic_write, begin_folder, mark_complete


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


def write_outputs(result, out_dir: str | Path, *, figures: bool = True, progress=None, t_start: float | None = None,
                  t_command: float | None = None, parallel: bool = False) -> list[Path]:
    """Write result.nc, the run's further products (map_posterior.nc), summary.json, the PNG figures (if `figures`)
    and, last, the completion marker (complete.json) of a RunResult into out_dir. Stale temporaries of an
    interrupted earlier run into the folder and its old marker are removed first, so a folder without the marker is
    an interrupted one. The results (result.nc, the products, summary.json) are written before the figures are
    drawn: the bar of `progress` (a `Progress` with an "outputs" stage) says they are ready while the figures are
    drawn, and summary.json is written again after them with their time.

    The summary's timing_s (s) gets `result_nc` (result.nc and the products), `figures` (with their imports,
    matplotlib) and `outputs` (the two and summary.json); with `parallel` on two free cores a forked child starts
    drawing its share of the figures before result.nc is written (`mission.figures.start_figures`), `figures` is
    then the time from its start to the last figure and `outputs_overlap` the seconds counted in both (result.nc's);
    with t_start (a time.perf_counter() value: the run's
    start) `run_and_outputs`, the time since then; with t_command too (the command's start, e.g. the process's)
    `startup` = t_start - t_command and `command` = the time since t_command; and `breakdown` (`timing_breakdown`).
    These are taken just before the last summary.json is written, so the file's own writing (and complete.json's)
    is the only part of the command they leave out (milliseconds). `parallel`: the figures drawn in two processes
    (`mission.figures.run_figures`)."""
    t_out = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    begin_folder(out)
    written = [out / "result.nc", out / "summary.json"]
    ts = result.summary.setdefault("timing_s", {})
    ts.pop("outputs_overlap", None)                  # (an earlier writing's)
    drawing, fig_s = None, 0.0
    if figures and parallel:   # their data exist: a child starts drawing its share while result.nc is written
        from rapins_grav.mission.figures import RESULT_NC_COST, start_figures

        drawing = start_figures(result.dataset, result.summary, out, parallel=True, head_start=RESULT_NC_COST)
        fig_s = time.perf_counter() - t_out          # the figures' imports and the fork
    nc_s = _write_results(result, out, written, ts, drawing)
    if drawing is not None and drawing.forked:       # the child drew while result.nc was written
        fig_s += nc_s

    def stamp():
        now = time.perf_counter()
        ts["outputs"] = round(now - t_out, 3)
        if t_start is not None:
            ts["run_and_outputs"] = round(now - t_start, 3)
            if t_command is not None:
                ts["startup"] = round(t_start - t_command, 3)
                ts["command"] = round(now - t_command, 3)
        ts["breakdown"] = timing_breakdown(ts)
        write_json(result.summary, written[1])

    if figures:
        try:
            ts["figures"] = None                      # (being drawn: the first summary.json says so)
            stamp()
            if progress is not None:
                progress.within("outputs", 0.3)
                progress.set(progress.done, "results ready (result.nc, summary.json); drawing the figures")
            t_fig = time.perf_counter()
            if drawing is None:
                from rapins_grav.mission.figures import run_figures

                written += run_figures(result.dataset, result.summary, out, parallel=parallel)
            else:
                written += drawing.finish()
        except BaseException:
            if drawing is not None:
                drawing.cancel()
            raise
        ts["figures"] = round(fig_s + time.perf_counter() - t_fig, 3)
    stamp()
    mark_complete(out, written, scenario=result.summary.get("scenario"), seed=result.summary.get("seed"))
    if progress is not None:
        progress.step("outputs")
    return written


def _write_results(result, out: Path, written: list, ts: dict, drawing) -> float:
    """result.nc and the run's further products into `out`, their paths appended to `written`, their time into
    ts["result_nc"] and, when a forked `drawing` (`mission.figures.FigureDrawing`) drew beside them,
    ts["outputs_overlap"]; the drawing's child is ended if the writing fails. Returns their time, s."""
    t_nc = time.perf_counter()
    try:
        write_netcdf(result.dataset, written[0])
        for name, ds in getattr(result, "products", {}).items():   # map_posterior.nc (output.map_posterior)
            written.append(out / name)
            write_netcdf(ds, written[-1])
    except BaseException:
        if drawing is not None:
            drawing.cancel()
        raise
    nc_s = time.perf_counter() - t_nc
    ts["result_nc"] = round(nc_s, 3)
    if drawing is not None and drawing.forked:
        ts["outputs_overlap"] = ts["result_nc"]
    return nc_s


# timing_s keys of a run's stages by the part of the breakdown they belong to (the rest of the run: "run_other")
_BREAKDOWN = {"simulation": ("trajectory", "sensors", "navigator", "gravimeter"), "map": ("gravity_field",),
              "problem": ("fusion_problem",), "batch": ("fusion_batch",), "online": ("fusion_online",),
              "checks_and_evaluation": ("fusion_integrity", "fusion_bounds", "fusion_eval")}


def timing_breakdown(ts: dict) -> dict:
    """The parts of a command's time (s) from a summary's timing_s `ts`: imports, load_and_check (the rest of the
    start-up), simulation, map (the truth field and the map product), problem, batch, online, baselines (every
    other estimator), checks_and_evaluation, overlap (minus the seconds the batch and online smoothers and their
    checks ran at once in two processes, `fusion_overlap`), run_other (the rest of the run), result_nc, figures,
    outputs_overlap (minus the seconds the figures were drawn while result.nc was written, `outputs_overlap`),
    and other (the rest of the command, e.g. summary.json): they add up to `command` (to `run_and_outputs` without
    it, the run's parts alone without either). A part not measured is left out."""
    out = {}
    if "startup" in ts:
        out["imports"] = ts.get("imports", 0.0)
        out["load_and_check"] = ts["startup"] - out["imports"]
    run_parts = 0.0
    for part, keys in _BREAKDOWN.items():
        vals = [ts[k] for k in keys if ts.get(k) is not None]
        if vals:
            out[part] = sum(vals)
            run_parts += out[part]
    base = [v for k, v in ts.items() if k.startswith("estimator_") and v is not None]
    if base:
        out["baselines"] = sum(base)
        run_parts += out["baselines"]
    if ts.get("fusion_overlap"):           # the batch and online smoothers at once on two cores: counted twice above
        out["overlap"] = -ts["fusion_overlap"]
        run_parts += out["overlap"]
    if "total_run" in ts:
        out["run_other"] = ts["total_run"] - run_parts
    for k in ("result_nc", "figures"):
        if ts.get(k) is not None:
            out[k] = ts[k]
    if ts.get("outputs_overlap") and ts.get("figures") is not None:   # figures drawn while result.nc was written
        out["outputs_overlap"] = -ts["outputs_overlap"]
    total = ts.get("command", ts.get("run_and_outputs"))
    if total is not None:
        out["other"] = total - sum(out.values())
    return {k: round(v, 3) for k, v in out.items()}


def run_to_folder(scenario, out_dir=None, *, seed: int | None = None, overrides=None, progress: bool = False,
                  t_command: float | None = None, parallel: bool = False):
    """`rapins-grav run`: load the scenario (with `overrides`), run it, write every output into `out_dir`
    (default out/<scenario name>). Returns (RunResult, out_dir). t_command: the time.perf_counter() value at which
    the command started (default: now), for the summary's `startup` and `command` times (see write_outputs); its
    timing_s also gets `imports`, the simulator's imports (numba, scipy, xarray, gtsam), part of `startup`.
    parallel: the batch and online smoothers, and the figures, on two cores (`run.run_scenario`, `write_outputs`)."""
    t_command = time.perf_counter() if t_command is None else t_command
    from rapins_grav.files import check_output_dir
    from rapins_grav.mission.check import check_scenario
    from rapins_grav.mission.config import load_scenario

    cfg = load_scenario(scenario, overrides or [])
    out = check_output_dir(out_dir or f"out/{cfg['name']}", "--out")  # before the run, not after it
    sc = check_scenario(cfg)   # parsed once, before the simulator's heavy imports: a bad scenario is refused at once
    t_imports = time.perf_counter()
    from rapins_grav.mission.progress import Progress
    from rapins_grav.mission.run import run_scenario, run_stages

    t0 = time.perf_counter()   # the run starts: start-up (interpreter, imports, load and check) is t0 - t_command
    imports_s = t0 - t_imports
    bar = Progress(stages=run_stages(sc, outputs=True), enabled=progress)
    result = run_scenario(sc, seed=seed, progress=bar, parallel=parallel)
    result.summary.setdefault("timing_s", {})["imports"] = round(imports_s, 3)
    try:
        write_outputs(result, out, figures=sc.output.figures, progress=bar, t_start=t0, t_command=t_command,
                      parallel=parallel)
    except BaseException:
        bar.clear()
        raise
    bar.finish()
    return result, out
