"""Counts of how the scenario configuration flows through the package (issue 19, item 1).

    python tools/count_config_use.py [package_dir]

- whole-dict functions: a parameter named cfg / scenario subscripted with a string (p["k"], p.get("k")), or any
  parameter subscripted with a top-level scenario key (simulation, route, gravity, fusion, _source, duration_h, ...);
- sub-table functions: a parameter subscripted with a key of a scenario section (a leaf key of config.SCHEMA, of
  [fusion], [gravity], [gravity.gravimeter] or [route]) and not counted as whole-dict;
  parameters named as outputs or records (NOT_CONFIG: summary, task, timing, an area file's table, ...) are skipped;
- sites: `["simulation"]["step_s"]` and `["_source"]` subscripts;
- calls of gravity_config(, fusion_config(, damping_gains( (call sites in the package).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

# parameters that hold outputs or records, not configuration (their keys can look like scenario keys)
NOT_CONFIG = {"summary", "s", "d", "task", "timing", "rec", "record", "r_attrs", "map_attrs", "ds", "res", "attrs",
              "out", "area", "field", "spec"}
TOP = {"name", "description", "duration_h", "simulation", "initial_errors", "gyro", "accelerometer", "log",
       "depth_gauge", "damping", "output", "faults", "route", "gravity", "fusion", "_source"}


def _leaf_keys() -> set[str]:
    from rapins_grav.gravity.environment import KEYS
    from rapins_grav.gravity.gravimeter import GravimeterConfig
    from rapins_grav.mission.config import SCHEMA, Field
    from rapins_grav.mission.fusion_config import FusionConfig

    keys: set[str] = set()

    def walk(table):
        for k, v in table.items():
            if isinstance(v, dict):
                keys.add(k)
                walk(v)
            elif isinstance(v, Field):
                keys.add(k)

    for sec, spec in SCHEMA.items():
        if isinstance(spec, dict):
            walk(spec)
    keys |= set(FusionConfig.__dataclass_fields__) | set(KEYS) | set(GravimeterConfig.__dataclass_fields__)
    keys |= {"kind", "speed_m_s", "depth_m", "start_lat_deg", "start_lon_deg", "heading_deg", "legs", "waypoints",
             "turn_rate_deg_s", "accel_m_s2", "line_length_km", "line_spacing_km", "n_lines", "first_turn"}
    return keys - TOP


def _str_key(node: ast.AST, name: str) -> str | None:
    """The string key of `name["k"]` or `name.get("k", ...)`, else None."""
    if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == name \
            and isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
        return node.slice.value
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get" \
            and isinstance(node.func.value, ast.Name) and node.func.value.id == name and node.args \
            and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
        return node.args[0].value
    return None


def count(root: Path) -> dict:
    leaves = _leaf_keys()
    whole, sub, step_sites, source_sites = [], [], [], []
    calls = {"gravity_config": [], "fusion_config": [], "damping_gains": []}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).as_posix()
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant):
                if node.slice.value == "_source":
                    source_sites.append(f"{rel}:{node.lineno}")
                if node.slice.value == "step_s" and isinstance(node.value, ast.Subscript) \
                        and isinstance(node.value.slice, ast.Constant) and node.value.slice.value == "simulation":
                    step_sites.append(f"{rel}:{node.lineno}")
            if isinstance(node, ast.Call):
                fn = node.func.id if isinstance(node.func, ast.Name) else \
                    node.func.attr if isinstance(node.func, ast.Attribute) else None
                if fn in calls:
                    calls[fn].append(f"{rel}:{node.lineno}")
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            params = [a.arg for a in (*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs)]
            body = [n for stmt in node.body for n in ast.walk(stmt)]
            kind = None
            for p in params:
                if p in NOT_CONFIG:
                    continue
                keys = {k for n in body if (k := _str_key(n, p)) is not None}
                if keys & TOP or (p in ("cfg", "scenario") and keys):
                    kind = "whole"
                    break
                if keys & leaves:
                    kind = kind or "sub"
            if kind == "whole":
                whole.append(f"{rel}:{node.lineno} {node.name}")
            elif kind == "sub":
                sub.append(f"{rel}:{node.lineno} {node.name}")
    return {"whole": whole, "sub": sub, "step_s": step_sites, "_source": source_sites, "calls": calls}


def main(argv: list[str]) -> None:
    root = Path(argv[0] if argv else "rapins_grav").resolve()
    res = count(root)
    below = ("ins/", "gravity/", "estimation/")
    for label in ("whole", "sub"):
        rows = res[label]
        n_ins = sum("rapins_grav/ins/" in r for r in rows)
        n_below = sum(any(f"rapins_grav/{b}" in r for b in below) for r in rows)
        print(f"functions taking {'the whole scenario dict' if label == 'whole' else 'raw TOML sub-tables'}: "
              f"{len(rows)} (ins/ {n_ins}, below mission/ {n_below})")
        for r in rows:
            print("   ", r)
    for label in ("step_s", "_source"):
        rows = res[label]
        print(f"sites reading {'[simulation][step_s]' if label == 'step_s' else '[_source]'}: {len(rows)} in "
              f"{len({r.split(':')[0] for r in rows})} files")
        for r in rows:
            print("   ", r)
    for fn, rows in res["calls"].items():
        print(f"call sites of {fn}: {len(rows)}")
        for r in rows:
            print("   ", r)


if __name__ == "__main__":
    main(sys.argv[1:])
