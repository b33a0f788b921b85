"""Fixed-step co-simulation algorithms: data exchange along the connections and stepping.

The wiring keeps, per value type, one array of every connected output of every FMU;
each FMU reads its connected outputs straight into its slice of that array with the raw
``fmi2GetReal``/``fmi2GetInteger``/``fmi2GetBoolean`` and a pre-built value-reference
buffer, and its inputs are gathered from the array (``factor * value + offset`` where a
connection transforms), compared with what was last set, and set only if one changed.

Gauss-Seidel steps the FMUs one after the other in dependency order, each using its
predecessors' outputs at the end of the step; Jacobi steps all of them on the outputs
of the previous communication point (libcosim's fixed-step algorithm).

Enumeration ports are exchanged as Integer (FMI 2.0: fmi2GetInteger/fmi2SetInteger);
a String connection copies the string with fmi2GetString/fmi2SetString when it changed.
"""

from __future__ import annotations

from ctypes import POINTER, c_char_p, c_double, c_int, c_size_t, c_uint, memmove

import numpy as np

#: FMI type -> (ctypes value type, numpy dtype, FMI get function, FMI set function)
FMI_TYPES = {
    "Real": (c_double, np.float64, "fmi2GetReal", "fmi2SetReal"),
    "Integer": (c_int, np.int32, "fmi2GetInteger", "fmi2SetInteger"),
    "Boolean": (c_int, np.int32, "fmi2GetBoolean", "fmi2SetBoolean"),
}


def exchange_type(fmi_type: str) -> str:
    """The FMI_TYPES entry a variable of ``fmi_type`` is read and set as (Enumeration:
    Integer); "String" for strings, which have no entry."""
    return "Integer" if fmi_type == "Enumeration" else fmi_type


def dependency_order(system) -> list[str]:
    """Components in Gauss-Seidel order: every component after those that drive it.

    Kahn's topological sort with the system's listing order as tie-break; an algebraic
    or delayed loop (plant -> sensor -> controller -> plant) is broken at the first
    listed component of the loop, which then uses the loop's previous-step values
    (`orchestrator.cosim.system.algebraic_loops` lists the direct-feedthrough ones).
    """
    names = [c.name for c in system.components]
    drivers = {n: set() for n in names}
    for con in system.connections:
        if con.start[0] != con.end[0]:
            drivers[con.end[0]].add(con.start[0])
    order, placed = [], set()
    while len(order) < len(names):
        ready = [n for n in names if n not in placed and drivers[n] <= placed]
        chosen = ready[0] if ready else next(n for n in names if n not in placed)
        order.append(chosen)
        placed.add(chosen)
    return order


class _Ports:
    """Connected ports of one FMU of one type, with their pre-built ctypes buffers."""

    def __init__(self, slave, fmi_type, vrs, buffer):
        ctype, _, get_name, set_name = FMI_TYPES[fmi_type]
        self.slave = slave
        self.n = len(vrs)
        self.vr = (c_uint * self.n)(*vrs)
        self.buffer = buffer
        self.args = (
            slave.component_arg,
            self.vr,
            c_size_t(self.n),
            buffer.ctypes.data_as(POINTER(ctype)),
        )
        self.get = slave.bare(get_name)
        self.set = slave.bare(set_name)
        self.get_name, self.set_name = get_name, set_name

    def push(self) -> None:
        """Get the values into ``buffer`` (for outputs: their slice of the store)."""
        status = self.get(*self.args)
        if status:
            self.slave.check(status, self.get_name)


class _Gather(_Ports):
    """One get call for an FMU's connected outputs of one type and extra ones (recorded or
    watched): the connected values go on into their block of the store, the extra ones
    stay in ``buffer`` at ``position(vr)``."""

    def __init__(self, slave, fmi_type, connected, extra_vrs):
        vrs = [] if connected is None else list(connected.vr)
        self.n_connected = len(vrs)
        vrs += [vr for vr in dict.fromkeys(extra_vrs) if vr not in vrs]
        super().__init__(slave, fmi_type, vrs, np.zeros(len(vrs), dtype=FMI_TYPES[fmi_type][1]))
        self.block = None if connected is None else connected.buffer
        self.index = {vr: i for i, vr in enumerate(vrs)}

    def position(self, vr: int) -> int:
        """Where the value of ``vr`` lands in ``buffer``."""
        return self.index[vr]

    def push(self) -> None:
        super().push()
        if self.block is not None:
            self.block[:] = self.buffer[: self.n_connected]


