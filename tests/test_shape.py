"""The package's shape (issue 19, "one model, one home"): no module over 500 lines, at most 6 functions over 80
lines (each with its reason in docs/design.md), estimator names listed only in the registry, and the scenario's
source file read only where the scenario is parsed. Checked statically with the AST; each check is also run on a
planted example, so that it can fail."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import test_layers
from test_layers import long_functions

PKG = Path(__file__).resolve().parents[1] / "rapins_grav"
MAX_MODULE_LINES = 500
MAX_LONG_FUNCTIONS = 6      # functions over 80 lines

# module (path under rapins_grav/) -> why it stays over MAX_MODULE_LINES
LONG_MODULES: dict[str, str] = {}

REGISTRY = "mission/estimators.py"                     # the one module that lists estimator names
SCENARIO_READERS = ("mission/config.py", "mission/scenario.py")   # load the TOML / parse it into typed objects
BELOW_SCENARIO = ("ins", "gravity", "estimation", "mission")        # the layers that get what the parse made


def _modules(pkg: Path):
    """(path under the package, source text) of every module of the package."""
    for path in sorted(pkg.rglob("*.py")):
        yield path.relative_to(pkg).as_posix(), path.read_text()


# ---- modules over 500 lines

def long_modules(pkg: Path = PKG, limit: int = MAX_MODULE_LINES) -> dict[str, int]:
    """path under the package -> lines of every module longer than `limit` lines."""
    return {rel: n for rel, text in _modules(pkg) if (n := len(text.splitlines())) > limit}


def check_module_lengths(pkg: Path = PKG, allowed: dict[str, str] = LONG_MODULES) -> None:
    over = long_modules(pkg)
    unexplained = sorted(set(over) - set(allowed))
    assert not unexplained, (f"modules over {MAX_MODULE_LINES} lines (split them by concept): "
                             + ", ".join(f"{m} ({over[m]})" for m in unexplained))
    stale = sorted(set(allowed) - set(over))
    assert not stale, f"allowed long modules that are no longer long (drop them from LONG_MODULES): {stale}"


def test_no_module_over_500_lines():
    assert all(why.strip() for why in LONG_MODULES.values()), "every allowed long module needs its reason"
    check_module_lengths()


def test_module_length_check_finds_a_planted_long_module(tmp_path):
    pkg = tmp_path / "rapins_grav"
    (pkg / "ins").mkdir(parents=True)
    (pkg / "ins" / "short.py").write_text("x = 1\n")
    (pkg / "ins" / "long.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    with pytest.raises(AssertionError, match=r"ins/long.py \(501\)"):
        check_module_lengths(pkg, {})
    check_module_lengths(pkg, {"ins/long.py": "a reason"})
    with pytest.raises(AssertionError, match="no longer long"):
        check_module_lengths(pkg, {"ins/long.py": "a reason", "ins/short.py": "a stale reason"})


# ---- functions over 80 lines (the reasons are docs/design.md's table; tests/test_layers.py checks every one is
# there)

def design_table(text: str) -> set[str]:
    """The functions docs/design.md's "Functions over 80 lines" table lists."""
    return set(re.findall(r"^\| `([\w.]+)` \| \d+ \|", text, flags=re.M))


def check_long_functions(long: dict[str, int], listed: set[str]) -> None:
    assert len(long) <= MAX_LONG_FUNCTIONS, (f"{len(long)} functions over 80 lines (at most {MAX_LONG_FUNCTIONS}): "
                                             + ", ".join(f"{k} ({v})" for k, v in sorted(long.items())))
    stale = sorted(listed - set(long))
    assert not stale, f"docs/design.md lists functions that are not over 80 lines (any more): {stale}"


def test_at_most_six_functions_over_80_lines_and_no_stale_reason():
    check_long_functions(long_functions(), design_table((PKG.parent / "docs" / "design.md").read_text()))


def test_long_function_check_finds_planted_functions(tmp_path, monkeypatch):
    pkg = tmp_path / "rapins_grav"
    (pkg / "ins").mkdir(parents=True)
    body = "".join(f"    x{i} = {i}\n" for i in range(81))
    (pkg / "ins" / "a.py").write_text("".join(f"def f{k}():\n{body}" for k in range(MAX_LONG_FUNCTIONS + 1)))
    monkeypatch.setattr(test_layers, "PKG", pkg)
    long = long_functions()
    assert sorted(long) == [f"ins.a.f{k}" for k in range(MAX_LONG_FUNCTIONS + 1)]
    with pytest.raises(AssertionError, match=f"{MAX_LONG_FUNCTIONS + 1} functions over 80 lines"):
        check_long_functions(long, set(long))
    del long["ins.a.f0"]
    check_long_functions(long, set(long))
    with pytest.raises(AssertionError, match=r"not over 80 lines.*ins\.a\.f0"):
        check_long_functions(long, set(long) | {"ins.a.f0"})
    table = "| function | lines | why |\n|---|---:|---|\n| `ins.a.f1` | 82 | a reason |\n"
    assert design_table(table) == {"ins.a.f1"}


