"""SIGINT and SIGTERM while a run starts up or finishes: only noted, so that the run can
write failure.json (start-up: once its results folder is known) or finish replacing its
results folder, and then stop with exit status 130 / 143.

The noted signal goes into `orchestrator.cosim.signals.PENDING`, which
`orchestrator.cosim.signals.raise_pending` raises as a Terminated (the master calls it
between steps; a run calls it when its start-up is over and after its results are in place).
Before, while the command line imports, `orchestrator.startup_signals` notes them.
"""

from __future__ import annotations

import contextlib
import signal
import threading

from orchestrator.cosim.signals import PENDING

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _note(signum, frame) -> None:
    if not PENDING:
        PENDING.append(signum)


@contextlib.contextmanager
def signals_noted():
    """Within the block SIGINT and SIGTERM are only noted (the first in PENDING; a second
    is dropped); the previous handlers come back at its end. Outside the main thread it
    does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _note) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
