"""Monte Carlo sweeps over parameter grids: local worker processes or a Dask cluster, resumable, atomic outputs.

A sweep file (TOML) names a base scenario, a grid of dotted scenario keys and the number of runs per grid point:

    name = "resolution_sweep"                       # optional (default: the file's stem)
    base = "../scenarios/survey_lawnmower.toml"     # relative to the sweep file
    runs = 20                                       # runs per grid point (the CLI's --runs overrides it)
    seed = 20240501                                 # root entropy of numpy.random.SeedSequence
    common_seeds = false                            # true: run r uses the same seed at every grid point

    [grid]                                          # dotted keys -> lists of values (the Cartesian product)
    "gravity.map_resolution_arcmin" = [0.25, 0.5, 1, 2, 5]
    "gravity.area" = ["abyssal_plain", "seamount_chain"]

    [set]                                           # fixed overrides applied to every point (before the grid)
    duration_h = 6.0
    "route.line_count" = 3

Nested tables work too (`[grid.gravity] map_resolution_arcmin = [...]` is the same key). Values are TOML values.

Seeds: run r of grid point p (C order of the product, keys in file order) runs with the seed
``SeedSequence(seed, spawn_key=(p, r))`` -- exactly ``SeedSequence(seed).spawn(P)[p].spawn(R)[r]`` for any P > p,
R > r -- so a run's numbers do not depend on the number of runs, the worker count, the engine or the order of
completion. With ``common_seeds = true`` the key is ``(r,)``: common random numbers across grid points, which
removes the run-to-run scatter from the differences between points (e.g. between map resolutions).

Output folder DIR:
    DIR/sweep.json           the sweep definition (a rerun with a different definition into DIR is refused)
    DIR/runs/pPPPP_rRRRR.json one record per finished run (written atomically): ok, or failed with its error
    DIR/sweep.nc             xarray Dataset, dims (<one per grid key>, run, estimator)
    DIR/sweep.csv            one row per run
    DIR/resolution_effect.png when gravity.map_resolution_arcmin is swept

An interrupted sweep is resumed by running the same command again: runs with a record are not redone (failed runs
neither, unless --retry-failed). Every dict in the run summary that has a `position_error_m` block (ins, fused,
online, tercom, pmf, ...) is collected as an "estimator".
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import itertools
import json
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from rapins_grav.errors import InputError
from rapins_grav.atomic import atomic_write
from rapins_grav.mission.outputs import write_json

SWEEP_KEYS = {"name", "description", "base", "runs", "seed", "common_seeds", "grid", "set"}
# per-estimator figures: record key -> (netCDF variable, units, long name)
EST_FIELDS = {
    "rms_m": ("rms_m", "m", "RMS horizontal position error over the mission"),
    "max_m": ("max_m", "m", "maximum horizontal position error"),
    "final_m": ("final_m", "m", "horizontal position error at the end of the mission"),
    "cep50_m": ("cep50_m", "m", "CEP50: median horizontal position error over the mission (output grid)"),
    "pcrb_rms_m": ("pcrb_rms_m", "m", "RMS over the mission of the horizontal posterior Cramer-Rao bound"),
    "nees_mean": ("nees_mean", "1", "mean normalized estimation error squared"),
    "ambiguous": ("ambiguous", "1", "1 if the basin search flagged the start as ambiguous, 0 if not"),
    "converged": ("converged", "1", "1 if the solver converged, 0 if not"),
}
# error variables of the run dataset per estimator, for CEP50
_ERR_VARS = {"ins": ("err_north_ins", "err_east_ins")}
RUN_DIR = "runs"
DASK_CONNECT_TIMEOUT_S = 10.0  # how long to try to reach a Dask scheduler


# ----------------------------------------------------------------------------------------------------------------
# the sweep definition


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file. `keys[i]` is swept over `values[i]`; `fixed` are 'dotted.key=value' overrides."""

    path: str
    name: str
    base: str
    keys: tuple[str, ...]
    values: tuple[tuple, ...]
    fixed: tuple[str, ...]
    runs: int
    seed: int
    common_seeds: bool = False

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.values)

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape)) if self.keys else 0

    def points(self) -> list[tuple]:
        """Grid points in C order (the last key varies fastest); the list index is the point index p."""
        return list(itertools.product(*self.values))


