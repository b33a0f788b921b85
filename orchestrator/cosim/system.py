"""A validated co-simulation system: FMU components, their ports and the connections.

A :class:`System` is built once, by :func:`build_system`, from plain descriptions
(:class:`Component`, :class:`Connection`); every problem found (missing file, not FMI 2.0,
not co-simulation, unknown port, causality or type mismatch, unit mismatch, bad parameter or
start value (type, int32 range, declared min/max, not settable), a stop time that needs a
shorter last step an FMU cannot take) is collected and reported together in one :class:`SystemError` before any FMU is
instantiated. The master (`orchestrator.cosim.execution`) only ever receives a valid system.

Nothing here is specific to engines: a system is FMUs, ports and connections.
"""

from __future__ import annotations

import logging
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from xml.etree import ElementTree

import fmpy
from fmpy.model_description import read_model_description

from orchestrator.cosim.algorithm import ALGORITHMS
from orchestrator.cosim.errors import InputError
from orchestrator.cosim.timegrid import partial_step_problem
from orchestrator.cosim.values import checked_value, settable_before_initialization

log = logging.getLogger(__name__)

#: Units known to the unit conversion: name -> (SI unit, factor, offset), SI = factor * x + offset.
UNITS = {
    "rad": ("rad", 1.0, 0.0),
    "deg": ("rad", 3.141592653589793 / 180.0, 0.0),
    "rev": ("rad", 2.0 * 3.141592653589793, 0.0),
    "rad/s": ("rad/s", 1.0, 0.0),
    "rpm": ("rad/s", 2.0 * 3.141592653589793 / 60.0, 0.0),
    "deg/s": ("rad/s", 3.141592653589793 / 180.0, 0.0),
    "s": ("s", 1.0, 0.0),
    "ms": ("s", 1e-3, 0.0),
    "us": ("s", 1e-6, 0.0),
    "J": ("J", 1.0, 0.0),
    "kJ": ("J", 1e3, 0.0),
    "MJ": ("J", 1e6, 0.0),
    "W": ("W", 1.0, 0.0),
    "kW": ("W", 1e3, 0.0),
    "MW": ("W", 1e6, 0.0),
    "N.m": ("N.m", 1.0, 0.0),
    "kN.m": ("N.m", 1e3, 0.0),
    "K": ("K", 1.0, 0.0),
    "degC": ("K", 1.0, 273.15),
    "Pa": ("Pa", 1.0, 0.0),
    "bar": ("Pa", 1e5, 0.0),
    "1": ("1", 1.0, 0.0),
}


#: Exponents of the SI base units (SSP ssc:BaseUnit attributes) of the SI units in UNITS.
SI_EXPONENTS = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "s": {"s": 1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "K": {"K": 1},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "1": {},
}


class SystemError(InputError):  # noqa: A001 - the name says what it is; builtins.SystemError is unrelated
    """A system description does not fit; ``problems`` lists every problem found."""

    def __init__(self, system_name: str, problems: list[str]):
        self.problems = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(
            f"system {system_name!r} refused, {len(self.problems)} problem(s):\n{lines}"
        )


def unit_conversion(from_unit: str, to_unit: str) -> tuple[float, float]:
    """Factor and offset with ``value_to = factor * value_from + offset``.

    Raises
    ------
    InputError
        If a unit is unknown (the message lists the known ones) or the two measure
        different quantities.
    """
    for unit in (from_unit, to_unit):
        if unit not in UNITS:
            raise InputError(f"unit {unit!r} is unknown; known units: {', '.join(UNITS)}")
    si_from, f1, o1 = UNITS[from_unit]
    si_to, f2, o2 = UNITS[to_unit]
    if si_from != si_to:
        raise InputError(f"cannot convert {from_unit!r} ({si_from}) to {to_unit!r} ({si_to})")
    # SI = f1 x + o1 = f2 y + o2  ->  y = (f1 / f2) x + (o1 - o2) / f2
    return f1 / f2, (o1 - o2) / f2


@dataclass(frozen=True)
class Variable:
    """One scalar variable of an FMU, as its modelDescription.xml declares it."""

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    unit: str | None = None
    start: object = None
    initial: str | None = None
    min: float | None = None
    max: float | None = None
    declared_type: str | None = None
    items: tuple[tuple[str, int], ...] = ()  # Enumeration: (item name, value)
    #: output: names of the inputs it depends on directly (feedthrough); None: all of them
    dependencies: tuple[str, ...] | None = None


@dataclass(frozen=True)
class FMUInfo:
    """What the master needs from an FMU's modelDescription.xml."""

    path: Path
    guid: str
    model_identifier: str
    variables: Mapping[str, Variable]
    once_per_process: bool
    variable_step: bool = False  # canHandleVariableCommunicationStepSize


