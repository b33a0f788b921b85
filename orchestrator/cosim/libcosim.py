"""Run an SSP system in libcosim (DNV's Open Simulation Platform master, via libcosimpy).

An independent second master for cross-checks and speed comparisons: the same
``SystemStructure.ssd`` (step from its ``osp:FixedStepAlgorithm`` annotation, parameters
from its ``.ssv`` sets, connections with their linear transformations) runs in
libcosim's fixed-step Jacobi algorithm, and the chosen variables come back in the
result form of `orchestrator.cosim.recorder`: a structured array with ``time`` first and one
float64 field ``component.variable`` per variable.

libcosim's time is integer nanoseconds. A time-series observer samples every step in
C++ (step 0 is the initialised state). The run goes in chunks of :data:`CHUNK_STEPS`
steps, the rows of each read as it ends, so that SIGINT and SIGTERM (noted while libcosim
steps, `orchestrator.cosim.signals.deferred`) stop it at the end of the chunk with the rows
so far (the exception's ``result``).
"""

from __future__ import annotations

import logging
from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32, c_void_p
from pathlib import Path

import numpy as np
from libcosimpy._internal import libcosimc, wrap_function
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

from orchestrator.cosim.errors import CosimError, InputError
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.signals import deferred
from orchestrator.cosim.ssp import SSD_NAME, read_ssp, unpack_ssp

log = logging.getLogger(__name__)

#: Communication steps per chunk: a signal waits at most one chunk (~0.1 s of wall time
#: for the project's system, whose FMUs run some 10 to 50 us of Python per step).
CHUNK_STEPS = 100

_SAMPLES = {
    "Real": ("cosim_observer_slave_get_real_samples", c_double, CosimVariableType.REAL),
    "Integer": ("cosim_observer_slave_get_integer_samples", c_int, CosimVariableType.INTEGER),
}


def _samples_function(fmi_type: str):
    name, ctype, _ = _SAMPLES[fmi_type]
    return wrap_function(
        lib=libcosimc(),
        funcname=name,
        argtypes=[
            c_void_p,
            c_int,
            c_uint32,
            c_int64,
            c_size_t,
            POINTER(ctype),
            POINTER(c_int64),
            POINTER(c_int64),
        ],
        restype=c_int64,
    )


def ssd_path(path) -> Path:
    """The SystemStructure.ssd of a .ssp (unpacked to a temporary directory), a folder or an .ssd."""
    path = Path(path)
    if path.is_dir():
        return path / SSD_NAME
    return unpack_ssp(path) if path.suffix == ".ssp" else path


