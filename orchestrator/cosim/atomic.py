"""Atomic file writing: a file is written under a temporary name and then renamed, so that
an interrupted or failing write never leaves a half-written file (an earlier version of the
file stays intact) nor a temporary file behind."""

from __future__ import annotations

import os
from pathlib import Path


def atomic_write(path: str | Path, write) -> Path:
    """Call ``write(tmp)`` on a temporary name next to `path`, then rename it to `path`.

    The temporary file (``.<name>.<pid>.tmp``, hidden and unique per process) is removed if
    `write` or the rename fails. Returns `path`.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
