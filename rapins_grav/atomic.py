"""Atomic file writes: every output of rapins-grav goes through `atomic_write` (or `atomic_write_all`).

The content is written under a temporary name in the destination folder and renamed into place, so an interrupted
or failed write never leaves a half-written file under the final name (and the temporary file is removed). An
OS error (no permission, read-only, disk full, a file where a folder should be) is one InputError naming the file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from rapins_grav.errors import InputError


def _stage(path: Path, write) -> str:
    """Write the content of `path` under a temporary name beside it; returns that name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are ordinary files
    except BaseException:
        _remove(tmp)
        raise
    return tmp


def _remove(tmp: str) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass


def _failed(path: Path, exc: OSError) -> InputError:
    from rapins_grav.files import os_reason

    return InputError(f"cannot be written ({os_reason(exc)})", file=str(path))


def atomic_write(path, write) -> Path:
    """Call write(tmp_path) then rename tmp_path -> path (same folder, so the rename is atomic). Returns path."""
    return atomic_write_all([(path, write)])[0]


def atomic_write_all(items) -> list[Path]:
    """Several files, all or none: every (path, write) is written to its temporary file first and the files are
    renamed into place only when all were written (a failure removes every temporary file)."""
    items = [(Path(p), w) for p, w in items]
    staged: list[str] = []
    path = items[0][0] if items else None
    try:
        for path, write in items:
            staged.append(_stage(path, write))
        for (path, _), tmp in zip(items, staged):
            os.replace(tmp, path)
    except OSError as exc:
        for tmp in staged:
            _remove(tmp)
        raise _failed(path, exc) from None
    except BaseException:
        for tmp in staged:
            _remove(tmp)
        raise
    return [p for p, _ in items]


# ---- folders: stale temporaries and the completion marker
#
# A process killed in the middle of `atomic_write` (SIGKILL, power loss) cannot remove its temporary file; the next
# writer into the same folder does (`begin_folder`). A folder of outputs is complete when its marker exists: the
# marker is written LAST (`mark_complete`), after every other file, and removed first when the folder is rewritten,
# so a folder interrupted at any point (even between summary.json and the figures) has no marker.

MARKER = "complete.json"
PART_GLOB = ".*.part"  # atomic_write's temporary names: .<name>.<random>.part


def remove_stale_parts(folder) -> list[Path]:
    """Remove the temporary files that an interrupted `atomic_write` left in `folder` (not recursive); returns
    them. Only for a folder this process is about to write: another process writing into it at the same time would
    lose its temporary file."""
    removed = []
    folder = Path(folder)
    if folder.is_dir():
        for p in folder.glob(PART_GLOB):
            try:
                if p.is_file():
                    p.unlink()
                    removed.append(p)
            except FileNotFoundError:
                pass
    return removed


def begin_folder(folder) -> list[Path]:
    """Before (re)writing the outputs of `folder`: remove stale temporaries and the completion marker (the
    folder is incomplete until `mark_complete`). Returns the temporaries removed."""
    removed = remove_stale_parts(folder)
    try:
        (Path(folder) / MARKER).unlink()
    except FileNotFoundError:
        pass
    return removed


def mark_complete(folder, files=(), **info) -> Path:
    """Write the completion marker of `folder` (call it after every other output): the UTC time, the files
    written (names relative to the folder) and `info`."""
    import json
    import time

    folder = Path(folder)
    names = [os.path.relpath(f, folder) for f in files]
    doc = {"complete": True, "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "files": names,
           **info}

    def w(tmp):
        with open(tmp, "w") as fh:
            json.dump(doc, fh, indent=2)
            fh.write("\n")
    return atomic_write(folder / MARKER, w)


def is_complete(folder) -> bool:
    """True if `folder` holds a finished set of outputs (its completion marker)."""
    return (Path(folder) / MARKER).is_file()
