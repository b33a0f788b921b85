"""SIGINT and SIGTERM as exceptions, raised where a run can unwind cleanly.

Inside :func:`signals_as_exceptions` (the command line runs in it) both signals raise
:class:`Terminated`, a KeyboardInterrupt that carries the signal number, so that
:func:`exit_status` gives 130 (SIGINT) or 143 (SIGTERM). While FMU code may run
(:func:`deferred`, used by `orchestrator.cosim.execution.Execution` around its FMI calls) the
handler only notes the signal: raised inside a Python FMU's ``do_step`` it would turn into
an fmi2Fatal of that FMU. The master calls :func:`raise_pending` between communication
steps; the exception then unwinds through the execution, which terminates and frees every
FMU and closes the recorder with the rows so far. A second signal while the first is still
pending (an FMU that does not return from its step) is raised at once, wherever Python
code runs: inside a Python FMU it becomes that FMU's fmi2Fatal, which unwinds the same way;
the command line still exits with the signal's status (`interrupted_by`).
"""

from __future__ import annotations

import contextlib
import signal
import threading

#: Signals received inside `deferred` and not yet raised (the master polls it every step).
PENDING: list[int] = []
_depth = 0


class Terminated(KeyboardInterrupt):
    """The process received SIGINT or SIGTERM; ``signum`` is the signal number."""

    def __init__(self, signum: int):
        super().__init__(f"received {signal.Signals(signum).name}")
        self.signum = int(signum)


def exit_status(exc: BaseException) -> int:
    """Exit status for an interruption: 128 + signal number (130 SIGINT, 143 SIGTERM)."""
    return 128 + int(getattr(exc, "signum", signal.SIGINT))


def raise_pending() -> None:
    """Raise :class:`Terminated` for the first signal noted by `deferred`, if any."""
    if PENDING:
        signum = PENDING[0]
        PENDING.clear()
        raise Terminated(signum)


def _handler(signum, frame):
    if _depth and not PENDING:
        PENDING.append(signum)
    else:
        raise Terminated(signum)


def interrupted_by() -> int | None:
    """The signal noted but not raised yet (a run stopped by an FMU error after it), or None."""
    return PENDING[0] if PENDING else None


@contextlib.contextmanager
def deferred():
    """Within the block a signal is only noted (`PENDING`); it is raised when the outermost
    block ends normally, or earlier by `raise_pending`."""
    global _depth
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
    if not _depth:
        raise_pending()


@contextlib.contextmanager
def signals_as_exceptions(signums=(signal.SIGINT, signal.SIGTERM)):
    """Within the block, ``signums`` raise :class:`Terminated` (deferred inside `deferred`).

    Outside the main thread (where Python cannot install handlers) it does nothing.
    The previous handlers are restored on exit; a signal still noted in `PENDING` stays
    there for `interrupted_by` until the next block starts.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    PENDING.clear()
    previous = {s: signal.signal(s, _handler) for s in signums}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