def run_libcosim(
    path,
    record=(),
    record_interval: float | None = None,
    stop_time: float | None = None,
    last_strings: dict | None = None,
    progress=None,
) -> np.ndarray:
    """Run the SSP system at ``path`` in libcosim and return the recorded variables.

    Parameters
    ----------
    path : path
        .ssp archive, unpacked folder or SystemStructure.ssd.
    record : sequence of (component, variable)
        Real, Integer or Enumeration variables to record.
    record_interval : float or None
        [s], a whole multiple of the step; None = every step.
    stop_time : float or None
        [s]; default the file's DefaultExperiment stopTime.
    last_strings : dict or None
        Keys (component, variable) of String outputs; their values at the stop time are
        put into it.
    progress : callable or None
        Called with the rows of each chunk (every step) as it ends.

    Returns
    -------
    numpy structured array with ``time`` first, as `orchestrator.cosim.execution.simulate`.
    """
    ssd = ssd_path(path)
    system = read_ssp(ssd, stop_time=stop_time)  # validates, gives types and value references
    if system.algorithm != "jacobi":
        log.warning(
            "%s is built for %s; libcosim's fixed-step algorithm is Jacobi", ssd, system.algorithm
        )
    enumerated = [
        f"{comp}.{name}"
        for comp, name in [e for c in system.connections for e in (c.start, c.end)]
        + [(c.name, p) for c in system.components for p in c.parameters]
        if system.variable(comp, name).type == "Enumeration"
    ]
    if enumerated:  # libcosim's SSP parser aborts the whole process on them
        raise InputError(
            f"libcosim cannot read SSP Enumeration connectors or values "
            f"({', '.join(sorted(set(enumerated)))}); run this system in this project's master"
        )
    step_ns = round(system.step_size * 1e9)
    if abs(system.step_size * 1e9 - step_ns) > 1e-6:
        raise InputError(
            f"step_size = {system.step_size!r} s: libcosim's time is integer nanoseconds, "
            "so it needs a step of whole nanoseconds (this project's master takes any step)"
        )
    recorder = Recorder(record, record_interval)
    recorder.open(system.step_size)
    n_steps = round((system.stop_time - system.start_time) / system.step_size)
    log_output_level(CosimLogLevel.ERROR)
    with deferred():  # Python FMUs run their set-up code in here
        execution = CosimExecution.from_ssp_file(str(ssd))
    observer = CosimObserver.create_time_series(n_steps + 1)
    execution.add_observer(observer)
    probes = []
    for comp, name in recorder.variables:
        var = system.variable(comp, name)
        kind = "Integer" if var.type == "Enumeration" else var.type
        if kind not in _SAMPLES:
            raise InputError(
                "libcosim can record Real, Integer and Enumeration variables; "
                f"{comp}.{name} is {var.type}"
            )
        index = execution.slave_index_from_instance_name(comp)
        observer.start_time_series(index, var.value_reference, _SAMPLES[kind][2])
        probes.append((index, var.value_reference, kind))
    strings = list(last_strings or ())
    if strings:
        last_values = CosimObserver.create_last_value()
        execution.add_observer(last_values)
    start_ns = round(system.start_time * 1e9)
    chunks = []
    try:
        done = 0  # steps read so far (step 0, the initialised state, comes with the first chunk)
        while done < n_steps + 1:
            last = min(n_steps, done + CHUNK_STEPS - (done == 0))
            with deferred():  # a signal is raised at the end of the chunk, not in an FMU
                ok = execution.simulate_until(start_ns + last * step_ns)
            if not ok:
                t = (start_ns + done * step_ns) / 1e9
                raise CosimError(f"libcosim failed after t = {t} s: {execution.status()}")
            steps_ns = np.arange(done, last + 1, dtype=np.int64) * step_ns + start_ns
            chunks.append(_read_samples(observer, probes, recorder, done, steps_ns))
            done = last + 1
            if progress is not None:
                progress(chunks[-1])
    except BaseException as exc:
        if getattr(exc, "result", None) is None:  # the rows so far, for failure files
            exc.result = np.concatenate(chunks)[:: recorder.every] if chunks else None
        raise
    data = np.concatenate(chunks)
    for comp, name in strings:
        var = system.variable(comp, name)
        value = last_values.last_string_values(
            execution.slave_index_from_instance_name(comp), [var.value_reference]
        )[0]
        last_strings[comp, name] = value.decode() if isinstance(value, bytes) else value
    return data[:: recorder.every]


def _read_samples(observer, probes, recorder, first: int, time_ns: np.ndarray) -> np.ndarray:
    """Rows of the steps from `first` on at the times `time_ns` from the time-series
    observer (CosimError if libcosim's samples are not those)."""
    count = len(time_ns)
    steps, times = (c_int64 * count)(), (c_int64 * count)()
    data = np.empty(count, dtype=recorder.dtype)
    for (index, vr, kind), name in zip(probes, recorder.names):
        values = (_SAMPLES[kind][1] * count)()
        got = _samples_function(kind)(observer.ptr(), index, vr, first, count, values, steps, times)
        if got != count:
            raise CosimError(f"libcosim returned {got} samples of {name}; expected {count}")
        if times[count - 1] != time_ns[-1]:
            raise CosimError(
                f"libcosim's sample {first + count - 1} is at {times[count - 1]} ns, "
                f"not {time_ns[-1]} ns"
            )
        data[name] = np.array(values[:], dtype=np.float64)
    data["time"] = time_ns / 1e9
    return data