def toml_value(v: Any) -> str:
    """A TOML literal for a value read from TOML (numbers, strings, booleans, arrays, inline tables)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    return json.dumps(str(v))


def _flatten(table: dict, prefix: str = "", leaf=None) -> dict[str, Any]:
    """{'a': {'b': x}} -> {'a.b': x}; a dict that is a leaf by `leaf(value)` stays a value."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not (leaf and leaf(v)):
            out.update(_flatten(v, key + ".", leaf))
        else:
            out[key] = v
    return out


def _label(v: Any) -> str:
    return v if isinstance(v, str) else toml_value(v)


def load_sweep(path: str | Path, *, runs: int | None = None) -> SweepSpec:
    """Read and check a sweep file (not yet the scenario settings: see `validate_sweep`)."""
    from rapins_grav.mission.config import read_toml

    src = str(path)
    raw = read_toml(path)
    for key in raw:
        if key not in SWEEP_KEYS:
            raise InputError(f"unknown key (known here: {', '.join(sorted(SWEEP_KEYS))})", file=src, key=key)
    base = raw.get("base")
    if not isinstance(base, str) or not base:
        raise InputError("expected the path of the base scenario (relative to the sweep file)", file=src, key="base")
    base_path = Path(base) if Path(base).is_absolute() else Path(src).parent / base
    if not base_path.is_file():
        raise InputError(f"the base scenario {str(base_path)!r} does not exist", file=src, key="base")
    grid = raw.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise InputError("expected a non-empty [grid] table of dotted scenario keys mapped to lists of values",
                         file=src, key="grid")
    flat = _flatten(grid)
    keys, values = [], []
    for k, v in flat.items():
        if not isinstance(v, list):
            raise InputError(f"expected a list of values, got {toml_value(v)}", file=src, key=f"grid.{k}")
        if not v:
            raise InputError("expected a non-empty list of values", file=src, key=f"grid.{k}")
        labels = [toml_value(x) for x in v]
        if len(set(labels)) != len(labels):
            raise InputError(f"a value appears twice in {toml_value(v)}", file=src, key=f"grid.{k}")
        keys.append(k)
        values.append(tuple(v))
    fixed_tab = raw.get("set", {})
    if not isinstance(fixed_tab, dict):
        raise InputError("expected a table of fixed overrides", file=src, key="set")
    fixed = _flatten(fixed_tab)
    for k in fixed:
        if k in flat:
            raise InputError("is both swept in [grid] and fixed in [set]", file=src, key=f"set.{k}")
    n_runs = raw.get("runs", 10) if runs is None else runs
    if isinstance(n_runs, bool) or not isinstance(n_runs, int) or n_runs < 1:
        raise InputError(f"expected a positive integer number of runs, got {n_runs!r}", file=src,
                         key="runs" if runs is None else "--runs")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"expected a non-negative integer, got {seed!r}", file=src, key="seed")
    common = raw.get("common_seeds", False)
    if not isinstance(common, bool):
        raise InputError(f"expected true or false, got {common!r}", file=src, key="common_seeds")
    name = raw.get("name", Path(src).stem)
    if not isinstance(name, str):
        raise InputError(f"expected a string, got {name!r}", file=src, key="name")
    return SweepSpec(path=src, name=name, base=str(base_path), keys=tuple(keys), values=tuple(values),
                     fixed=tuple(f"{k}={toml_value(v)}" for k, v in fixed.items()), runs=int(n_runs),
                     seed=int(seed), common_seeds=common)


def point_overrides(spec: SweepSpec, point: tuple) -> list[str]:
    """The --set overrides of one grid point: the fixed ones, then the swept ones."""
    return list(spec.fixed) + [f"{k}={toml_value(v)}" for k, v in zip(spec.keys, point)]


def run_seed(root: int, point_index: int, run: int, *, common: bool = False) -> int:
    """The seed of run `run` of grid point `point_index`: 63 bits of SeedSequence(root, spawn_key=(p, r))."""
    key = (int(run),) if common else (int(point_index), int(run))
    state = np.random.SeedSequence(int(root), spawn_key=key).generate_state(1, dtype=np.uint64)[0]
    return int(state >> np.uint64(1))


