"""Atomic file writes: every output of rapins-grav goes through `atomic_write`.

The content is written under a temporary name in the destination folder and renamed into place, so an interrupted
or failed write never leaves a half-written file under the final name (and the temporary file is removed).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def atomic_write(path, write) -> Path:
    """Call write(tmp_path) then rename tmp_path -> path (same folder, so the rename is atomic). Returns path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
