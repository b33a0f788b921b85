"""The co-simulation execution: FMU lifecycle, simulated time and recording.

Lifecycle (FMI 2.0 co-simulation, kept exactly; calling out of order is an error)::

    ex = Execution(system, algorithm=None, recorder=Recorder(...))  # None: system.algorithm
    ex.initialize()   # instantiate, setupExperiment, parameters and start values,
                      # enterInitializationMode, input propagation, exitInitializationMode
    ex.run_until(t)   # doStep(t_k, h), t_k = start + k h (`orchestrator.cosim.timegrid`),
                      # a shorter last step to reach t if needed
    ex.terminate()    # fmi2Terminate and fmi2FreeInstance for every FMU

`simulate` does all three. Everything that can be checked is checked before any FMU is
instantiated (the system by `build_system`; the stop time, the recording and the stepping
order here). On every error path each FMU that was instantiated is released as FMI 2.0
allows (`orchestrator.cosim.slave`), the recorder is closed with the rows so far, and the
error names the FMU, the FMI call and the simulated time.

FMI status: Warning is logged and the run goes on; Discard, Error and Fatal stop it with
:class:`FMUCallError`, whose ``result`` holds the results recorded up to that point; so
does a connected or recorded Real output that is NaN or infinite after a step (status
"NaN", call fmi2GetReal), before that row is recorded. A Discard with the FMU's request to
terminate (fmi2Terminated) ends the run cleanly at its last successful time instead, as
in fmpy's `simulate_fmu`: ``Execution.ended_by`` names it, the final row is recorded.
SIGINT/SIGTERM (`orchestrator.cosim.signals`) are deferred while FMU code runs and raised
between communication steps, then unwind as a failure does.
"""

from __future__ import annotations

import math

import numpy as np

