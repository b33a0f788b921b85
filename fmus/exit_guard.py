"""A clean process exit for hosts of these FMUs: pythonfmu 0.7.0's exit-time use-after-free.

pythonfmu 0.7.0 keeps its interpreter state in a static ``std::shared_ptr`` of the FMU
binary and resets it again in a library destructor (``finalizePythonInterpreter``, run by
``_dl_fini``). At process exit the C++ static destructors (``__run_exit_handlers``) run
first and free the shared object; the library destructor then releases it a second time,
writing into freed heap memory (valgrind: "Invalid read ... finalizePythonInterpreter ...
inside a block of size 128 free'd"). Mostly harmless, now and then glibc aborts the
finished process ("corrupted double-linked list", exit status -6) after all its work is done.

The remedy: from a Python `atexit` handler, which runs before any of that, call
``finalizePythonInterpreter`` once per loaded FMU binary; the static pointer is then empty
and both later resets do nothing. Only in a Python host (an interpreter started with a
command line): when pythonfmu started the interpreter itself (a non-Python host), it ends
it from inside that very function, where a second call would deadlock.

Our own FMUs need none of this: their loader (fmus/fmi2_shim.c) makes the same call from
a C ``atexit`` handler in every host, Python or not. This guard is for the other pythonfmu
FMUs a Python host loads (orchestrator.pythonfmu_host applies it to each); for one of ours
it finds no ``finalizePythonInterpreter`` in the binary and does nothing.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import sys
from pathlib import Path

_guarded: set[str] = set()


def is_pythonfmu_resources(folder: str | os.PathLike) -> bool:
    """Whether `folder` is the resources/ folder of a pythonfmu FMU (it holds slavemodule.txt)."""
    return os.path.isfile(os.path.join(folder, "slavemodule.txt"))


def guard_exit(resources: str | os.PathLike, model_identifier: str) -> None:
    """Register the exit call for the binary of the FMU whose resources folder is `resources`."""
    if not sys.platform.startswith("linux") or not getattr(sys, "orig_argv", None):
        return
    binary = str(
        Path(resources).resolve().parent / "binaries" / "linux64" / f"{model_identifier}.so"
    )
    if binary in _guarded:
        return
    _guarded.add(binary)
    atexit.register(_finalize, binary)


def _finalize(binary: str) -> None:
    """Reset pythonfmu's interpreter state of `binary` if that library is still loaded."""
    try:
        library = ctypes.CDLL(binary, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
    except OSError:  # not loaded (unloaded or never): nothing to reset
        return
    finalize = getattr(library, "finalizePythonInterpreter", None)
    if finalize is not None:
        finalize.restype = None
        finalize()
