"""The co-simulation execution: FMU lifecycle, simulated time and recording.

Lifecycle (FMI 2.0 co-simulation, kept exactly; calling out of order is an error)::

    ex = Execution(system, algorithm=None, recorder=Recorder(...))  # None: system.algorithm
    ex.initialize()   # instantiate, setupExperiment, parameters and start values,
                      # enterInitializationMode, input propagation, exitInitializationMode
    ex.run_until(t)   # doStep(t_k, h) with t_k = k h from integer nanoseconds
    ex.terminate()    # fmi2Terminate and fmi2FreeInstance for every FMU

`simulate` does all three. On every error path each FMU that was instantiated is
terminated (if initialised) and freed, the recorder is closed with the rows so far, and
the error names the FMU, the FMI call and the simulated time. An FMU that returned
fmi2Fatal gets no further call (FMI 2.0: not even fmi2Terminate or fmi2FreeInstance); the
error message and the log say so.

FMUs are instantiated with logging on, so that their messages (a Python FMU's exception
text) reach the log and the error message. FMI status: Warning is logged and the run goes
on; Discard, Error and Fatal stop it with :class:`FMUCallError`, whose ``result`` holds
the results recorded up to that point. So does a connected or recorded Real output that is
NaN or infinite after a step (status "NaN", call fmi2GetReal, the output named), before
that row is recorded. SIGINT/SIGTERM under `orchestrator.cosim.signals.signals_as_exceptions`
are deferred while FMU code runs and raised between communication steps, then unwind the
same way.
"""

from __future__ import annotations

import atexit
import ctypes
import logging
import math
import os
import shutil
import sys
from collections import deque
from ctypes import byref, c_char_p, c_double, c_uint

import numpy as np
from fmpy import calloc, extract, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2LastSuccessfulTime,
)
from fmpy.logging import addLoggerProxy  # formats the variadic message in C

from orchestrator.cosim.algorithm import (
    ALGORITHMS,
    FMI_TYPES,
    Wiring,
    dependency_order,
    initialize,
)
from orchestrator.cosim.errors import CosimError, InputError
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.signals import PENDING, deferred, raise_pending

log = logging.getLogger(__name__)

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
    log.log(level, "%s [%s]: %s", name, STATUS_NAMES[status] if 0 <= status < 6 else status, text)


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
        text += f"; FMU log: {messages}" if messages else ""
        super().__init__(text)


