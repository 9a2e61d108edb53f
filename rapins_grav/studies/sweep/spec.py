"""A sweep file: base scenario, grid of dotted scenario keys, runs per point, seeds; parsing and validation.

The format and the seed rule are in `rapins_grav.studies.sweep` (package docstring).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rapins_grav.errors import InputError

if TYPE_CHECKING:   # the mission's modules load when a sweep is validated, not at import
    from rapins_grav.mission.scenario import Scenario

SWEEP_KEYS = {"name", "description", "base", "runs", "seed", "common_seeds", "grid", "set"}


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
    from rapins_grav.mission.config import check_seed, read_toml

    src = str(path)
    raw = read_toml(path)
    if "base" not in raw and "grid" not in raw and ("route" in raw or "duration_h" in raw):
        raise InputError("is a scenario file (it has [route] or duration_h, and no 'base' or [grid]), not a sweep: "
                         "run it with `rapins-grav run`", file=src)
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
    seed = check_seed(raw.get("seed", 0), "seed", src)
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


def _validate_consumers(cfg: dict) -> Scenario:
    """Every check of a grid point's scenario that needs no simulation (`mission.check.check_scenario`); returns
    its Scenario."""
    from rapins_grav.mission.check import check_scenario

    return check_scenario(cfg)


def validate_sweep(spec: SweepSpec) -> list[Scenario]:
    """Resolve, parse and check the scenario of every grid point, once for all its runs.

    A bad grid or [set] value is reported against the sweep file and its grid key.

    Parameters
    ----------
    spec : SweepSpec
        The sweep (`load_sweep`).

    Returns
    -------
    list of mission.scenario.Scenario
        The checked scenarios in point order (`mission.check.check_scenario`: parsed, the map's coverage of the
        route); each one's `table` is the grid point's resolved configuration. The runs receive them as they are
        (a Scenario pickles to a few kB), so no worker parses or checks a scenario again.
    """
    from rapins_grav.mission.config import load_scenario

    scenarios = []
    for point in spec.points():
        try:
            sc = _validate_consumers(load_scenario(spec.base, point_overrides(spec, point)))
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
        scenarios.append(sc)
    return scenarios


def _definition(spec: SweepSpec) -> dict:
    """What makes two sweeps the same (for resuming): everything but the number of runs."""
    digest = hashlib.sha256(Path(spec.base).read_bytes()).hexdigest()
    return {"name": spec.name, "base": os.path.abspath(spec.base), "base_sha256": digest, "keys": list(spec.keys),
            "values": [[_label(v) for v in vals] for vals in spec.values], "set": list(spec.fixed),
            "seed": spec.seed, "common_seeds": spec.common_seeds}

