"""The repository is self-contained: no tracked file cites a document or a path outside it.

Everything the code, the scenarios and the README rely on is written down in docs/ (see docs/README.md). The
patterns are assembled from pieces so that this file does not match itself."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# an external design document, the parent folder's shared tree, the seed text's file name, an absolute work path
PATTERNS = [re.compile(p) for p in (r"DESIGN" + r"\.md", r"\.\./" + r"shared", r"seed/" + r"000_",
                                    r"/" + r"work/(main|wt_|shared)")]
SKIP_SUFFIXES = {".png", ".nc", ".npz", ".pdf", ".jpg"}


def tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        files = [ROOT / f for f in out.splitlines()]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (an sdist): every file but outputs
        files = [p for p in ROOT.rglob("*") if p.is_file()
                 and not any(part in (".venv", "out", ".git", "__pycache__", ".pytest_cache") for part in p.parts)]
    return [f for f in files if f.suffix not in SKIP_SUFFIXES and f.is_file()]


def offending_lines(files) -> list[str]:
    bad = []
    for f in files:
        try:
            text = f.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        for n, line in enumerate(text.splitlines(), start=1):
            if any(p.search(line) for p in PATTERNS):
                bad.append(f"{f.relative_to(ROOT) if f.is_relative_to(ROOT) else f}:{n}: {line.strip()[:100]}")
    return bad


def test_no_tracked_file_names_a_path_outside_the_repository():
    files = tracked_files()
    assert len(files) > 50, "the file listing failed"
    bad = offending_lines(files)
    assert not bad, "references outside the repository:\n" + "\n".join(bad)


def test_the_check_finds_a_planted_reference(tmp_path):
    f = tmp_path / "note.md"
    f.write_text("the numbers come from " + "DESIGN" + ".md\n")
    g = tmp_path / "cfg.toml"
    g.write_text("x = 1  # see ../" + "shared/seed\n")
    assert len(offending_lines([f, g])) == 2


LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)|<img src=\"([^\"]+)\"")


def test_relative_links_of_the_readme_and_docs_resolve():
    """Every relative link or image of README.md and docs/*.md points to a file or folder of the repository, and
    docs/README.md links every page of docs/."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    for page in pages:
        for m in LINK.finditer(page.read_text(encoding="utf-8")):
            target = m.group(1) or m.group(2)
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, "broken links: " + "; ".join(broken)
    index = (ROOT / "docs" / "README.md").read_text(encoding="utf-8")
    unlisted = [p.name for p in (ROOT / "docs").glob("*.md") if p.name != "README.md" and f"]({p.name})" not in index]
    assert not unlisted, f"docs pages not linked from docs/README.md: {unlisted}"
