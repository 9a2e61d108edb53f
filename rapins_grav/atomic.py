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
