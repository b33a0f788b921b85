"""One running FMU instance: its FMI 2.0 calls, its state, its log messages.

:class:`Slave` makes the FMI calls of one instance (the stepping path through bare ctypes
functions, see `Slave.bare`) and follows the FMI 2.0 co-simulation state machine, so that
after a failure only the calls FMI 2.0 allows are made:

- fmi2Terminate only for an instance that is initialised (after fmi2ExitInitializationMode)
  and has returned neither fmi2Error nor fmi2Fatal;
- after fmi2Error, or a failure while in initialisation mode: only fmi2FreeInstance;
- after fmi2Fatal: no call at all (every instance of the FMU may be corrupt).

fmi2Discard from fmi2DoStep with ``fmi2GetBooleanStatus(fmi2Terminated)`` true is the FMU
asking to end the simulation: :class:`TerminationRequest`, a clean early end (as fmpy's
`simulate_fmu` ends), not an error.

FMU log messages go to the logger ``orchestrator.cosim.fmu`` (fmi2OK messages at DEBUG,
Warning at WARNING, worse at ERROR); the last three of each instance also go into the
message of an :class:`FMUCallError`. `show_fmu_log` prints them on stderr.
"""

from __future__ import annotations

import atexit
import ctypes
import logging
import os
import shutil
import sys
from collections import deque
from ctypes import byref, c_char_p, c_double, c_int, c_uint

from fmpy import calloc, extract, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2LastSuccessfulTime,
    fmi2Terminated,
)
from fmpy.logging import addLoggerProxy  # formats the variadic message in C

from orchestrator.cosim.errors import CosimError

log = logging.getLogger(__name__)
#: The FMUs' own log messages (fmi2CallbackLogger).
fmu_log = logging.getLogger("orchestrator.cosim.fmu")

#: FMI type -> (ctypes value type, FMI get function, FMI set function); an Enumeration is
#: exchanged as an Integer (FMI 2.0).
CALLS = {
    "Real": (c_double, "fmi2GetReal", "fmi2SetReal"),
    "Integer": (c_int, "fmi2GetInteger", "fmi2SetInteger"),
    "Enumeration": (c_int, "fmi2GetInteger", "fmi2SetInteger"),
    "Boolean": (c_int, "fmi2GetBoolean", "fmi2SetBoolean"),
    "String": (c_char_p, "fmi2GetString", "fmi2SetString"),
}

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

#: Last log messages of each FMU instance, for error messages.
_messages: dict[str, deque] = {}

#: FMU file (path, size, mtime) -> its extraction folder, kept for the process: Python FMUs
#: share imported modules (e.g. a bundled package) in one interpreter, so a folder must
#: outlive the instance that first imported from it.
_extracted: dict[tuple, str] = {}


def _extract_once(path) -> str:
    stat = os.stat(path)
    key = (os.path.realpath(path), stat.st_size, stat.st_mtime_ns)
    if key not in _extracted:
        _extracted[key] = extract(str(path))
        atexit.register(shutil.rmtree, _extracted[key], True)
    return _extracted[key]


def _fmu_logger(env, instance_name, status, category, message):
    name = (instance_name or b"?").decode("utf-8", "replace")
    text = (message or b"").decode("utf-8", "replace").strip()
    _messages.setdefault(name, deque(maxlen=3)).append(text)
    level = logging.DEBUG if status == 0 else logging.WARNING if status == 1 else logging.ERROR
    status_name = STATUS_NAMES[status] if 0 <= status < 6 else status
    fmu_log.log(level, "%s [%s] %s: %s", name, status_name, (category or b"").decode(), text)


def show_fmu_log(level: int = logging.DEBUG, stream=None) -> logging.Handler:
    """Print the FMUs' log messages from ``level`` on (default all) to ``stream`` (default
    stderr); returns the handler (``logging.getLogger("orchestrator.cosim.fmu")
    .removeHandler(handler)`` undoes it)."""
    handler = logging.StreamHandler(stream)
    handler.setFormatter(logging.Formatter("FMU %(message)s"))
    fmu_log.addHandler(handler)
    fmu_log.setLevel(min(level, fmu_log.getEffectiveLevel()))
    return handler


_CALLBACKS = fmi2CallbackFunctions()
_CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
_CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
_LOGGER = fmi2CallbackLoggerTYPE(_fmu_logger)


def _install_logger() -> None:
    """Route FMU log messages to `_fmu_logger` through fmpy's C proxy (it formats the
    variadic message). The proxy holds one process-wide logger pointer that any other
    fmpy user may replace (and then free), so this is called before every instantiate."""
    _CALLBACKS.logger = _LOGGER
    addLoggerProxy(byref(_CALLBACKS))


#: The one hook for in-process Python FMUs (see `set_python_fmu_hook`); None: none.
_python_fmu_hook = None


