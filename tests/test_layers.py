"""The package's layers import one way (inertial -> gravity -> estimation -> mission -> studies -> CLI) and no
module imports itself back through another (no import cycles). Checked statically over every import statement,
module level and function level alike."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "rapins_grav"
# leaves < ins < gravity < estimation < mission < studies < cli < the package's own __init__/__main__
RANK = {"units": 0, "errors": 0, "atomic": 0, "version": 0, "ins": 1, "gravity": 2, "estimation": 3, "mission": 4,
        "studies": 5, "cli": 6, "__init__": 7, "__main__": 7}
RANK["files"] = 0  # file checks and the numba cache fallback: a leaf
RANK["fields"] = 0  # the one checker of configuration values: a leaf


def _module(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports() -> dict[str, set[str]]:
    """module -> the rapins_grav modules it imports (a name imported from a package counts as that submodule when
    it is one)."""
    modules = {_module(p): p for p in PKG.rglob("*.py")}
    graph = {}
    for mod, path in modules.items():
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("rapins_grav"):
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    out.add(sub if sub in modules else node.module)
            elif isinstance(node, ast.Import):
                out |= {a.name for a in node.names if a.name.startswith("rapins_grav")}
        out.discard(mod)
        graph[mod] = {m for m in out if m in modules}
    return graph


def _layer(mod: str) -> str:
    parts = mod.split(".")
    if len(parts) == 1:
        return "__init__"
    return parts[1]


def test_every_module_is_in_a_layer():
    unknown = sorted({_layer(m) for m in _imports()} - set(RANK))
    assert not unknown, f"modules outside the layers: {unknown}"


@pytest.mark.parametrize("layer", [k for k in RANK if k not in ("__init__", "__main__")])
def test_layer_imports_point_down(layer):
    bad = [f"{m} -> {t}" for m, targets in _imports().items() if _layer(m) == layer
           for t in targets if RANK[_layer(t)] > RANK[layer]]
    assert not bad, "imports of a higher layer: " + "; ".join(bad)


def test_no_import_cycles():
    graph = _imports()
    # the package __init__ only re-exports; a submodule naming the package itself is not an edge here
    graph = {m: {t for t in ts if t != "rapins_grav"} for m, ts in graph.items()}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_detector_finds_a_planted_cycle(tmp_path, monkeypatch):
    """The cycle check can fail: two modules that import each other are found."""
    pkg = tmp_path / "rapins_grav"
    (pkg / "ins").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "ins" / "__init__.py").write_text("")
    (pkg / "ins" / "a.py").write_text("from rapins_grav.ins import b\n")
    (pkg / "ins" / "b.py").write_text("from rapins_grav.ins.a import x\n")
    monkeypatch.setattr(__import__(__name__), "PKG", pkg)
    with pytest.raises(AssertionError, match="ins.a"):
        test_no_import_cycles()


def long_functions(limit: int = 80) -> dict[str, int]:
    """dotted.name -> lines (docstring included) of every function of the package longer than `limit` lines."""
    out = {}
    for path in PKG.rglob("*.py"):
        mod = _module(path).removeprefix("rapins_grav.")
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    out[f"{mod}.{node.name}"] = n
    return out


def test_every_function_over_80_lines_has_its_reason_in_docs_design():
    """No function over ~80 lines without a reason: each is listed, with why it stays whole, in docs/design.md."""
    text = (PKG.parent / "docs" / "design.md").read_text()
    listed = set(re.findall(r"^\| `([\w.]+)` \| \d+ \|", text, flags=re.M))
    missing = sorted(set(long_functions()) - listed)
    assert not missing, f"functions over 80 lines not explained in docs/design.md: {missing}"
