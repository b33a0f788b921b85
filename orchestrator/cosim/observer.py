"""Observers and stop predicates of a run: what watches the stepping, apart from it.

After the initialisation and after communication steps, `orchestrator.cosim.execution`
calls each observer's ``observe(view)`` with a read-only :class:`StepView` of the time
and of the values at that communication point (as libcosim's observers see the
execution); the recorder (`orchestrator.cosim.recorder.Recorder`) is one observer, a
progress display another. A stop predicate, called with the same kind of view after
every step, ends the stepping when it returns True.

Both declare the variables they read (``variables``): the execution gets them in the same
fmi2Get calls as the connected outputs of each FMU, so observing costs no extra FMI call.
A variable not declared (or a String) is read from its FMU when asked for.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from orchestrator.cosim.algorithm import FMI_TYPES, exchange_type
from orchestrator.cosim.errors import InputError
from orchestrator.cosim.values import checked_value


class StepView:
    """Read-only view of a running execution at a communication point.

    ``time`` [s] and ``step`` (full communication steps since the start), ``value(c, v)``
    any variable's current value (Real float, Integer and Enumeration int, Boolean bool,
    String str) and ``values``, the declared variables of the observer it is given to, in
    their order, as float64 (a String column 0.0).
    """

    __slots__ = ("_execution", "_probes", "_row", "_columns", "_values")

    def __init__(self, execution, probes: dict, row: np.ndarray | None = None, columns=None):
        self._execution, self._probes = execution, probes
        self._row, self._columns = row, columns
        self._values = row[columns] if isinstance(columns, slice) else None  # a view of row

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self._execution._now

    @property
    def step(self) -> int:
        """Full communication steps done since the start."""
        return self._execution.k

    @property
    def values(self) -> np.ndarray:
        """The observer's declared variables, float64 in declaration order (read-only)."""
        return self._row[self._columns] if self._values is None else self._values

    def value(self, component: str, variable: str):
        """The current value of ``component.variable`` (declared: from this step's reads)."""
        probe = self._probes.get((component, variable))
        if probe is None:
            ex = self._execution
            return ex.slaves[component].get_value(ex.system.variable(component, variable))
        buffer, position, kind = probe
        value = buffer[position].item()
        if kind == "Boolean":
            return bool(value)
        return int(value) if kind in ("Integer", "Enumeration") else value


class Observer:
    """Base of an observer: override what you need.

    ``variables``: the (component, variable) pairs it reads through the view; `prepare`
    says how often it is observed (default every step); it is always observed at the
    start and at the end of the run (the final state), once per communication point.
    """

    variables: Sequence[tuple[str, str]] = ()

    def prepare(self, system) -> int:
        """Check against ``system`` before any FMU is instantiated (InputError if it cannot
        observe it); returns ``every``: observed at communication points k % every == 0."""
        return 1

    def start(self) -> None:
        """Called once after initialisation, before the first `observe`."""

    def observe(self, view: StepView) -> None:
        """Called at every observed communication point."""

    def close(self) -> None:
        """Called once when the run ends (also on failure)."""


class ValueIs:
    """Stop predicate: True after the first step at whose end ``component.variable`` equals
    ``value`` (an Enumeration's item name or value); ``stop_when = (c, v, value)``."""

    def __init__(self, system, component: str, variable: str, value):
        var = system.variable(component, variable)
        if exchange_type(var.type) not in FMI_TYPES:
            raise InputError(
                f"stop_when: {component}.{variable} is {var.type}; "
                "expected Real, Integer, Boolean or Enumeration"
            )
        self.value, why = checked_value(var, value)
        if why is not None:
            raise InputError(f"stop_when: {component}.{variable} {why}")
        self.variables = ((component, variable),)

    def __call__(self, view: StepView) -> bool:
        return view.value(*self.variables[0]) == self.value
