"""SIGINT and SIGTERM while the `powerbalance` command imports: noted in :data:`NOTED`
(raised by the command once it can write failure.json) instead of a KeyboardInterrupt
traceback or a silent death. The first module the command line imports, so it imports
nothing but `signal` and `sys` (Python's own start-up, before it, is the only window left:
~40 ms in which a signal ends the process as it would any program)."""

import os
import signal
import sys

#: The first signal received while the command started up (signal number).
NOTED: list[int] = []


def _note(signum, frame) -> None:
    if not NOTED:
        NOTED.append(signum)


def note_from_now_on() -> None:
    """Note SIGINT and SIGTERM until another handler is installed; only in the
    `powerbalance` command itself (not in a process that merely imports the CLI)."""
    if os.path.basename(sys.argv[0]) in ("powerbalance", "cli.py"):
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, _note)