@dataclass(frozen=True)
class Component:
    """An FMU instance of the system.

    Parameters
    ----------
    name : str
        Instance name, unique in the system.
    source : Path
        The .fmu file.
    parameters : mapping
        Parameter and start values by variable name, applied before initialisation:
        any variable FMI 2.0 lets a master set then (inputs and every non-constant
        variable with ``initial`` exact or approx). Values: float, int, bool, str or
        numpy scalars; an Enumeration takes an item name or its integer value.
        :func:`build_system` returns the components with the checked values (an
        Enumeration's as its integer value).
    """

    name: str
    source: Path
    parameters: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """Output ``start`` of one component drives input ``end`` of another.

    ``end = factor * start + offset`` (SSP 1.0 LinearTransformation; Real only). Endpoints
    are ``(component, variable)`` pairs. Real, Integer, Boolean and String ports connect to
    ports of the same type, Enumeration ports to ports of the same enumeration type.
    """

    start: tuple[str, str]
    end: tuple[str, str]
    factor: float = 1.0
    offset: float = 0.0

    @property
    def is_identity(self) -> bool:
        """True when the connection copies the value unchanged."""
        return self.factor == 1.0 and self.offset == 0.0


@dataclass(frozen=True)
class System:
    """A validated system; build it with :func:`build_system`."""

    name: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    fmus: Mapping[str, FMUInfo]
    step_size: float
    start_time: float
    stop_time: float
    algorithm: str = "gauss-seidel"
    #: Direct-feedthrough algebraic loops, each as its ``component.variable`` ports; the
    #: master breaks each with a one-step delay (`orchestrator.cosim.algorithm`).
    algebraic_loops: tuple[tuple[str, ...], ...] = ()

    def component(self, name: str) -> Component:
        """The component called ``name``."""
        for comp in self.components:
            if comp.name == name:
                return comp
        raise InputError(
            f"system {self.name!r} has no component {name!r}; "
            f"components: {', '.join(c.name for c in self.components)}"
        )

    def variable(self, component: str, name: str) -> Variable:
        """Variable ``name`` of component ``component``."""
        variables = self.fmus[self.component(component).name].variables
        if name not in variables:
            raise InputError(f"component {component!r} has no variable {name!r}")
        return variables[name]


def _fmi_version(path: Path) -> str | None:
    """The fmiVersion attribute of the FMU's modelDescription.xml; None if unreadable."""
    try:
        with zipfile.ZipFile(path) as zf:
            return ElementTree.fromstring(zf.read("modelDescription.xml")).get("fmiVersion")
    except (KeyError, OSError, zipfile.BadZipFile, ElementTree.ParseError):
        return None


def read_fmu_info(path: Path) -> tuple[FMUInfo | None, list[str]]:
    """Read an FMU's model description; returns (info, problems), info None if unusable."""
    path = Path(path)
    if not path.is_file():
        return None, [f"FMU file {str(path)!r} does not exist"]
    if not zipfile.is_zipfile(path):
        return None, [f"FMU file {str(path)!r} is not a zip archive"]
    version = _fmi_version(path)  # before fmpy parses it: fmpy reads FMI 1.0 files badly
    if version is not None and version != "2.0":
        return None, [f"FMU {path.name!r} is FMI {version}; only FMI 2.0 is supported"]
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises bare Exceptions on malformed XML
        return None, [f"FMU file {str(path)!r}: cannot read modelDescription.xml ({exc})"]
    if md.coSimulation is None:
        return None, [f"FMU {path.name!r} does not support co-simulation (no CoSimulation element)"]
    dependencies = {
        u.variable.name: None
        if u.dependencies is None
        else tuple(d.name for d in u.dependencies if d.causality == "input")
        for u in md.outputs
    }
    variables = {v.name: _variable(v, dependencies.get(v.name)) for v in md.modelVariables}
    cs = md.coSimulation
    binary = f"binaries/{fmpy.platform}/{cs.modelIdentifier}{fmpy.sharedLibraryExtension}"
    with zipfile.ZipFile(path) as zf:
        if binary not in zf.namelist():
            return None, [f"FMU {path.name!r} has no {binary} for this platform"]
    return FMUInfo(
        path,
        md.guid,
        cs.modelIdentifier,
        MappingProxyType(variables),
        bool(cs.canBeInstantiatedOnlyOncePerProcess),
        bool(cs.canHandleVariableCommunicationStepSize),
    ), []


def _bound(text):
    return None if text is None else float(text)