class _Inputs(_Ports):
    """Inputs of one FMU of one type: where each comes from in the output store.

    Inputs that take consecutive store entries unchanged are set straight from the store
    (their buffer is a view of it); others are gathered and transformed into a buffer.
    """

    def __init__(self, slave, fmi_type, vrs, store, sources, factors, offsets):
        sources = np.asarray(sources, dtype=np.intp)
        identity = all(f == 1.0 for f in factors) and all(o == 0.0 for o in offsets)
        self.direct = bool(
            identity
            and sources.size
            and np.array_equal(sources, np.arange(sources[0], sources[0] + sources.size))
        )
        buffer = (
            store[sources[0] : sources[0] + sources.size]
            if self.direct
            else np.zeros(len(vrs), dtype=FMI_TYPES[fmi_type][1])
        )
        super().__init__(slave, fmi_type, vrs, buffer)
        self.store = store
        self.sources = sources
        self.factors = None if identity else np.asarray(factors, dtype=np.float64)
        self.offsets = None if identity else np.asarray(offsets, dtype=np.float64)
        self.address = self.buffer.ctypes.data
        self.last = None  # bytes of the values last set

    def pull(self, force: bool = False) -> None:
        """Gather the inputs from the store and set them if any changed (or ``force``).

        Values are compared as bytes (cheaper than numpy comparisons on a few elements).
        """
        if self.direct:
            raw = self.buffer.tobytes()
            if force or raw != self.last:
                self.last = raw
                status = self.set(*self.args)
                if status:
                    self.slave.check(status, self.set_name)
            return
        new = self.store[self.sources]
        if self.factors is not None:
            new = new * self.factors + self.offsets
        raw = new.tobytes()
        if force or raw != self.last:
            memmove(self.address, raw, len(raw))
            self.last = raw
            status = self.set(*self.args)
            if status:
                self.slave.check(status, self.set_name)


class _StringLink:
    """One String connection: the output is read and, if it changed, set to the input."""

    def __init__(self, source, src_vr: int, slave, dst_vr: int):
        self.source, self.slave = source, slave
        self.get = source.raw("fmi2GetString")
        self.set = slave.raw("fmi2SetString")
        self.src_vr, self.dst_vr = (c_uint * 1)(src_vr), (c_uint * 1)(dst_vr)
        self.value = (c_char_p * 1)()
        self.last = None

    def pull(self, force: bool = False) -> None:
        """Copy the string if it changed (or ``force``)."""
        status = self.get(self.source.component, self.src_vr, 1, self.value)
        if status:
            self.source.check(status, "fmi2GetString")
        text = self.value[0] or b""
        if force or text != self.last:
            self.last = text
            status = self.set(self.slave.component, self.dst_vr, 1, (c_char_p * 1)(text))
            if status:
                self.slave.check(status, "fmi2SetString")