class Slave:
    """One running FMU instance with raw access to its FMI functions."""

    def __init__(self, name: str, info):
        self.name, self.info = name, info
        self.time = 0.0
        self.initialized = False
        self.fatal = False  # returned fmi2Fatal: no further call may be made to it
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
        self.fatal = self.fatal or status == 4
        raise FMUCallError(self.name, call, self.time, name, detail)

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
        status = self.raw("fmi2SetupExperiment")(self.component, 0, 0.0, start_time, 1, stop_time)
        if status:
            self.check(status, "fmi2SetupExperiment")

    def set_value(self, var, value) -> None:
        """Set one variable (parameter or start value) of any type."""
        vr = (c_uint * 1)(var.value_reference)
        if var.type == "String":
            status = self.raw("fmi2SetString")(
                self.component, vr, 1, (c_char_p * 1)(value.encode())
            )
        else:
            ctype = FMI_TYPES[var.type][0]
            status = self.raw(FMI_TYPES[var.type][3])(self.component, vr, 1, (ctype * 1)(value))
        if status:
            self.check(status, f"fmi2Set{var.type}({var.name!r})")

    def enter_initialization_mode(self) -> None:
        """fmi2EnterInitializationMode."""
        status = self.raw("fmi2EnterInitializationMode")(self.component)
        self.initialized = True
        if status:
            self.check(status, "fmi2EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        """fmi2ExitInitializationMode."""
        status = self.raw("fmi2ExitInitializationMode")(self.component)
        if status:
            self.check(status, "fmi2ExitInitializationMode")

    def do_step(self, t: float, h: float) -> None:
        """fmi2DoStep from ``t`` over ``h`` [s]; on Discard names the last successful time."""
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
            self.check(status, f"fmi2DoStep(h = {h:.9g} s)", detail)

    def release(self) -> None:
        """fmi2Terminate (if initialised) and fmi2FreeInstance; never raises. Neither for
        an instance that returned fmi2Fatal (FMI 2.0): it is only forgotten."""
        if self.component is not None and self.fatal:
            log.error(
                "%s: returned fmi2Fatal; not terminated or freed (FMI 2.0: no further call to it)",
                self.name,
            )
            self.component = None
            self.initialized = False
        if self.component is not None:
            if self.initialized:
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
            self.initialized = False


class Execution:
    """Run a validated :class:`orchestrator.cosim.system.System` with a fixed communication step.

    Parameters
    ----------
    system : System
    algorithm : {"gauss-seidel", "jacobi"} or None
        None: the one the system is built for (``system.algorithm``).
    recorder : Recorder or None
    order : list of str or None
        Stepping order; default `orchestrator.cosim.algorithm.dependency_order`.
    """

    def __init__(
        self, system, algorithm: str | None = None, recorder: Recorder | None = None, order=None
    ):
        algorithm = system.algorithm if algorithm is None else algorithm
        if algorithm not in ALGORITHMS:
            raise InputError(f"algorithm = {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
        names = [c.name for c in system.components]
        order = list(order) if order is not None else dependency_order(system)
        if sorted(order) != sorted(names):
            raise InputError(f"order = {order}; must list every component once: {names}")
        self.system = system
        self.algorithm = ALGORITHMS[algorithm](order)
        self.recorder = recorder if recorder is not None else Recorder([])
        for comp, name in self.recorder.variables:
            var = system.variable(comp, name)
            if var.type not in FMI_TYPES:
                raise InputError(
                    f"cannot record {comp}.{name}: it is a {var.type}; "
                    f"recordable types: {', '.join(FMI_TYPES)}"
                )
        self.slaves: dict[str, Slave] = {}
        self.state = "created"
        self.start_ns = round(system.start_time * 1e9)
        self.step_ns = system.step_ns
        self.k = 0  # communication points done since start

    @property
    def time(self) -> float:
        """Current simulated time [s]."""
        return (self.start_ns + self.k * self.step_ns) / 1e9

    def _require(self, state: str, action: str) -> None:
        if self.state != state:
            raise CosimError(f"cannot {action}: the execution is {self.state}, not {state}")

    def initialize(self) -> None:
        """Instantiate every FMU and initialise the system (FMI 2.0 sequence)."""
        self._require("created", "initialize")
        system = self.system
        try:
            with deferred():
                for comp in system.components:
                    self.slaves[comp.name] = Slave(comp.name, system.fmus[comp.name])
                    self.slaves[comp.name].instantiate(system.start_time, system.stop_time)
                for comp in system.components:
                    for name, value in comp.parameters.items():
                        self.slaves[comp.name].set_value(system.variable(comp.name, name), value)
                for slave in self.slaves.values():
                    slave.enter_initialization_mode()
                self.wiring = Wiring(system, self.slaves)
                initialize(self.wiring, self.algorithm.order)
                for slave in self.slaves.values():
                    slave.exit_initialization_mode()
                for name in self.algorithm.order:
                    self.wiring.push(name)
                self._make_probes()
                self._check_finite()
                self.recorder.open(system.step_size)
                self.state = "running"
                self._record()
        except BaseException as exc:
            self._abort(exc)

    def _make_probes(self):
        """The recorded outputs as (component, type) -> value references, and the row."""
        self._recorded: dict[tuple[str, str], list[tuple[int, int]]] = {}
        for column, (comp, name) in enumerate(self.recorder.variables):
            var = self.system.variable(comp, name)
            self._recorded.setdefault((comp, var.type), []).append((var.value_reference, column))
        self._row = np.zeros(len(self.recorder.variables))
        self._plans = {}
        self._record_reads = self._reads(None)[1]  # until `step` picks a plan

    def _reads(self, stop_when):
        """Output reads of a step without and with recording, each FMU's outputs of one
        type in one get call (connected, recorded, watched by ``stop_when``), and where
        the recorded values land: [(gather, positions, row columns)]."""
        watched = {}
        if stop_when is not None:
            var = self.system.variable(*stop_when[:2])
            watched[stop_when[0], var.type] = [var.value_reference]
        full = dict(watched)
        for key, rows in self._recorded.items():
            full[key] = full.get(key, []) + [vr for vr, _ in rows]
        lean = self.wiring.gathers(self.slaves, watched)
        rich = self.wiring.gathers(self.slaves, full)
        sources = []
        for (comp, kind), rows in self._recorded.items():
            gather = next(g for g in rich[comp] if g.get_name == FMI_TYPES[kind][2])
            vrs, columns = zip(*rows)
            sources.append(
                (gather, np.array([gather.position(vr) for vr in vrs]), np.array(columns))
            )
        return (lean, rich), sources

    def _record(self, force: bool = False, fetch: bool = True) -> None:
        """Record a row; ``fetch`` = get the recorded outputs (not yet read this step)."""
        if not (force or self.recorder.wants(self.k)):
            return
        if fetch:
            for gather in dict.fromkeys(g for g, _, _ in self._record_reads):
                gather.push()
        for gather, positions, columns in self._record_reads:
            self._row[columns] = gather.buffer[positions]
        if not math.isfinite(self._row.sum()):
            bad = int(np.flatnonzero(~np.isfinite(self._row))[0])
            self._not_finite(*self.recorder.variables[bad], self._row[bad])
        self.recorder.record(self.time, self._row)

    def _check_finite(self) -> None:
        """FMUCallError for the first connected Real output, in stepping order, not finite."""
        for name in self.algorithm.order:
            for ports in self.wiring.outputs[name]:
                if ports.get_name == "fmi2GetReal" and not np.all(np.isfinite(ports.buffer)):
                    i = int(np.flatnonzero(~np.isfinite(ports.buffer))[0])
                    variable = next(
                        v.name
                        for v in self.system.fmus[name].variables.values()
                        if v.value_reference == ports.vr[i] and v.type == "Real"
                    )
                    self._not_finite(name, variable, ports.buffer[i])

    def _not_finite(self, component: str, variable: str, value) -> None:
        raise FMUCallError(
            component,
            "fmi2GetReal",
            self.slaves[component].time,
            "NaN",
            f"output {variable!r} = {value} after the step to t = {self.time:.9g} s",
        )

    def step(self, count: int = 1, stop_when=None) -> None:
        """Advance ``count`` communication steps.

        ``stop_when = (component, variable, value)`` ends the stepping early, after the
        first step at whose end that output equals ``value``.
        """
        self._require("running", "step")
        key = None if stop_when is None else tuple(stop_when)
        if key not in self._plans:
            self._plans[key] = self._make_plans(stop_when)
        lean, rich, self._record_reads, done = self._plans[key]
        algorithm_step = self.algorithm.step
        h = self.step_ns / 1e9
        every = self.recorder.every
        real = self.wiring.stores["Real"]
        try:
            with (
                deferred()
            ):  # SIGINT/SIGTERM wait for the end of the step (orchestrator.cosim.signals)
                for _ in range(count):
                    recording = (self.k + 1) % every == 0
                    algorithm_step(
                        rich if recording else lean,
                        (self.start_ns + self.k * self.step_ns) / 1e9,
                        h,
                    )
                    self.k += 1
                    if not math.isfinite(real.sum()):
                        self._check_finite()
                    if recording:
                        self._record(fetch=False)
                    if done is not None and done(recording):
                        if not recording:
                            self._record(force=True)  # the final state is always kept
                        break
                    if PENDING:
                        raise_pending()
        except BaseException as exc:
            self._abort(exc)

    def _make_plans(self, stop_when):
        """(plan without recording, plan with recording, where its recorded values land,
        stop test or None) for `step`. ``stop_when = (component, variable, value)``: the stop test tells from
        the values read in the step whether that output equals ``value``.
        """
        if stop_when is not None:
            comp, name, value = stop_when
            var = self.system.variable(comp, name)
            if var.type not in FMI_TYPES:
                raise InputError(
                    f"stop_when: {comp}.{name} is {var.type}; expected Real, Integer or Boolean"
                )
        (lean, rich), sources = self._reads(stop_when)
        order = self.algorithm.order
        plans = (
            self.wiring.plan(order, self.slaves, lean),
            self.wiring.plan(order, self.slaves, rich),
            sources,
        )
        if stop_when is None:
            return plans + (None,)
        get_name = FMI_TYPES[var.type][2]
        watch = [next(g for g in reads[comp] if g.get_name == get_name) for reads in (lean, rich)]
        at = [g.position(var.value_reference) for g in watch]

        def done(recording: bool) -> bool:
            return watch[recording].buffer[at[recording]] == value

        return plans + (done,)

    def run_until(self, stop_time: float, stop_when=None) -> None:
        """Step until ``stop_time`` [s] (rounded to a whole number of steps) or ``stop_when``."""
        steps = round((round(stop_time * 1e9) - self.start_ns) / self.step_ns) - self.k
        if steps < 0:
            raise InputError(
                f"stop_time = {stop_time!r} s is before the current time {self.time} s"
            )
        self.step(steps, stop_when)

    def terminate(self) -> None:
        """fmi2Terminate and fmi2FreeInstance for every FMU; close the recorder."""
        self._require("running", "terminate")
        self._release()
        self.state = "terminated"

    def _release(self) -> None:
        for slave in self.slaves.values():
            slave.release()
        self.recorder.close()

    def _abort(self, exc: BaseException):
        """Free everything, keep the results, and re-raise ``exc``."""
        self._release()
        self.state = "failed"
        if isinstance(exc, FMUCallError):
            exc.result = self.recorder.result()
        raise exc

    def result(self) -> np.ndarray:
        """The results recorded so far (structured array, ``time`` first)."""
        return self.recorder.result()


def simulate(
    system,
    algorithm: str | None = None,
    record=(),
    record_interval=None,
    result_file=None,
    stop_time=None,
    order=None,
    stop_when=None,
) -> np.ndarray:
    """Run ``system`` from its start to ``stop_time`` (default the system's) and return results.

    Parameters
    ----------
    record : sequence of (component, variable)
        Variables to record.
    record_interval : float or None
        [s], a multiple of the step; None = every step.
    result_file : path or None
        CSV written incrementally (fmpy.util.read_csv reads it).
    stop_when : (component, variable, value) or None
        Stop early after the first step that ends with this output value.
    """
    recorder = Recorder(record, record_interval, result_file)
    execution = Execution(system, algorithm, recorder, order)
    execution.initialize()
    execution.run_until(system.stop_time if stop_time is None else stop_time, stop_when)
    execution.terminate()
    return execution.result()