def set_python_fmu_hook(hook) -> None:
    """Install ``hook(resources_folder, model_identifier) -> bool``, called once per FMU
    loaded: True marks an FMU that runs Python inside this interpreter (e.g. pythonfmu's),
    which the master then calls holding the GIL and whose sys.path growth at
    instantiate it undoes; the hook may also prepare the process for it (an exit guard).
    The master itself knows no FMU tool; ``orchestrator.pythonfmu_host`` installs the hook
    for pythonfmu FMUs. ``None`` removes it."""
    global _python_fmu_hook
    _python_fmu_hook = hook


def _keep_host_path_first(path_before: list[str]) -> None:
    """Undo the sys.path growth of a Python FMU's instantiate.

    A pythonfmu FMU, for one, inserts its resources/ folder (copies of the packages it bundles,
    pythonfmu without its binaries) at the front of sys.path on every instantiate. Keep the
    host's entries first and each added folder once, at the end, so that a long-lived
    process (a sweep worker) neither grows sys.path per run nor imports those copies later.
    """
    added = [p for p in dict.fromkeys(sys.path) if p not in set(path_before)]
    sys.path[:] = path_before + added


class FMUCallError(CosimError):
    """An FMI call returned Discard, Error or Fatal, or an FMU could not be instantiated.

    Attributes
    ----------
    component, call, time, status
        The FMU instance, the FMI function, the simulated time [s] and the status name.
    result : numpy structured array or None
        The results recorded up to the failure (set by the execution).
    """

    def __init__(self, component: str, call: str, time: float, status: str, detail: str = ""):
        self.component, self.call, self.time, self.status = component, call, time, status
        self.result = None
        messages = " | ".join(_messages.get(component, ()))
        text = f"{component}: {call} returned {status} at simulated time t = {time:.9g} s"
        text += f" ({detail})" if detail else ""
        if status == "Fatal":
            text += "; not terminated or freed (FMI 2.0: no call to an FMU after fmi2Fatal)"
        elif status == "Error":
            text += "; freed without fmi2Terminate (FMI 2.0: after fmi2Error only free)"
        text += f"; FMU log: {messages}" if messages else ""
        super().__init__(text)


class TerminationRequest(Exception):
    """An FMU's fmi2DoStep returned fmi2Discard and it asks to end the simulation
    (fmi2Terminated); ``component`` and ``time``, its last successful time [s]."""

    def __init__(self, component: str, time: float):
        super().__init__(f"{component} requested to end the simulation at t = {time:.9g} s")
        self.component, self.time = component, time


