"""SIGINT and SIGTERM while the `powerbalance` command imports: noted in :data:`NOTED`
(raised by the command once it can write failure.json) instead of a KeyboardInterrupt
traceback or a silent death. The first module the command line imports, so it imports
nothing but `_signal` (not `signal`, which builds its enums first) and what Python's
start-up has loaded (its own start-up, before, is the only window left: some 50 ms in
which a signal ends the process as it would any program)."""

import _signal
import os
import sys

#: The first signal received while the command started up (signal number).
NOTED: list[int] = []


def _note(signum, frame) -> None:
    if not NOTED:
        NOTED.append(signum)


def _is_the_command() -> bool:
    return os.path.basename(sys.argv[0]) in ("powerbalance", "cli.py")


def ignore_from_now_on() -> None:
    """Ignore SIGINT and SIGTERM while the `powerbalance` command tears down, its last
    file written (Python's finalisation, ~1 s, restores the default action part way,
    which would end a finished command by the signal)."""
    if _is_the_command():
        for s in (_signal.SIGINT, _signal.SIGTERM):
            _signal.signal(s, _signal.SIG_IGN)


def note_from_now_on() -> None:
    """Note SIGINT and SIGTERM until another handler is installed; only in the
    `powerbalance` command itself (not in a process that merely imports the CLI)."""
    if _is_the_command():
        for s in (_signal.SIGINT, _signal.SIGTERM):
            _signal.signal(s, _note)