# ---- estimator names: listed in the registry only

def estimator_names() -> set[str]:
    """Every name an estimator goes by: configuration name, output name, aliases."""
    from rapins_grav.mission import estimators

    return {n for e in estimators.registered() for n in (e.name, e.output, *e.aliases)}


def _names_in(display, names) -> list[str]:
    out = []
    for el in display.elts:
        if isinstance(el, ast.Constant) and isinstance(el.value, str) and el.value in names:
            out.append(el.value)
        elif isinstance(el, (ast.List, ast.Tuple, ast.Set)):
            out += _names_in(el, names)
    return out


def estimator_lists(pkg: Path, names: set[str]) -> list[str]:
    """'path:line [names]' of every list, tuple or set display outside the registry that holds two or more
    estimator names (nested displays count with the outer one: ``(("batch", 0), ("online", 1))`` is a list of
    estimators). A name alone (a subscript, a report key, a docstring) is not a list."""
    found = []
    for rel, text in _modules(pkg):
        if rel == REGISTRY:
            continue
        inner = set()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.List, ast.Tuple, ast.Set)) and id(node) not in inner:
                inner |= {id(n) for n in ast.walk(node) if n is not node}
                hits = _names_in(node, names)
                if len(hits) >= 2:
                    found.append(f"{rel}:{node.lineno} {hits}")
    return found


def test_estimator_names_are_listed_only_in_the_registry():
    found = estimator_lists(PKG, estimator_names())
    assert not found, ("lists of estimator names outside mission/estimators.py (derive them from the registry): "
                       + "; ".join(found))


def test_estimator_list_scan_finds_a_planted_list(tmp_path):
    pkg = tmp_path / "rapins_grav"
    (pkg / "studies").mkdir(parents=True)
    (pkg / "mission").mkdir()
    (pkg / "mission" / "estimators.py").write_text('ALL = ("batch", "online")\n')
    (pkg / "studies" / "ok.py").write_text('"""batch and online."""\nx = s["batch"]\ny = {"batch": 1, "online": 2}\n'
                                           'z = ("batch", "ins")\n')
    (pkg / "studies" / "bad.py").write_text('for k in ("batch", "online"):\n    pass\n'
                                            'for k, i in (("batch", 0), ("online", 1)):\n    pass\n')
    found = estimator_lists(pkg, {"batch", "online", "fused"})
    assert found == ["studies/bad.py:1 ['batch', 'online']", "studies/bad.py:3 ['batch', 'online']"]


# ---- the scenario's source file: read where the scenario is parsed, carried in the typed objects below

def source_reads(pkg: Path) -> list[str]:
    """'path:line' of every read of a ``["_source"]`` subscript in the layers below the scenario's parse."""
    found = []
    for rel, text in _modules(pkg):
        if rel in SCENARIO_READERS or rel.split("/")[0] not in BELOW_SCENARIO:
            continue
        for node in ast.walk(ast.parse(text)):
            if (isinstance(node, ast.Subscript) and isinstance(node.ctx, ast.Load)
                    and isinstance(node.slice, ast.Constant) and node.slice.value == "_source"):
                found.append(f"{rel}:{node.lineno}")
    return found


def test_no_source_subscript_below_the_scenario_parse():
    found = source_reads(PKG)
    assert not found, 'cfg["_source"] read below mission/scenario.py (take the typed objects): ' + "; ".join(found)


def test_source_scan_finds_a_planted_read(tmp_path):
    pkg = tmp_path / "rapins_grav"
    for d in ("ins", "mission", "studies"):
        (pkg / d).mkdir(parents=True)
    (pkg / "mission" / "config.py").write_text('cfg["_source"] = "a.toml"\nsrc = cfg["_source"]\n')
    (pkg / "mission" / "scenario.py").write_text('src = cfg["_source"]\n')
    (pkg / "studies" / "s.py").write_text('src = cfg["_source"]\n')
    (pkg / "ins" / "sensors.py").write_text('x = 1\nsrc = cfg["_source"]\n')
    assert source_reads(pkg) == ["ins/sensors.py:2"]
