"""The scenario's ``[plant_fmu]`` section: a plant FMU of another vendor, its port map
(``[plant_fmu.ports]``, orchestrator.port_map), the kind of per-cylinder command it takes
(fmus.ports.COMMANDS) and how the balancer's sensitivity dE/du is found on it
(orchestrator.plant_sensitivity)."""

from __future__ import annotations

from dataclasses import dataclass

from fmus.ports import COMMANDS, plant_analysis_contract
from orchestrator.scenario_schema import scenario_key as _opt


@dataclass(frozen=True)
class PlantFmuSection:
    """Optional plant FMU of another vendor, with a map from contract ports to its names."""

    path: str | None = _opt(None, "file", "path to the plant .fmu (relative to the scenario)")
    ports: dict = _opt(
        {},
        "ports",
        'contract port = "vendor name" or { name, unit } or { name, scale, offset } '
        "(SI = scale x + offset); u[n], E_true[n] stand for every cylinder, {n} in the name",
    )
    analysis: dict = _opt(
        {},
        "ports",
        "more vendor outputs to record: label = { name, unit } (timeseries plant.<label>, SI)",
    )
    command: str = _opt(
        "injection_duration",
        "choice",
        "what the plant's per-cylinder input u[n] is",
        choices=tuple(COMMANDS),
    )
    nominal: tuple[float, ...] | None = _opt(
        None,
        "floats",
        "the balancer's start command, one value or one per cylinder, in the SI unit of the "
        "command (s, fraction, m); default: the vendor inputs' own start values",
    )
    command_range: tuple[float, ...] | None = _opt(
        None,
        "floats",
        "[min, max] of the command in its SI unit; default [0, 1.1] for fractions, the "
        "engine file's injector u_min_s, u_max_s for durations",
    )
    zero_fuel: float = _opt(
        0.0,
        "float",
        "command at which the fuel is zero: fuel = c (u - zero_fuel), linear (a duration's "
        "dead time, a rack's zero-delivery position)",
    )
    sensitivity: str | None = _opt(
        None,
        "file",
        "sensitivity.json of an earlier run to reuse; default: measure dE/du on the plant",
    )
    measure_step: float = _opt(
        0.1,
        "float",
        "perturbation of the measurement, a fraction of the nominal fuel [-]",
        lo=0.0,
        hi=0.5,
        lo_open=True,
    )
    measure_settle_cycles: int = _opt(
        5, "int", "cycles to settle before each measurement window", lo=1, hi=10000
    )
    measure_cycles: int = _opt(20, "int", "cycles averaged per measurement window", lo=1, hi=10000)

    def command_si_unit(self) -> str:
        """The SI unit of the balancer's u: that of the u[n] entries' unit if they give
        one the command allows, else the command's first (s for durations, 1 otherwise)."""
        from orchestrator.port_map import expand, si_unit

        allowed = COMMANDS[self.command][0]
        entry = expand(self.ports, 1).get("u[1]")
        unit = entry.get("unit") if isinstance(entry, dict) else None
        return si_unit(unit) if unit and si_unit(unit) in allowed else allowed[0]


def plant_analysis_ports(n_cyl: int) -> list[str]:
    """Names of the optional plant analysis outputs: true work per cylinder, mean power."""
    return [p.name for p in plant_analysis_contract(n_cyl)]