class Wiring:
    """The connections of a system as buffers between running FMUs.

    Parameters
    ----------
    system : orchestrator.cosim.system.System
    slaves : dict
        Component name -> running slave (`orchestrator.cosim.execution.Slave`), instantiated.
    """

    def __init__(self, system, slaves):
        outputs: dict[str, list[tuple[str, int]]] = {t: [] for t in FMI_TYPES}
        for con in system.connections:
            var = system.variable(*con.start)
            kind = exchange_type(var.type)
            key = (con.start[0], var.value_reference)
            if kind in outputs and key not in outputs[kind]:
                outputs[kind].append(key)
        for kind in outputs:  # contiguous block per FMU
            outputs[kind].sort(key=lambda key: [c.name for c in system.components].index(key[0]))
        self.stores = {t: np.zeros(len(keys), dtype=FMI_TYPES[t][1]) for t, keys in outputs.items()}
        index = {(t,) + key: i for t, keys in outputs.items() for i, key in enumerate(keys)}
        self.outputs = {name: [] for name in slaves}
        self.inputs = {name: [] for name in slaves}
        for name, slave in slaves.items():
            for kind, keys in outputs.items():
                pos = [i for i, key in enumerate(keys) if key[0] == name]
                if pos:
                    block = self.stores[kind][pos[0] : pos[-1] + 1]
                    self.outputs[name].append(_Ports(slave, kind, [keys[i][1] for i in pos], block))
            by_type: dict[str, list] = {}
            for con in system.connections:
                if con.end[0] != name:
                    continue
                src, dst = system.variable(*con.start), system.variable(*con.end)
                kind = exchange_type(src.type)
                if kind == "String":
                    self.inputs[name].append(
                        _StringLink(
                            slaves[con.start[0]], src.value_reference, slave, dst.value_reference
                        )
                    )
                    continue
                by_type.setdefault(kind, []).append(
                    (
                        dst.value_reference,
                        index[(kind, con.start[0], src.value_reference)],
                        con.factor,
                        con.offset,
                    )
                )
            for kind, rows in by_type.items():
                vrs, sources, factors, offsets = zip(*rows)
                self.inputs[name].append(
                    _Inputs(slave, kind, vrs, self.stores[kind], sources, factors, offsets)
                )

    def pull(self, name: str, force: bool = False) -> None:
        """Set the connected inputs of component ``name`` that changed."""
        for ports in self.inputs[name]:
            ports.pull(force)

    def push(self, name: str) -> None:
        """Get the connected outputs of component ``name`` into the store."""
        for ports in self.outputs[name]:
            ports.push()

    def plan(self, order, slaves, reads=None) -> list[tuple]:
        """Per component in ``order``: (input pulls, do_step, output pushes), bound once.

        ``reads``: component -> the `_Gather` objects that replace its output pushes (to
        read recorded or watched outputs in the same calls as the connected ones).
        """
        reads = reads or {}
        return [
            (
                tuple(p.pull for p in self.inputs[name]),
                slaves[name].do_step,
                tuple(p.push for p in reads.get(name, self.outputs[name])),
            )
            for name in order
        ]

    def gathers(self, slaves, extra) -> dict[str, list[_Gather]]:
        """Per component with extra outputs to read, its output reads: per type a `_Gather`
        of its connected outputs of that type and the extra ones (the plain connected ports
        for a type without extra ones).

        ``extra``: (component, FMI type) -> value references to read besides the connected.
        """
        out = {}
        for name in {comp for comp, _ in extra}:
            connected = {p.get_name: p for p in self.outputs[name]}
            kinds = [k for k in FMI_TYPES if FMI_TYPES[k][2] in connected or (name, k) in extra]
            out[name] = [
                _Gather(slaves[name], k, connected.get(FMI_TYPES[k][2]), extra[name, k])
                if (name, k) in extra
                else connected[FMI_TYPES[k][2]]
                for k in kinds
            ]
        return out

    def probed(self, system, slaves, order, variables):
        """The step plan (`plan`) that also gets ``variables`` in each FMU's get call of
        their type, and their probes: (component, variable) -> (`_Gather`, position in its
        buffer, FMI type); String variables have none."""
        found, extra = [], {}
        for comp, name in variables:
            var = system.variable(comp, name)
            if exchange_type(var.type) in FMI_TYPES:
                found.append((comp, name, var))
                extra.setdefault((comp, exchange_type(var.type)), []).append(var.value_reference)
        reads = self.gathers(slaves, extra)
        probes = {}
        for comp, name, var in found:
            get_name = FMI_TYPES[exchange_type(var.type)][2]
            gather = next(g for g in reads[comp] if g.get_name == get_name)
            probes[comp, name] = (gather, gather.position(var.value_reference), var.type)
        return self.plan(order, slaves, reads), probes


class GaussSeidel:
    """Fixed-step Gauss-Seidel: set inputs, step, get outputs, one FMU after the other."""

    name = "gauss-seidel"

    def __init__(self, order: list[str]):
        self.order = list(order)

    def step(self, plan, t: float, h: float) -> None:
        """Advance every FMU from ``t`` to ``t + h`` [s]; ``plan`` from `Wiring.plan`."""
        for pulls, do_step, pushes in plan:
            for pull in pulls:
                pull()
            do_step(t, h)
            for push in pushes:
                push()


class Jacobi:
    """Fixed-step Jacobi: every FMU steps on the outputs of the previous communication point."""

    name = "jacobi"

    def __init__(self, order: list[str]):
        self.order = list(order)

    def step(self, plan, t: float, h: float) -> None:
        """Advance every FMU from ``t`` to ``t + h`` [s]; ``plan`` from `Wiring.plan`."""
        for pulls, _, _ in plan:
            for pull in pulls:
                pull()
        for _, do_step, _ in plan:
            do_step(t, h)
        for _, _, pushes in plan:
            for push in pushes:
                push()


ALGORITHMS = {cls.name: cls for cls in (GaussSeidel, Jacobi)}


def initialize(wiring: Wiring, order: list[str]) -> None:
    """Propagate outputs to inputs in initialisation mode.

    Every output is read first, then ``len(order)`` sweeps in dependency order set the
    inputs and read the outputs again, so that a value passes through a chain of as many
    FMUs; every input is set at least once.
    """
    for name in order:
        wiring.push(name)
    for sweep in range(len(order)):
        for name in order:
            wiring.pull(name, force=sweep == 0)
            wiring.push(name)