def _strip_where(err: InputError) -> str:
    """The reason part of an InputError message (without its 'file: key ...: ' prefix)."""
    text = str(err)
    for where in (f"{err.file}: key '{err.key}': ", f"{err.file}: ", f"key '{err.key}': "):
        if text.startswith(where):
            return text[len(where):]
    return text


def _validate_consumers(cfg: dict) -> None:
    """Call the validators of the sections that config.load_scenario passes through (route, gravity, fusion)."""
    from rapins_grav.ins.trajectory import plan_route
    from rapins_grav.units import HOUR

    src = cfg["_source"]
    plan_route(cfg["route"], duration_s=cfg["duration_h"] * HOUR, source=src)
    if "gravity" in cfg:
        from rapins_grav.gravity.area import load_area
        from rapins_grav.gravity.environment import gravity_config

        gc = gravity_config(cfg["gravity"], src)
        if gc.area is not None:
            try:
                load_area(gc.area)
            except InputError as err:
                raise InputError(_strip_where(err), file=src, key="gravity.area") from None
        elif not Path(gc.map_file).is_file():
            raise InputError(f"the map file {gc.map_file!r} does not exist", file=src, key="gravity.map_file")
    if "fusion" in cfg:
        if "gravity" not in cfg:
            raise InputError("a [fusion] table needs a [gravity] table (the map and the gravimeter)", file=src,
                             key="fusion")
        from rapins_grav.mission.fusion_config import fusion_config

        fusion_config(cfg["fusion"], src, step_s=float(cfg["simulation"]["step_s"]),
                      gravimeter_interval_s=gc.gravimeter.measurement_interval_s)


def validate_sweep(spec: SweepSpec) -> list[dict]:
    """Resolve and validate the scenario of every grid point; returns the resolved configs in point order.

    A bad grid or [set] value is reported against the sweep file and its grid key."""
    from rapins_grav.mission.config import load_scenario

    cfgs = []
    for point in spec.points():
        try:
            cfg = load_scenario(spec.base, point_overrides(spec, point))
            _validate_consumers(cfg)
        except InputError as err:
            key = err.key or ""
            hit = [k for k in spec.keys if key == k or key.startswith(k + ".") or k.startswith(key + ".")]
            where = f"grid.{hit[0]}" if hit else None
            if where is None:
                hits = [s.split("=", 1)[0] for s in spec.fixed]
                hits = [k for k in hits if key == k or key.startswith(k + ".") or k.startswith(key + ".")]
                where = f"set.{hits[0]}" if hits else None
            at = ", ".join(f"{k} = {_label(v)}" for k, v in zip(spec.keys, point))
            if where is None:
                raise InputError(f"{err} (at grid point {at})", file=spec.path, key=None) from None
            raise InputError(f"{_strip_where(err)} (at grid point {at}, base {spec.base})", file=spec.path,
                             key=where) from None
        cfgs.append(cfg)
    return cfgs


def _definition(spec: SweepSpec) -> dict:
    """What makes two sweeps the same (for resuming): everything but the number of runs."""
    digest = hashlib.sha256(Path(spec.base).read_bytes()).hexdigest()
    return {"name": spec.name, "base": os.path.abspath(spec.base), "base_sha256": digest, "keys": list(spec.keys),
            "values": [[_label(v) for v in vals] for vals in spec.values], "set": list(spec.fixed),
            "seed": spec.seed, "common_seeds": spec.common_seeds}


# ----------------------------------------------------------------------------------------------------------------
# one run (the task function: the same on local workers and on Dask)