def _variable(v, dependencies) -> Variable:
    """A :class:`Variable` from fmpy's ScalarVariable (declared type's unit, bounds, items)."""
    declared = v.declaredType
    start = v.start
    if start is not None and v.type == "Enumeration":
        start = int(start)
    return Variable(
        v.name,
        int(v.valueReference),
        v.type,
        v.causality or "local",
        v.variability or ("continuous" if v.type == "Real" else "discrete"),
        v.unit or (declared.unit if declared is not None else None),
        start,
        v.initial,
        _bound(v.min if v.min is not None else getattr(declared, "min", None)),
        _bound(v.max if v.max is not None else getattr(declared, "max", None)),
        declared.name if declared is not None else None,
        tuple((it.name, int(it.value)) for it in declared.items) if declared is not None else (),
        dependencies,
    )


def _check_parameters(comp: Component, info: FMUInfo) -> tuple[dict, list[str]]:
    """The checked parameter and start values of ``comp``, and the problems found."""
    problems, values = [], {}
    for name, value in comp.parameters.items():
        var = info.variables.get(name)
        where = f"component {comp.name!r}: parameter {name!r}"
        if var is None:
            problems.append(f"{where} is not a variable of {info.path.name!r}")
            continue
        if not settable_before_initialization(var):
            problems.append(
                f"{where} has causality {var.causality!r}, variability {var.variability!r}, "
                f"initial {var.initial!r}; FMI 2.0 lets a master set before initialisation "
                "only inputs and non-constant variables with initial exact or approx"
            )
        values[name], why = checked_value(var, value)
        if why is not None:
            problems.append(f"{where} {why}")
    return values, problems


def _check_connection(con: Connection, fmus: Mapping[str, FMUInfo], names: set[str]) -> list[str]:
    label = f"connection {con.start[0]}.{con.start[1]} -> {con.end[0]}.{con.end[1]}"
    problems, ends = [], []
    for (comp, var_name), role, allowed in (
        (con.start, "start", ("output",)),
        (con.end, "end", ("input",)),
    ):
        if comp not in names:
            problems.append(f"{label}: {role} component {comp!r} does not exist")
            continue
        if comp not in fmus:
            continue  # its FMU is unusable, already reported
        var = fmus[comp].variables.get(var_name)
        if var is None:
            problems.append(f"{label}: component {comp!r} has no port {var_name!r}")
            continue
        if var.causality not in allowed:
            problems.append(
                f"{label}: {comp}.{var_name} has causality {var.causality!r}; "
                f"the {role} of a connection must be {' or '.join(allowed)}"
            )
        ends.append(var)
    if len(ends) == 2:
        src, dst = ends
        if src.type != dst.type:
            problems.append(f"{label}: type mismatch, {src.type} -> {dst.type}")
        elif src.type != "Real" and not con.is_identity:
            problems.append(f"{label}: a linear transformation needs Real ports, got {src.type}")
        elif src.type == "Enumeration" and src.items != dst.items:
            problems.append(
                f"{label}: enumeration {src.declared_type!r} -> {dst.declared_type!r} with "
                f"different items ({dict(src.items)} -> {dict(dst.items)})"
            )
        if src.unit and dst.unit and src.unit != dst.unit and con.is_identity:
            problems.append(
                f"{label}: unit mismatch, {src.unit!r} -> {dst.unit!r} without a conversion"
            )
    return problems


