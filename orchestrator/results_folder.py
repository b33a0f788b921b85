"""A run's results folder, replaced in one step.

The new results are written into a hidden sibling folder (``.<name>.new-XXXX`` beside
``--out``) and moved into place when complete: on Linux by exchanging the two folders in
one ``renameat2(RENAME_EXCHANGE)``, elsewhere by two renames (a reader then finds, for an
instant, no folder, never a mix); the previous folder is then deleted. A run that does not
complete discards its sibling folder and leaves the previous results as they were (with its
failure.json beside them, `orchestrator.partial_results`).

`--out` is checked before anything runs: it must be a folder (or not exist yet) holding
nothing but a run's files, its parent must be writable, and so must the folder itself.
"""

from __future__ import annotations

import ctypes
import errno
import os
import shutil
import tempfile
from pathlib import Path

from orchestrator.errors import InputError
from orchestrator.partial_results import FAILURE, PARTIAL
from orchestrator.results import FIGURES, SENSITIVITY, SUMMARY, SYSTEM, TIMESERIES

#: Files a run writes into its results folder (orchestrator.results, figures,
#: partial_results); hidden temporary files of an interrupted write are a run's too.
RUN_FILES = frozenset({SUMMARY, TIMESERIES, SYSTEM, SENSITIVITY, *FIGURES, FAILURE, PARTIAL})

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _is_run_file(path: Path) -> bool:
    name = path.name
    return name in RUN_FILES or (name.startswith(".") and name.endswith(".tmp"))


class ResultsFolder:
    """The results folder `out` of one run and the sibling folder its files go into first.

    Raises InputError (exit 2) if `out` cannot take a run's results: not a folder, holds
    other files, or a folder that cannot be written.
    """

    def __init__(self, out: str | Path):
        out = Path(out)
        if out.is_symlink() or out.exists():
            out = out.resolve()
        else:
            out = out.absolute()
        if not out.name:
            raise InputError(f"--out: {out} cannot be a results folder (the file system root)")
        if out.exists() and not out.is_dir():
            raise InputError(f"--out: {out} is not a folder")
        if out.is_dir():
            other = sorted(p.name for p in out.iterdir() if not _is_run_file(p))
            if other:
                shown = ", ".join(other[:5]) + (", ..." if len(other) > 5 else "")
                raise InputError(
                    f"--out: {out} holds files that are not a run's results ({shown}); "
                    "a run replaces its results folder as a whole: give a new folder or "
                    "one that holds a run's results"
                )
            if not os.access(out, os.W_OK | os.X_OK):
                raise InputError(f"--out: {out} is not writable")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            self.staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
        except OSError as exc:
            raise InputError(f"--out: cannot write results beside {out}: {exc}") from None
        self.out = out

    def commit(self) -> Path:
        """Put the sibling folder in place of `out` (one step) and delete the old one."""
        if not self.out.exists():
            os.rename(self.staging, self.out)
            return self.out
        if _exchange(self.staging, self.out):
            old = self.staging
        else:
            old = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.old-", dir=self.out.parent))
            os.rename(self.out, old / "results")
            os.rename(self.staging, self.out)
        shutil.rmtree(old, ignore_errors=True)
        return self.out

    def discard(self) -> None:
        """Delete the sibling folder (the run did not complete)."""
        shutil.rmtree(self.staging, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Exchange two folders atomically (Linux renameat2); False where it is not available."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    renameat2.argtypes = [
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_uint,
    ]
    renameat2.restype = ctypes.c_int
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))