def _flag(v) -> float:
    if isinstance(v, dict):
        for k in ("ambiguous", "flag", "value"):
            if k in v:
                return _flag(v[k])
        return math.nan
    if isinstance(v, (bool, np.bool_, int, float, np.integer, np.floating)):
        return float(bool(v)) if not (isinstance(v, float) and math.isnan(v)) else math.nan
    return math.nan


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def summary_figures(summary: dict, dataset=None) -> tuple[dict, dict]:
    """(estimators, extra) from a run summary: every block with a `position_error_m` dict is an estimator."""
    from rapins_grav.mission.evaluate import cep50

    est: dict[str, dict] = {}
    for name, block in summary.items():
        if not (isinstance(block, dict) and isinstance(block.get("position_error_m"), dict)):
            continue
        pe = block["position_error_m"]
        rec = {"rms_m": _num(pe.get("rms")), "max_m": _num(pe.get("max")), "final_m": _num(pe.get("final")),
               "cep50_m": _num(block.get("cep50_m", math.nan)), "pcrb_rms_m": _num(block.get("pcrb_m_rms", math.nan)),
               "nees_mean": _num(block.get("nees_mean", math.nan)), "ambiguous": _flag(block.get("ambiguity")),
               "converged": _flag(block["converged"]) if "converged" in block else math.nan}
        if dataset is not None and math.isnan(rec["cep50_m"]):
            vn, ve = _ERR_VARS.get(name, (f"err_north_{name}", f"err_east_{name}"))
            if vn in dataset and ve in dataset:
                rec["cep50_m"] = cep50(np.asarray(dataset[vn].values), np.asarray(dataset[ve].values))
        est[name] = rec
    extra = {}
    g = summary.get("gravity")
    if isinstance(g, dict):
        extra["map_minus_true_rms_mgal"] = _num(g.get("map_minus_true_rms_mgal"))
        extra["gravimeter_minus_true_std_mgal"] = _num((g.get("meas_minus_true_mgal") or {}).get("std"))
    ins = summary.get("ins")
    if isinstance(ins, dict):
        extra["ins_drift_rate_nmi_per_h"] = _num(ins.get("drift_rate_nmi_per_h"))
    return est, extra


