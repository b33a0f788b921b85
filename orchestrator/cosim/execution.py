"""The co-simulation execution: FMU lifecycle, simulated time, observers and stopping.

Lifecycle (FMI 2.0 co-simulation, kept exactly; calling out of order is an error)::

    ex = Execution(system, recorder=Recorder(...), observers=[...])
    ex.initialize()   # instantiate, setupExperiment, start values, initialisation mode
    ex.run_until(t)   # doStep(t_k, h), t_k = start + k h (`orchestrator.cosim.timegrid`),
                      # a shorter last step to reach t if needed
    ex.terminate()    # fmi2Terminate and fmi2FreeInstance for every FMU

`simulate` does all three. The execution only steps the algorithm; after the start and
the steps they ask for, observers (`orchestrator.cosim.observer`; the recorder first) get
a read-only view of time and values, and a stop predicate ends the stepping. Everything
that can be checked is checked before any FMU is instantiated. On every error path each
FMU instantiated is released as FMI 2.0 allows (`orchestrator.cosim.slave`), the
observers are closed (the recorder with the rows so far), and the error names the FMU,
the FMI call and the simulated time.

FMI status: Warning is logged; Discard, Error and Fatal raise :class:`FMUCallError`
(``result``: the rows so far), as does an observed or connected Real output that is NaN or
infinite after a step (status "NaN"), before it is observed. A Discard with the FMU's
request to terminate ends the run cleanly at its last successful time (``ended_by``), as
fmpy's `simulate_fmu` does. SIGINT/SIGTERM (`orchestrator.cosim.signals`) are deferred
while FMU code runs, raised between steps, and unwind as a failure does.
"""

from __future__ import annotations

import math

import numpy as np

from orchestrator.cosim.algorithm import (
    ALGORITHMS,
    Wiring,
    dependency_order,
    initialize,
)
from orchestrator.cosim.errors import CosimError, InputError
from orchestrator.cosim.observer import StepView, ValueIs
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
from orchestrator.cosim.values import value_during_run


