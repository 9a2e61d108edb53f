"""Counts of issue 19 (the code's shape) over a checkout: python tools/shape_counts.py [ROOT]. Heuristic AST and grep
counts: functions taking the scenario dict, raw sub-tables, config reads, map-error branches, estimator-name
modules, state indices, long functions and modules, public names without a docstring, README lines."""
import ast, re, subprocess, sys
from pathlib import Path
root = Path(sys.argv[1] if len(sys.argv) > 1 else "."); pkg = root / "rapins_grav"
files = sorted(pkg.rglob("*.py"))
def rel(p): return str(p.relative_to(root))
dict_funcs, sub_funcs, long_funcs, nodoc, pub = [], [], [], [], 0
for p in files:
    t = ast.parse(p.read_text())
    for n in ast.walk(t):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
            L = n.end_lineno - n.lineno + 1
            if L > 80: long_funcs.append((L, rel(p), n.name))
            args = [a.arg for a in n.args.args + n.args.kwonlyargs]
            names = {a for a in args if a in ("cfg", "scenario", "config", "raw")}
            subs = set()
            for m in ast.walk(n):
                if isinstance(m, ast.Subscript) and isinstance(m.value, ast.Name) and isinstance(m.slice, ast.Constant) and isinstance(m.slice.value, str):
                    subs.add((m.value.id, m.slice.value))
            top = {"simulation", "route", "gravity", "fusion", "_source", "duration_h", "gyro", "accelerometer", "log", "damping", "initial_errors", "gravimeter", "faults", "output"}
            if any(v in names and k in top for v, k in subs): dict_funcs.append((rel(p), n.name))
            elif any(v.startswith("cfg") or v in ("table", "gcfg", "lg", "rt", "route") for v, _ in subs if v in args): sub_funcs.append((rel(p), n.name))
            top_level = n.name[:1] != "_" and isinstance(n, ast.FunctionDef)
    for n in t.body:
        for m in ([n] + (n.body if isinstance(n, ast.ClassDef) else [])):
            if isinstance(m, (ast.FunctionDef, ast.ClassDef)) and not m.name.startswith("_"):
                pub += 1
                if not ast.get_docstring(m): nodoc.append((rel(p), m.name))
big = [(len(p.read_text().splitlines()), rel(p)) for p in files if len(p.read_text().splitlines()) > 500]
def grep(pat, where=("rapins_grav",)):
    out = subprocess.run(["grep", "-rnE", pat, *where, "--include=*.py"], cwd=root, capture_output=True, text=True).stdout
    return [l for l in out.splitlines() if l]
below = lambda rows: [r for r in rows if not r[0].startswith(("rapins_grav/mission", "rapins_grav/studies", "rapins_grav/cli"))]
print("functions taking the scenario dict:", len(dict_funcs), "| in ins/:", sum(r[0].startswith("rapins_grav/ins") for r in dict_funcs), "| below mission/:", len(below(dict_funcs)))
print("functions subscripting raw sub-tables:", len(sub_funcs), "| in ins/:", sum(r[0].startswith("rapins_grav/ins") for r in sub_funcs))
print('sites ["simulation"]["step_s"]:', len(grep(r'\["simulation"\]\["step_s"\]')), '| ["_source"]:', len(grep(r'\["_source"\]')))
print("'map_field is None' / 'ids is None' branches:", len(grep(r"map_field is None|ids is None|map_field is not None|ids is not None")))
est = grep(r"[\"'](tercom|iccp|pmf|ekf)[\"']")
print("modules naming baseline estimators:", len({l.split(":")[0] for l in est}))
print('"fused" occurrences:', len(grep(r"fused")), "in files:", len({l.split(':')[0] for l in grep(r'fused')}))
idx = [l for l in grep(r"IDX\[|\bI_(N|E|VE|VN|BGRAV|EMAP)\b|\bN24\b|\bVEL\b|\[:24|:24\]|\(24\)|, 24\b|\b24\]")
       if not re.search(r"duration_h|24 h|leggauss|24\.0", l)]
print("literal state indices (IDX[, I_N.., N24, VEL, [:24] ...):", len(idx))
print("functions > 80 lines:", len(long_funcs)); [print("   ", *r) for r in sorted(long_funcs, reverse=True)]
print("modules > 500 lines:", len(big)); [print("   ", *r) for r in sorted(big, reverse=True)]
print("public functions/classes without docstring:", len(nodoc), "of", pub)
print("README lines:", len((root / "README.md").read_text().splitlines()))
print('docstring/comment lines with "measured" in rapins_grav:', len(grep(r"measured")))
