"""A vendor plant FMU as the run sees it: its port map with every conversion resolved, the
balancer's start command and range (the plant's own, or the scenario's), and the plant run
alone in the generic master, commanded and read in the contract's SI units (for the
sensitivity measurement and `powerbalance validate`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fmus.ports import ANGLE_SPEED_PORTS, plant_analysis_contract, plant_contract
from orchestrator.cosim.execution import Execution
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.system import Component, build_system, read_fmu_info
from orchestrator.errors import InputError
from orchestrator.port_map import Conversion, PortMap, port_map_of, resolve_conversion

SHAFT_PORTS = tuple(name for name, _, _ in ANGLE_SPEED_PORTS)
#: default command range [min, max] in SI of a command that is a fraction
FRACTION_RANGE = (0.0, 1.1)


@dataclass(frozen=True)
class VendorPlant:
    """A vendor plant of a scenario, resolved against its FMU.

    port_map : names and a conversion (vendor -> contract SI) for every contract port and
        every mapped analysis port (identity where neither map nor FMU gives a unit).
    command, command_unit : kind of u (fmus.ports.COMMANDS) and the SI unit of the balancer's u.
    u0 : the balancer's start command per cylinder [command_unit].
    u_range : (min, max) the balancer may command [command_unit].
    zero_fuel : command at zero fuel [command_unit] (fuel = c (u - zero_fuel)).
    analysis : mapped analysis ports (E_true[n], mean_power) -> Conversion.
    extra : label -> (vendor name, Conversion), the scenario's [plant_fmu.analysis].
    """

    path: Path
    n_cyl: int
    port_map: PortMap
    command: str
    command_unit: str
    u0: np.ndarray
    u_range: tuple[float, float]
    zero_fuel: float
    analysis: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def vendor(self, port: str) -> str:
        return self.port_map.plant_name(port)

    @property
    def recorded(self) -> list[tuple[str, str]]:
        """(plant, vendor name) of the analysis outputs and extra outputs to record."""
        names = [self.vendor(p) for p in self.analysis] + [n for n, _ in self.extra.values()]
        return [("plant", n) for n in names]


def vendor_plant(plant_fmu, engine, duration_range_s=None) -> VendorPlant:
    """Resolve a scenario's [plant_fmu] section against its FMU for `engine`.

    Raises InputError naming the key when the map does not fit the FMU or the start command
    is missing or out of range. `duration_range_s`: the default range of a duration.
    """
    from orchestrator.scenario_checks import port_problems  # the scenario's own checks

    n = engine.n_cyl
    info, unusable = read_fmu_info(Path(plant_fmu.path))
    if info is None:
        raise InputError("plant_fmu.path: " + "; ".join(unusable))
    variables = list(info.variables.values())
    unit = plant_fmu.command_si_unit()
    contract = plant_contract(n, unit)
    analysis = plant_analysis_contract(n)
    problems = port_problems(plant_fmu, n, variables, contract, analysis)
    if problems:
        raise InputError("plant_fmu: " + "; ".join(problems))
    named = port_map_of(plant_fmu.ports, n)
    conversions, kept = {}, {}
    for port in contract + [p for p in analysis if p.name in named.names]:
        conv, _ = resolve_conversion(port, info.variables[named.plant_name(port.name)], named)
        conversions[port.name] = conv or Conversion()
        if port.causality == "output" and port.name not in SHAFT_PORTS:
            kept[port.name] = conversions[port.name]
    extra_map = port_map_of(plant_fmu.analysis, n)
    extra = {
        label: (name, extra_map.conversions.get(label, Conversion()))
        for label, name in extra_map.names.items()
    }
    pm = PortMap(dict(named.names), conversions=conversions)
    u_conv = conversions["u[1]"]
    if plant_fmu.nominal is not None:
        u0 = np.broadcast_to(np.asarray(plant_fmu.nominal, float), (n,)).copy()
        where = "plant_fmu.nominal"
    else:
        starts = [info.variables[pm.plant_name(f"u[{i}]")].start for i in range(1, n + 1)]
        if any(s is None for s in starts):
            raise InputError(
                f"plant_fmu.nominal: the vendor inputs {pm.plant_name('u[1]')} .. have no start "
                "value in the FMU; give the nominal command (SI of the command)"
            )
        u0 = np.array(
            [float(conversions[f"u[{i}]"].to_si(float(s))) for i, s in enumerate(starts, 1)]
        )
        where = "the vendor inputs' start values"
    if plant_fmu.command_range is not None:
        lo, hi = plant_fmu.command_range
    elif plant_fmu.command == "injection_duration" and duration_range_s is not None:
        lo, hi = duration_range_s
    elif unit == "1":
        lo, hi = FRACTION_RANGE
    else:
        lo, hi = plant_fmu.zero_fuel, plant_fmu.zero_fuel + 2.0 * (u0.max() - plant_fmu.zero_fuel)
    if np.any(u0 <= plant_fmu.zero_fuel) or np.any(u0 < lo) or np.any(u0 > hi):
        raise InputError(
            f"plant_fmu.nominal: the start command from {where}, {u0.tolist()} "
            f"[{unit}] (u[n] {u_conv.unit or 'scaled'} -> {unit}), must lie in the command "
            f"range [{lo:g}, {hi:g}] and above zero_fuel = {plant_fmu.zero_fuel:g}"
        )
    return VendorPlant(
        Path(plant_fmu.path),
        n,
        pm,
        plant_fmu.command,
        unit,
        u0,
        (float(lo), float(hi)),
        float(plant_fmu.zero_fuel),
        kept,
        extra,
    )


class PlantAlone:
    """The vendor plant FMU alone in the generic master (orchestrator.cosim), commanded in
    SI (`command`) and recorded every step; `shaft` gives the contract outputs in SI."""

    def __init__(self, plant: VendorPlant, step_s: float, stop_s: float):
        self.plant, self.h = plant, step_s
        self.system = build_system(
            "plant-alone", [Component("plant", plant.path)], [], step_s, stop_s, algorithm="jacobi"
        )
        self._shaft = [plant.vendor(p) for p in SHAFT_PORTS]
        self._work = [plant.vendor(p) for p in plant.analysis if p.startswith("E_true[")]
        names = self._shaft + self._work
        self.ex = Execution(self.system, "jacobi", Recorder([("plant", v) for v in names]))
        self._inputs = [
            (
                self.system.variable("plant", plant.vendor(f"u[{i}]")),
                plant.port_map.conversions[f"u[{i}]"],
            )
            for i in range(1, plant.n_cyl + 1)
        ]

    def __enter__(self):
        self.ex.initialize()
        return self

    def __exit__(self, *exc):
        if self.ex.state == "running":
            self.ex.terminate()

    def command(self, u_si) -> None:
        """Set every cylinder's input to the command `u_si` (N,) [SI of the command]."""
        slave = self.ex.slaves["plant"]
        for (var, conv), u in zip(self._inputs, np.asarray(u_si, float)):
            slave.set_value(var, float(conv.from_si(u)))

    def run(self, seconds: float) -> None:
        self.ex.step(max(1, round(seconds / self.h)))

    @property
    def time(self) -> float:
        return self.ex.time

    def shaft(self):
        """(t, phi_f, w_f, phi_g, w_g, E_true or None): every recorded step, contract SI."""
        data = self.ex.result()
        conv = self.plant.port_map.conversions
        cols = [conv[p].to_si(data[f"plant.{v}"]) for p, v in zip(SHAFT_PORTS, self._shaft)]
        work = None
        if len(self._work) == self.plant.n_cyl:
            work = np.column_stack(
                [
                    conv[f"E_true[{i}]"].to_si(data[f"plant.{v}"])
                    for i, v in enumerate(self._work, 1)
                ]
            )
        return (data["time"], *cols, work)