class Execution:
    """Run a validated :class:`orchestrator.cosim.system.System` with a fixed communication step.

    Parameters
    ----------
    system : System
    algorithm : {"gauss-seidel", "jacobi"} or None
        None: the one the system is built for (``system.algorithm``).
    recorder : Recorder or None
        The first observer (None: one that records the time only).
    order : list of str or None
        Stepping order; default `orchestrator.cosim.algorithm.dependency_order`.
    stop_time : float or None
        [s] the experiment's stop time given to fmi2SetupExperiment (no step goes past
        it); None: the system's.
    observers : sequence of Observer
        Called after the recorder at every communication point they ask for, with a
        read-only `orchestrator.cosim.observer.StepView` (the progress of a run, ...).

    Raises
    ------
    InputError
        Before any FMU is instantiated: bad algorithm, order or stop time (`check_stop`),
        or what an observer refuses (a recorded variable, interval or file).
    """

    def __init__(
        self,
        system,
        algorithm: str | None = None,
        recorder: Recorder | None = None,
        order=None,
        stop_time: float | None = None,
        observers=(),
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
        self.observers = (self.recorder, *observers)
        self._every = [observer.prepare(system) for observer in self.observers]
        self.every = math.gcd(*self._every)  # communication steps between observed points
        self._seen = [None] * len(self.observers)  # time each observer last observed
        self._all = range(len(self.observers))
        self._uniform = len(set(self._every)) == 1
        self._now = None  # time [s] of the point being observed (`StepView.time`)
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
                self._make_views()
                self._check_finite()
                for observer in self.observers:
                    observer.start()
                self.state = "running"
                self._observe(force=True)
        except BaseException as exc:
            self._abort(exc)

    def _make_views(self):
        """The observed variables (of every observer, in one row), each observer's view,
        and the plan until `step` picks one."""
        self._observed = list(dict.fromkeys(tuple(v) for o in self.observers for v in o.variables))
        self._row = np.zeros(len(self._observed))
        row = self._row.view()
        row.flags.writeable = False
        types = [self.system.variable(*v).type for v in self._observed]
        probes = {v: (row, i, t) for i, (v, t) in enumerate(zip(self._observed, types))}
        probes = {v: p for v, p in probes.items() if p[2] != "String"}
        self._views = []
        for observer in self.observers:
            columns = [self._observed.index(tuple(v)) for v in observer.variables]
            if columns == list(range(len(columns))):
                columns = slice(0, len(columns))
            self._views.append(StepView(self, probes, row, columns))
        self._plans, self._stops = {}, {}  # by watched variables; by stop_when triple
        self._row_reads = self._plan(())[2]

    def _plan(self, watched: tuple):
        """(step plan without observing, with, where the observed values land, the views
        of a stop predicate after each plan), made once per ``watched``, the variables the
        stop predicate reads (`orchestrator.cosim.observer`)."""
        if watched not in self._plans:
            (lean, lean_probes), (rich, probes) = (
                self.wiring.probed(self.system, self.slaves, self.algorithm.order, variables)
                for variables in (list(watched), list(watched) + self._observed)
            )
            groups: dict = {}  # gather -> (positions in its buffer, columns of the row)
            for column, variable in enumerate(self._observed):
                if variable in probes:  # not a String
                    gather, position, _ = probes[variable]
                    groups.setdefault(gather, ([], []))[0].append(position)
                    groups[gather][1].append(column)
            sources = [(g, np.array(p), np.array(c)) for g, (p, c) in groups.items()]
            views = tuple(
                StepView(self, {v: (g.buffer, i, t) for v, (g, i, t) in p.items()})
                for p in (lean_probes, probes)
            )
            self._plans[watched] = (lean, rich, sources, views)
        return self._plans[watched]

    def _observe(self, force: bool = False, fetch: bool = True) -> None:
        """Call the observers due at this communication point (``force``: every one not yet
        observed at this time); ``fetch`` = get the observed outputs (not read this step)."""
        t = self._now = self.grid.time(self.k) if self._end is None else self._end
        if force:
            due = [i for i in self._all if self._seen[i] != t]
            if not due:
                return
        elif self._uniform:
            due = self._all
        else:
            due = [i for i in self._all if self.k % self._every[i] == 0]
        if fetch:
            for gather in dict.fromkeys(g for g, _, _ in self._row_reads):
                gather.push()
        for gather, positions, columns in self._row_reads:
            self._row[columns] = gather.buffer[positions]
        if not math.isfinite(self._row.sum()):
            bad = int(np.flatnonzero(~np.isfinite(self._row))[0])
            self._not_finite(*self._observed[bad], self._row[bad])
        for i in due:
            self.observers[i].observe(self._views[i])
            self._seen[i] = t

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

        ``stop_when``, a stop predicate: ``(component, variable, value)`` (`ValueIs`) or a
        callable of a read-only ``StepView`` (`orchestrator.cosim.observer`), ends
        the stepping after the first step at whose end it holds. An FMU's request to end
        the simulation ends it for good (``ended_by``); the final state is observed in
        both cases.
        """
        self._require("running", "step")
        stop = stop_when
        if stop_when is not None and not callable(stop_when):  # (component, variable, value)
            key = tuple(stop_when)
            stop = self._stops.get(key) or self._stops.setdefault(key, ValueIs(self.system, *key))
        watched = tuple(map(tuple, getattr(stop, "variables", ())))
        lean, rich, self._row_reads, views = self._plan(watched)
        algorithm_step = self.algorithm.step
        S, P, Q, h = self.grid.S, self.grid.P, self.grid.Q, self.h
        every = self.every
        real = self.wiring.stores["Real"]
        try:
            # SIGINT/SIGTERM wait for the end of the step (orchestrator.cosim.signals)
            with deferred():
                for _ in range(count):
                    observing = (self.k + 1) % every == 0
                    algorithm_step(rich if observing else lean, (S + self.k * P) / Q, h)
                    self.k += 1
                    if not math.isfinite(real.sum()):
                        self._check_finite()
                    if observing:
                        self._observe(fetch=False)
                    if stop is not None:
                        self._now = self.grid.time(self.k)
                        if stop(views[observing]):
                            self._observe(force=True, fetch=not observing)  # the final state
                            return False
                    if PENDING:
                        raise_pending()
                if _last is not None:  # a shorter last step to the stop time
                    algorithm_step(rich, (S + self.k * P) / Q, _last)
                    self._end = self.stop_time
                    self._check_finite()
                    self._observe(force=True, fetch=False)
        except TerminationRequest as request:
            self.ended_by, self._end = request.component, request.time
            self._observe_end()
            return False
        except BaseException as exc:
            self._abort(exc)
        return True

    def run_until(self, stop_time: float | None = None, stop_when=None) -> None:
        """Step until ``stop_time`` [s] (default the execution's stop time), with a shorter
        last step if it is not a communication point, or until ``stop_when`` (see `step`)
        or an FMU's request to end. The state at the end is always observed."""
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
        if self.step(n - self.k, stop_when, last or None):
            self._observe_end()

    def _observe_end(self) -> None:
        """Observe the final state (observers not yet at this time); a failure aborts."""
        try:
            self._observe(force=True)
        except BaseException as exc:
            self._abort(exc)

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
        """fmi2Terminate and fmi2FreeInstance for every FMU; close the observers."""
        self._require("running", "terminate")
        self._release()
        self.state = "terminated"

    def _release(self, failed: bool = False) -> None:
        for slave in self.slaves.values():
            slave.release(failed)
        for observer in self.observers:
            observer.close()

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
    observers=(),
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
    record_interval, result_file : float or None, path or None
        [s] a multiple of the step (None: every step; the final state always); CSV file.
    stop_time : float or None
        [s] the stop time (given to fmi2SetupExperiment); a shorter last step reaches it
        if it is not a communication point (FMUs that can take one only).
    order : list of str or None
        Stepping order (Gauss-Seidel); default: every component after those that drive it.
    stop_when, observers : see `Execution.step` and `Execution`.

    Returns
    -------
    numpy structured array, ``time`` first. On failure :class:`FMUCallError` carries the
    rows so far in ``result``.
    """
    recorder = Recorder(record, record_interval, result_file)
    execution = Execution(system, algorithm, recorder, order, stop_time, observers)
    execution.initialize()
    execution.run_until(stop_when=stop_when)
    execution.terminate()
    return execution.result()
