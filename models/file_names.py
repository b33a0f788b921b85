"""Names that become file names: an engine's ``name`` (the engine-variant file and the
engine file bundled into the FMUs), and the orchestrator's scenario and sweep names (the
default results folder). Untrusted input: a name may not hold a path separator, ``..``, a
control character, a quote or a backslash, nor start with a dot, and is at most
:data:`MAX_NAME_LENGTH` characters."""

from __future__ import annotations

import re
from pathlib import Path

#: Longest accepted name [characters]: leaves room for the suffixes the package adds
#: (``-1200rpm-stiff100.toml``) within the 255 bytes of a file name.
MAX_NAME_LENGTH = 100

_SAFE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")

ALLOWED = (
    f"1 to {MAX_NAME_LENGTH} characters of letters, digits, '_', '-', '+', '.', "
    "not starting with '.', without '..'"
)


def name_problem(value) -> str | None:
    """Why `value` cannot be a file name (None: it can). The text says what is allowed."""
    if not isinstance(value, str):
        return f"must be a string of {ALLOWED}, got {value!r}"
    if len(value) > MAX_NAME_LENGTH:
        return f"must be {ALLOWED}; got {len(value)} characters"
    if not _SAFE.fullmatch(value) or ".." in value:
        return f"must be {ALLOWED}, got {value!r}"
    return None


def is_file(path) -> bool:
    """Path.is_file() that answers False for a path the system refuses to look up (too
    long, a NUL byte) instead of raising."""
    try:
        return Path(path).is_file()
    except (OSError, ValueError):
        return False


def exists(path) -> bool:
    """Path.exists() that answers False for a path the system refuses to look up."""
    try:
        return Path(path).exists()
    except (OSError, ValueError):
        return False