def build_system(
    name: str,
    components,
    connections,
    step_size: float,
    stop_time: float,
    start_time: float = 0.0,
    algorithm: str = "gauss-seidel",
    accept_loop_delay: bool = False,
) -> System:
    """Validate a system description and return the :class:`System`.

    Parameters
    ----------
    name : str
        System name.
    components : iterable of Component
    connections : iterable of Connection
    step_size : float
        Communication step [s], > 0 (see `orchestrator.cosim.timegrid`).
    stop_time, start_time : float
        Simulated interval [s]. A stop time that is not a whole number of steps after the
        start ends with a shorter last step; every FMU must then declare
        canHandleVariableCommunicationStepSize.
    algorithm : {"gauss-seidel", "jacobi"}
        The master algorithm the system is meant for (the default of an execution).
    accept_loop_delay : bool
        A direct-feedthrough algebraic loop (an output that depends on an input at the
        same time, around a cycle of connections) cannot be solved by a fixed-step master:
        it is broken with a one-step delay. False (default): warn (`AlgebraicLoopWarning`)
        and list the loops in ``System.algebraic_loops``; True: accept the delay quietly.

    Raises
    ------
    SystemError
        Listing every problem found; nothing has been instantiated.
    """
    components, connections = tuple(components), tuple(connections)
    problems: list[str] = []
    names = [c.name for c in components]
    for dup in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"component name {dup!r} is used {names.count(dup)} times")
    step_size, start_time, stop_time = (_float(x) for x in (step_size, start_time, stop_time))
    if not (step_size > 0 and step_size < float("inf")):
        problems.append(f"step_size = {step_size!r} s; must be a finite number > 0")
    if algorithm not in ALGORITHMS:
        problems.append(f"algorithm = {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
    if not (stop_time > start_time):
        problems.append(f"stop_time = {stop_time!r} s must be > start_time = {start_time!r} s")
    fmus: dict[str, FMUInfo] = {}
    checked: list[Component] = []
    for comp in components:
        info, found = read_fmu_info(comp.source)
        problems.extend(f"component {comp.name!r}: {p}" for p in found)
        if info is not None:
            fmus[comp.name] = info
            values, found = _check_parameters(comp, info)
            problems.extend(found)
            checked.append(Component(comp.name, comp.source, MappingProxyType(values)))
    for path in {c.source for c in components}:
        users = [c.name for c in components if c.source == path and c.name in fmus]
        if len(users) > 1 and fmus[users[0]].once_per_process:
            problems.append(
                f"FMU {Path(path).name!r} can be instantiated only once per process, "
                f"but components {users} use it"
            )
    driven: dict[tuple[str, str], int] = {}
    for con in connections:
        problems.extend(_check_connection(con, fmus, set(names)))
        driven[con.end] = driven.get(con.end, 0) + 1
    for end, count in driven.items():
        if count > 1:
            problems.append(
                f"input {end[0]}.{end[1]} is driven by {count} connections; at most one"
            )
    if step_size > 0 and stop_time > start_time:
        problem = partial_step_problem(start_time, stop_time, step_size, fmus)
        problems.extend([problem] if problem else [])
    if problems:
        raise SystemError(name, problems)
    system = System(
        name,
        tuple(checked),
        connections,
        MappingProxyType(fmus),
        step_size,
        start_time,
        stop_time,
        algorithm,
    )
    loops = algebraic_loops(system)
    if loops and not accept_loop_delay:
        text = "; ".join(" -> ".join(loop) for loop in loops)
        message = (
            f"system {name!r}: direct-feedthrough algebraic loop(s) broken with a one-step "
            f"delay: {text} (build_system(..., accept_loop_delay=True) accepts the delay)"
        )
        log.warning("%s", message)
        warnings.warn(message, AlgebraicLoopWarning, stacklevel=2)
    return replace(system, algebraic_loops=loops)


class AlgebraicLoopWarning(UserWarning):
    """A system has a direct-feedthrough algebraic loop, broken with a one-step delay."""


def _float(value):
    """A number as float (numpy scalars included); anything else unchanged, for the message."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return value


def algebraic_loops(system: System) -> tuple[tuple[str, ...], ...]:
    """The direct-feedthrough loops of ``system``: cycles of connections in which every
    FMU passes an input to the next output at the same time (the output's declared
    dependencies, all inputs where none are declared). Each loop is listed once, as its
    ``component.variable`` ports from an output back to it."""
    edges: dict[str, list[str]] = {}
    for con in system.connections:
        out, inp = ".".join(con.start), ".".join(con.end)
        edges.setdefault(out, []).append(inp)
    for comp in system.components:
        for var in system.fmus[comp.name].variables.values():
            if var.causality != "output":
                continue
            for name in (
                var.dependencies
                if var.dependencies is not None
                else (
                    v.name
                    for v in system.fmus[comp.name].variables.values()
                    if v.causality == "input"
                )
            ):
                edges.setdefault(f"{comp.name}.{name}", []).append(f"{comp.name}.{var.name}")
    loops, seen = [], set()

    def visit(node, path, on_path):
        for nxt in edges.get(node, ()):
            if nxt in on_path:
                cycle = path[path.index(nxt) :]
                key = frozenset(cycle)
                if key not in seen:
                    seen.add(key)
                    loops.append(tuple(cycle + [nxt]))
            elif nxt not in done:
                visit(nxt, path + [nxt], on_path | {nxt})
        done.add(node)

    done: set[str] = set()
    for start in sorted(edges):
        if start not in done:
            visit(start, [start], {start})
    return tuple(loops)


def with_parameters(system: System, overrides: Mapping[str, Mapping[str, object]]) -> System:
    """``system`` with parameters and start values overridden per component (e.g. from a
    scenario), validated again: {component: {variable: value}}."""
    unknown = [name for name in overrides if name not in {c.name for c in system.components}]
    if unknown:
        raise SystemError(
            system.name, [f"parameter overrides for unknown component {n!r}" for n in unknown]
        )
    components = [
        Component(c.name, c.source, {**c.parameters, **overrides.get(c.name, {})})
        for c in system.components
    ]
    return build_system(
        system.name,
        components,
        system.connections,
        system.step_size,
        system.stop_time,
        system.start_time,
        system.algorithm,
        accept_loop_delay=True,  # warned about when the system was built
    )