class Slave:
    """One running FMU instance with raw access to its FMI functions.

    ``state`` follows FMI 2.0: "loaded", "instantiated", "initializing" (in
    initialisation mode), "stepping", "error" (returned fmi2Error, or failed while
    initialising), "fatal", "freed".
    """

    def __init__(self, name: str, info):
        self.name, self.info = name, info
        self.time = 0.0
        self.state = "loaded"
        self.component = None
        folder = _extract_once(info.path)
        self.fmu = FMU2Slave(
            guid=info.guid,
            unzipDirectory=folder,
            modelIdentifier=info.model_identifier,
            instanceName=name,
        )
        # A Python FMU (pythonfmu) takes the GIL back at once in every call: calling it
        # without releasing the GIL saves two hand-overs per call, and in a process with other
        # Python threads (a dask worker) the wait for the GIL after each of them.
        resources = os.path.join(folder, "resources")
        self._python_fmu = bool(
            _python_fmu_hook is not None and _python_fmu_hook(resources, info.model_identifier)
        )
        self._dll = (
            ctypes.PyDLL(self.fmu.dll._name, handle=self.fmu.dll._handle)
            if self._python_fmu
            else self.fmu.dll
        )
        self._do_step = self.bare("fmi2DoStep")
        self.component_arg = None  # the component as a c_void_p, for `bare` functions

    def raw(self, function: str):
        """The ctypes function ``function`` (argument types as fmpy sets them, status returned);
        for a Python FMU one that keeps the GIL during the call."""
        function_ = getattr(self.fmu.dll, function)
        if self._dll is self.fmu.dll:
            return function_
        own = getattr(self._dll, function)
        own.argtypes, own.restype = function_.argtypes, function_.restype
        return own

    def bare(self, function: str):
        """The ctypes function ``function`` without argument conversion (status returned;
        for a Python FMU one that keeps the GIL, as `raw`): the caller passes ctypes objects
        of the exact C types, which saves ~0.4 us per call on the stepping path
        (benchmarks/bench_fmu_overhead.py)."""
        function_ = self._dll[function]  # a new function object; the cached one keeps argtypes
        function_.restype = ctypes.c_int
        return function_

    def check(self, status: int, call: str, detail: str = "") -> None:
        """Log a Warning; raise :class:`FMUCallError` for anything worse."""
        name = STATUS_NAMES[status] if 0 <= status < 6 else f"illegal status {status}"
        if status == 1:
            log.warning("%s: %s returned Warning at t = %.9g s", self.name, call, self.time)
            return
        if status == 4 or status not in (2, 3):  # an illegal status: treat it as Fatal
            self.state = "fatal"
        elif status == 3 or self.state in ("instantiated", "initializing"):
            self.state = "error"
        raise FMUCallError(self.name, call, self.time, name, detail)

    @property
    def fatal(self) -> bool:
        """True if the instance returned fmi2Fatal: no further call may be made to it."""
        return self.state == "fatal"

    def instantiate(self, start_time: float, stop_time: float) -> None:
        """fmi2Instantiate and fmi2SetupExperiment."""
        self.time = start_time
        _messages.pop(self.name, None)
        try:
            _install_logger()
            # loggingOn: pythonfmu logs an exception's text (then returns Fatal) only with
            # it; our FMUs log nothing per step (benchmarks/bench_fmu_logging.py)
            path_before = list(sys.path)
            self.fmu.instantiate(callbacks=_CALLBACKS, loggingOn=True)
            if self._python_fmu:
                _keep_host_path_first(path_before)
        except Exception as exc:  # fmpy raises a bare Exception when it gets NULL
            raise FMUCallError(self.name, "fmi2Instantiate", start_time, "NULL", str(exc)) from None
        self.component = self.fmu.component
        self.component_arg = ctypes.c_void_p(self.component)
        self.state = "instantiated"
        status = self.raw("fmi2SetupExperiment")(self.component, 0, 0.0, start_time, 1, stop_time)
        if status:
            self.check(status, "fmi2SetupExperiment")

    def set_value(self, var, value) -> None:
        """Set one variable of any type to ``value`` (checked: `orchestrator.cosim.values`)."""
        ctype, _, set_name = CALLS[var.type]
        value = value.encode() if var.type == "String" else value
        vr = (c_uint * 1)(var.value_reference)
        status = self.raw(set_name)(self.component, vr, 1, (ctype * 1)(value))
        if status:
            self.check(status, f"{set_name}({var.name!r})")

    def get_value(self, var):
        """The value of one variable: float, int (Integer, Enumeration), bool or str."""
        ctype, get_name, _ = CALLS[var.type]
        out = (ctype * 1)()
        status = self.raw(get_name)(self.component, (c_uint * 1)(var.value_reference), 1, out)
        if status:
            self.check(status, f"{get_name}({var.name!r})")
        if var.type == "String":
            return (out[0] or b"").decode("utf-8", "replace")
        return bool(out[0]) if var.type == "Boolean" else out[0]

    def enter_initialization_mode(self) -> None:
        """fmi2EnterInitializationMode."""
        status = self.raw("fmi2EnterInitializationMode")(self.component)
        self.state = "initializing"
        if status:
            self.check(status, "fmi2EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        """fmi2ExitInitializationMode."""
        status = self.raw("fmi2ExitInitializationMode")(self.component)
        if status:
            self.check(status, "fmi2ExitInitializationMode")
        self.state = "stepping"

    def do_step(self, t: float, h: float) -> None:
        """fmi2DoStep from ``t`` over ``h`` [s]. On Discard: :class:`TerminationRequest` if
        the FMU asks to end (fmi2Terminated), else FMUCallError naming the last
        successful time."""
        self.time = t
        status = self._do_step(self.component_arg, c_double(t), c_double(h), 1)
        if status:
            detail = ""
            if status == 2:
                last = c_double(float("nan"))
                if (
                    self.raw("fmi2GetRealStatus")(
                        self.component, fmi2LastSuccessfulTime, byref(last)
                    )
                    == 0
                ):
                    detail = f"last successful time {last.value:.9g} s"
                ended = c_int(0)
                if (
                    self.raw("fmi2GetBooleanStatus")(self.component, fmi2Terminated, byref(ended))
                    == 0
                    and ended.value
                ):
                    raise TerminationRequest(self.name, last.value if detail else t)
            self.check(status, f"fmi2DoStep(h = {h:.9g} s)", detail)

    def release(self, failed: bool = False) -> None:
        """fmi2Terminate (if FMI 2.0 allows it) and fmi2FreeInstance; never raises.

        ``failed``: the run is being abandoned; an instance still in initialisation mode
        then gets only fmi2FreeInstance (fmi2Terminate is not allowed there). An instance
        that returned fmi2Error gets only fmi2FreeInstance, one that returned fmi2Fatal
        nothing: it is only forgotten.
        """
        if self.component is not None and self.fatal:
            log.error(
                "%s: returned fmi2Fatal; not terminated or freed (FMI 2.0: no further call to it)",
                self.name,
            )
            self.component = None
        if self.component is not None:
            if self.state == "error" or (failed and self.state == "initializing"):
                log.info("%s: not terminated (FMI 2.0: after an error only free)", self.name)
            elif self.state == "stepping":
                try:
                    status = self.raw("fmi2Terminate")(self.component)
                    if status > 1:
                        log.error("%s: fmi2Terminate returned %s", self.name, STATUS_NAMES[status])
                except Exception as exc:  # keep freeing the others
                    log.error("%s: fmi2Terminate failed: %s", self.name, exc)
            try:
                self.fmu.freeInstance()
            except Exception as exc:
                log.error("%s: fmi2FreeInstance failed: %s", self.name, exc)
            self.component = self.component_arg = None
            self.state = "freed"