def run_one(task: dict) -> dict:
    """Run one Monte Carlo run; never raises for a failing run: the record has status 'failed' and the error.

    `task`: point (index), run, seed, values ({key: value}) and cfg (the resolved scenario)."""
    from rapins_grav.mission.run import run_scenario

    t0 = time.perf_counter()
    rec = {"point": task["point"], "run": task["run"], "seed": task["seed"], "values": task["values"],
           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    captured = io.StringIO()  # the run's warnings go into its record, not across the progress bar
    try:
        with contextlib.redirect_stderr(captured):
            if task.get("fail"):  # test hook: a run that fails inside the worker
                raise RuntimeError(str(task["fail"]))
            res = run_scenario(task["cfg"], seed=task["seed"], progress=False)
            est, extra = summary_figures(res.summary, res.dataset)
        rec.update(status="ok", error="", estimators=est, extra=extra)
    except Exception as exc:  # noqa: BLE001 - a failed run is recorded and the sweep goes on
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        rec.update(status="failed", error=f"{type(exc).__name__}: {msg}"[:500], estimators={}, extra={})
    rec["warnings"] = [line[:300] for line in captured.getvalue().splitlines() if line.strip()][:20]
    rec["run_time_s"] = round(time.perf_counter() - t0, 4)
    rec["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return rec


# ----------------------------------------------------------------------------------------------------------------
# engines: both yield (task, record) as runs finish


def _local_results(tasks: list[dict], workers: int) -> Iterator[tuple[dict, dict]]:
    if workers <= 1:  # in-process: no pool start-up
        for t in tasks:
            yield t, run_one(t)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(max_workers=workers)
    try:
        futs = {ex.submit(run_one, t): t for t in tasks}
        for f in as_completed(futs):
            t = futs[f]
            try:
                rec = f.result()
            except BrokenProcessPool:
                raise RuntimeError("a worker process died (out of memory?); rerun the same command to resume "
                                   "the sweep") from None
            except Exception as exc:  # noqa: BLE001 - e.g. a task that cannot be pickled
                rec = _engine_failure(t, exc)
            yield t, rec
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def connect_dask(address: str):
    """A dask.distributed Client for `address`; InputError if distributed is missing or the scheduler is down."""
    try:
        from distributed import Client
    except ImportError:
        raise InputError("Dask is not installed: pip install 'rapins-grav[dask]' (dask[distributed])",
                         key="--scheduler") from None
    try:
        return Client(address, timeout=f"{DASK_CONNECT_TIMEOUT_S:g}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {address!r} ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})", key="--scheduler") from None


def _dask_results(tasks: list[dict], client) -> Iterator[tuple[dict, dict]]:
    from distributed import as_completed

    token = hashlib.sha1(f"{time.time()}:{os.getpid()}".encode()).hexdigest()[:8]
    futs = {}
    for t in tasks:
        f = client.submit(run_one, t, key=f"rapins-sweep-p{t['point']}-r{t['run']}-{token}", pure=False)
        futs[f.key] = (f, t)
    try:
        for f in as_completed([f for f, _ in futs.values()], loop=client.loop):
            t = futs[f.key][1]
            try:
                rec = f.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: record it, go on
                rec = _engine_failure(t, exc)
            f.release()
            yield t, rec
    finally:
        client.cancel([f for f, _ in futs.values()])


def _engine_failure(task: dict, exc: BaseException) -> dict:
    return {"point": task["point"], "run": task["run"], "seed": task["seed"], "values": task["values"],
            "worker": "", "status": "failed", "error": f"{type(exc).__name__}: {exc}"[:500], "estimators": {},
            "extra": {}, "run_time_s": math.nan, "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


# ----------------------------------------------------------------------------------------------------------------
# the sweep


def record_path(out_dir: Path, point: int, run: int) -> Path:
    return Path(out_dir) / RUN_DIR / f"p{point:04d}_r{run:04d}.json"


def read_records(out_dir: str | Path) -> dict[tuple[int, int], dict]:
    """All readable run records of DIR/runs, keyed by (point, run)."""
    recs = {}
    for p in sorted((Path(out_dir) / RUN_DIR).glob("p*_r*.json")):
        try:
            rec = json.loads(p.read_text())
            recs[(int(rec["point"]), int(rec["run"]))] = rec
        except (ValueError, KeyError, OSError):
            continue  # unreadable: the run is redone
    return recs


@dataclass(frozen=True)
class SweepOutcome:
    out_dir: Path
    n_total: int        # runs in the sweep (points x runs)
    n_done_before: int  # runs found finished in DIR (skipped)
    n_ran: int          # runs executed now
    n_failed: int       # failed runs in the sweep (all records)
    elapsed_s: float
    files: tuple[Path, ...]


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, retry_failed: bool = False, _fail: dict | None = None) -> SweepOutcome:
    """Run (or resume) the sweep into `out_dir` and write sweep.nc, sweep.csv and the figures.

    workers: local worker processes (default os.cpu_count(); 1 runs in this process). scheduler: a Dask scheduler
    address (tcp://host:port): the runs go to that cluster instead. `_fail` maps (point, run) to an error message
    for tests (that run raises inside the worker)."""
    from rapins_grav.mission.progress import Progress

    out = Path(out_dir)
    cfgs = validate_sweep(spec)
    client = connect_dask(scheduler) if scheduler else None
    try:
        definition = _definition(spec)
        manifest = out / "sweep.json"
        if manifest.is_file():
            try:
                old = json.loads(manifest.read_text())
            except ValueError:
                old = None
            if old is not None and old.get("definition") != definition:
                diff = [k for k in definition if (old.get("definition") or {}).get(k) != definition[k]]
                raise InputError(f"the folder holds the runs of a different sweep (differs in: {', '.join(diff)}); "
                                 "use another --out or delete it", file=str(out), key="--out")
        write_json({"definition": definition, "runs": spec.runs, "sweep_file": spec.path}, manifest)

        done = read_records(out)
        points = spec.points()
        tasks, n_before = [], 0
        for p, point in enumerate(points):
            for r in range(spec.runs):
                seed = run_seed(spec.seed, p, r, common=spec.common_seeds)
                rec = done.get((p, r))
                if rec is not None and rec.get("seed") == seed and (rec.get("status") == "ok" or not retry_failed):
                    n_before += 1
                    continue
                task = {"point": p, "run": r, "seed": seed, "cfg": cfgs[p],
                        "values": {k: v for k, v in zip(spec.keys, point)}}
                if _fail and (p, r) in _fail:
                    task["fail"] = _fail[(p, r)]
                tasks.append(task)

        n_workers = max(1, min(workers or os.cpu_count() or 1, max(len(tasks), 1)))
        bar = Progress(len(tasks), enabled=progress and bool(tasks))
        t0 = time.perf_counter()
        n_ran = n_fail_now = 0
        results = _dask_results(tasks, client) if client is not None else _local_results(tasks, n_workers)
        try:
            for task, rec in results:
                write_json(rec, record_path(out, task["point"], task["run"]))
                n_ran += 1
                n_fail_now += rec["status"] != "ok"
                bar.step(f"{n_ran}/{len(tasks)} runs, {n_fail_now} failed")
        finally:
            bar.close()
            close = getattr(results, "close", None)
            if close:
                close()
        elapsed = time.perf_counter() - t0
    finally:
        if client is not None:
            client.close()

    ds = collect(spec, out)
    files = write_results(ds, out)
    n_failed = int((ds["status"].values == "failed").sum())
    return SweepOutcome(out, spec.n_points * spec.runs, n_before, n_ran, n_failed, elapsed, tuple(files))


# ----------------------------------------------------------------------------------------------------------------
# results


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
    order = {"ins": 0, "fused": 1, "online": 2}
    names.sort(key=lambda n: (order.get(n, 3), n))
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
    coords["estimator"] = ("estimator", np.array(names, dtype=object), {"long_name": "estimator (summary block)"})
    ds = xr.Dataset(coords=coords)
    for f, (var, units, long) in EST_FIELDS.items():
        ds[var] = (dims + ("estimator",), est[f], {"units": units, "long_name": long})
    for f in extras:
        ds[f] = (dims, ext[f], {"units": _units_of(f) or ("nmi h-1" if f.endswith("_nmi_per_h") else "1"),
                                "long_name": f"run summary figure {f}"})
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
    """sweep.nc, sweep.csv and (when the map resolution is swept) resolution_effect*.png, each written atomically."""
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
    return files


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
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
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
                    c = colors[k % len(colors)]
                    ax.plot(res[order], med, "o-", color=c, label=f"{n} (median)")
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
                    ax.plot(res[order], med, "-.", color="0.45", label="INS only (median)")
                    ax.fill_between(res[order], lo, hi, color="0.6", alpha=0.15, lw=0)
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


# ----------------------------------------------------------------------------------------------------------------
# command line


def cmd_sweep(args) -> int:
    if args.runs is not None and args.runs < 1:
        raise InputError(f"expected a positive number of runs, got {args.runs}", key="--runs")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"expected a positive number of workers, got {args.workers}", key="--workers")
    spec = load_sweep(args.sweep, runs=args.runs)
    out = args.out or f"out/sweeps/{spec.name}"
    try:
        oc = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, progress=not args.quiet,
                       retry_failed=args.retry_failed)
    except RuntimeError as err:
        import sys
        print(f"rapins-grav: {err}", file=sys.stderr)
        return 1
    rate = oc.n_ran / oc.elapsed_s * 60.0 if oc.elapsed_s > 0 and oc.n_ran else float("nan")
    print(f"  sweep {spec.name}: {spec.n_points} points x {spec.runs} runs = {oc.n_total} runs; "
          f"{oc.n_done_before} already done, {oc.n_ran} run now in {oc.elapsed_s:.1f} s ({rate:.1f} runs/min), "
          f"{oc.n_failed} failed")
    for f in oc.files:
        print(f"  wrote {f}")
    return 0


def add_sweep_command(sub) -> None:
    """Register `rapins-grav sweep` on the CLI's subparsers."""
    s = sub.add_parser("sweep", help="Monte Carlo sweep over a parameter grid (local processes or a Dask cluster)")
    s.add_argument("sweep", help="sweep TOML file (base scenario, [grid], [set], runs, seed)")
    s.add_argument("--runs", type=int, help="runs per grid point (default: 'runs' of the sweep file)")
    s.add_argument("--workers", type=int, help="local worker processes (default: os.cpu_count())")
    s.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address, e.g. tcp://10.0.0.5:8786")
    s.add_argument("--out", help="output folder (default out/sweeps/<sweep name>); rerun to resume")
    s.add_argument("--retry-failed", action="store_true", help="redo runs recorded as failed")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sweep)


__all__ = ["SweepSpec", "SweepOutcome", "load_sweep", "validate_sweep", "point_overrides", "run_seed", "run_one",
           "summary_figures", "run_sweep", "collect", "write_results", "plot_resolution_effect", "read_records",
           "connect_dask", "add_sweep_command", "toml_value"]