from orchestrator.cosim.algorithm import (
    ALGORITHMS,
    FMI_TYPES,
    Wiring,
    dependency_order,
    exchange_type,
    initialize,
)
from orchestrator.cosim.errors import CosimError, InputError
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.signals import PENDING, deferred, raise_pending
from orchestrator.cosim.slave import (  # noqa: F401  (FMUCallError, set_python_fmu_hook: public here)
    FMUCallError,
    Slave,
    TerminationRequest,
    set_python_fmu_hook,
    show_fmu_log,
)
from orchestrator.cosim.timegrid import TOLERANCE, Grid, check_stop, split
from orchestrator.cosim.values import checked_value, value_during_run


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
    stop_time : float or None
        [s] the experiment's stop time given to fmi2SetupExperiment (no step goes past
        it); None: the system's.

    Raises
    ------
    InputError
        Before any FMU is instantiated: bad algorithm or order, a stop time that needs a
        shorter last step some FMU cannot take, a variable that cannot be recorded, a
        record interval that is not a multiple of the step, a result file not writable.
    """

    def __init__(
        self,
        system,
        algorithm: str | None = None,
        recorder: Recorder | None = None,
        order=None,
        stop_time: float | None = None,
    ):
        algorithm = system.algorithm if algorithm is None else algorithm
        if algorithm not in ALGORITHMS:
            raise InputError(f"algorithm = {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
        names = [c.name for c in system.components]
        order = list(order) if order is not None else dependency_order(system)
        if sorted(order) != sorted(names):
            raise InputError(f"order = {order}; must list every component once: {names}")
        self.system = system
        self.stop_time = system.stop_time if stop_time is None else float(stop_time)
        if not self.stop_time > system.start_time:
            raise InputError(
                f"stop_time = {stop_time!r} s must be > start_time = {system.start_time!r} s"
            )
        check_stop(system.start_time, self.stop_time, system.step_size, system.fmus)
        self.algorithm = ALGORITHMS[algorithm](order)
        self.recorder = recorder if recorder is not None else Recorder([])
        self.recorder.set_types([system.variable(c, v).type for c, v in self.recorder.variables])
        self.recorder.check(system.step_size)
        self.slaves: dict[str, Slave] = {}
        self.state = "created"
        self.start, self.h = system.start_time, system.step_size
        self.grid = Grid(self.start, self.h)
        self.k = 0  # full communication steps done since start
        self._end = None  # time [s] after a shorter last step or an FMU's end request
        #: The component that asked to end the simulation (fmi2Discard + fmi2Terminated).
        self.ended_by: str | None = None

    @property
    def time(self) -> float:
        """Current simulated time [s]."""
        return self.grid.time(self.k) if self._end is None else self._end

    def _require(self, state: str, action: str) -> None:
        if self.state != state:
            raise CosimError(f"cannot {action}: the execution is {self.state}, not {state}")
        if self._end is not None and action == "step":
            why = (
                f"{self.ended_by} asked to end it" if self.ended_by else "its last step was shorter"
            )
            raise CosimError(f"cannot step: the run ended at t = {self._end:.9g} s ({why})")

    def initialize(self) -> None:
        """Instantiate every FMU and initialise the system (FMI 2.0 sequence)."""
        self._require("created", "initialize")
        system = self.system
        try:
            with deferred():
                for comp in system.components:
                    self.slaves[comp.name] = Slave(comp.name, system.fmus[comp.name])
                    self.slaves[comp.name].instantiate(system.start_time, self.stop_time)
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
        self._strings = []  # (slave, variable) of the String columns, in order
        for column, (comp, name) in enumerate(self.recorder.variables):
            var = self.system.variable(comp, name)
            kind = exchange_type(var.type)
            if kind == "String":
                self._strings.append((self.slaves[comp], var))
                continue
            self._recorded.setdefault((comp, kind), []).append((var.value_reference, column))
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
            watched[stop_when[0], exchange_type(var.type)] = [var.value_reference]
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
        if self._strings:
            strings = [slave.get_value(var) for slave, var in self._strings]
            self.recorder.record_strings(self.time, self._row, strings)
        else:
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

    def step(self, count: int = 1, stop_when=None, _last: float | None = None) -> bool:
        """Advance ``count`` communication steps; returns False if the run ended early.

        ``stop_when = (component, variable, value)`` ends the stepping early, after the
        first step at whose end that output equals ``value``. An FMU's request to end the
        simulation ends it for good (``ended_by``); the final row is recorded in both cases.
        """
        self._require("running", "step")
        key = None if stop_when is None else tuple(stop_when)
        if key not in self._plans:
            self._plans[key] = self._make_plans(stop_when)
        lean, rich, self._record_reads, done = self._plans[key]
        algorithm_step = self.algorithm.step
        S, P, Q, h = self.grid.S, self.grid.P, self.grid.Q, self.h
        every = self.recorder.every
        real = self.wiring.stores["Real"]
        try:
            with (
                deferred()
            ):  # SIGINT/SIGTERM wait for the end of the step (orchestrator.cosim.signals)
                for _ in range(count):
                    recording = (self.k + 1) % every == 0
                    algorithm_step(rich if recording else lean, (S + self.k * P) / Q, h)
                    self.k += 1
                    if not math.isfinite(real.sum()):
                        self._check_finite()
                    if recording:
                        self._record(fetch=False)
                    if done is not None and done(recording):
                        if not recording:
                            self._record(force=True)  # the final state is always kept
                        return False
                    if PENDING:
                        raise_pending()
                if _last is not None:  # a shorter last step to the stop time
                    algorithm_step(rich, (S + self.k * P) / Q, _last)
                    self._end = self.stop_time
                    self._check_finite()
                    self._record(force=True, fetch=False)
        except TerminationRequest as request:
            self.ended_by, self._end = request.component, request.time
            if self.recorder.last_time != self._end:
                self._record(force=True)
            return False
        except BaseException as exc:
            self._abort(exc)
        return True

    def _make_plans(self, stop_when):
        """(plan without recording, plan with recording, where its recorded values land,
        stop test or None) for `step`. ``stop_when = (component, variable, value)``: the
        stop test tells from the values read in the step whether that output equals
        ``value`` (an Enumeration's item name or value).
        """
        if stop_when is not None:
            comp, name, value = stop_when
            var = self.system.variable(comp, name)
            if exchange_type(var.type) not in FMI_TYPES:
                raise InputError(
                    f"stop_when: {comp}.{name} is {var.type}; "
                    "expected Real, Integer, Boolean or Enumeration"
                )
            value, why = checked_value(var, value)
            if why is not None:
                raise InputError(f"stop_when: {comp}.{name} {why}")
        (lean, rich), sources = self._reads(stop_when)
        order = self.algorithm.order
        plans = (
            self.wiring.plan(order, self.slaves, lean),
            self.wiring.plan(order, self.slaves, rich),
            sources,
        )
        if stop_when is None:
            return plans + (None,)
        get_name = FMI_TYPES[exchange_type(var.type)][2]
        watch = [next(g for g in reads[comp] if g.get_name == get_name) for reads in (lean, rich)]
        at = [g.position(var.value_reference) for g in watch]

        def done(recording: bool) -> bool:
            return watch[recording].buffer[at[recording]] == value

        return plans + (done,)

    def run_until(self, stop_time: float | None = None, stop_when=None) -> None:
        """Step until ``stop_time`` [s] (default the execution's stop time), with a shorter
        last step if it is not a communication point, or until ``stop_when`` (see `step`)
        or an FMU's request to end. The state at the end is always recorded."""
        stop_time = self.stop_time if stop_time is None else float(stop_time)
        if stop_time > self.stop_time + TOLERANCE * self.h:
            raise InputError(
                f"stop_time = {stop_time!r} s is after the experiment's stop time "
                f"{self.stop_time!r} s given to fmi2SetupExperiment; pass it to Execution"
            )
        check_stop(self.start, stop_time, self.h, self.system.fmus)
        n, last = split(self.start, stop_time, self.h)
        if n < self.k or (n == self.k and self._end is not None):
            raise InputError(
                f"stop_time = {stop_time!r} s is before the current time {self.time} s"
            )
        if self.step(n - self.k, stop_when, last or None) and self.recorder.last_time != self.time:
            self._record(force=True)

    def get(self, component: str, variable: str):
        """The current value of ``component.variable`` (any type; an Enumeration as int)."""
        self._require("running", "get a value")
        return self.slaves[component].get_value(self.system.variable(component, variable))

    def set(self, component: str, variable: str, value) -> None:
        """Set an input or tunable parameter between steps (checked as a start value)."""
        self._require("running", "set a value")
        var = self.system.variable(component, variable)
        value = value_during_run(self.system, component, var, value)
        try:
            self.slaves[component].set_value(var, value)
        except BaseException as exc:
            self._abort(exc)

    def terminate(self) -> None:
        """fmi2Terminate and fmi2FreeInstance for every FMU; close the recorder."""
        self._require("running", "terminate")
        self._release()
        self.state = "terminated"

    def _release(self, failed: bool = False) -> None:
        for slave in self.slaves.values():
            slave.release(failed)
        self.recorder.close()

    def _abort(self, exc: BaseException):
        """Free everything, keep the results, and re-raise ``exc``."""
        self._release(failed=True)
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
    system : System
        From `orchestrator.cosim.system.build_system` or `orchestrator.cosim.ssp.read_ssp`.
    algorithm : {"gauss-seidel", "jacobi"} or None
        None: the system's.
    record : sequence of (component, variable)
        Variables to record (any type), columns ``component.variable``.
    record_interval : float or None
        [s], a multiple of the step; None = every step. The final state is always recorded.
    result_file : path or None
        CSV written incrementally (fmpy.util.read_csv reads it).
    stop_time : float or None
        [s] the stop time (given to fmi2SetupExperiment); a shorter last step reaches it
        if it is not a communication point (FMUs that can take one only).
    order : list of str or None
        Stepping order (Gauss-Seidel); default: every component after those that drive it.
    stop_when : (component, variable, value) or None
        Stop early after the first step that ends with this output value.

    Returns
    -------
    numpy structured array, ``time`` first. On failure :class:`FMUCallError` carries the
    rows so far in ``result``.
    """
    recorder = Recorder(record, record_interval, result_file)
    execution = Execution(system, algorithm, recorder, order, stop_time)
    execution.initialize()
    execution.run_until(stop_when=stop_when)
    execution.terminate()
    return execution.result()
