"""Port maps of a vendor plant: contract port -> the plant's variable, with a unit conversion.

A scenario's ``[plant_fmu.ports]`` entry is either the vendor variable's name (units from
its modelDescription, if it declares any) or a table::

    flywheel_speed = { name = "FW_speed_rpm", unit = "rpm" }
    "u[n]"         = { name = "fuel_index_{n}", unit = "fraction" }   # one line for u[1..N]
    "E_true[n]"    = { name = "cyl_work_kJ_{n}", scale = 1000.0 }     # SI = scale x + offset

A key ``prefix[n]`` stands for ``prefix[1]`` .. ``prefix[N]`` (``{n}`` in the name is the
cylinder number). The conversion (``unit`` or ``scale``/``offset``) gives the contract's SI
value from the vendor's, SI = scale * vendor + offset, and is applied whether or not the
vendor FMU declares units; a declared unit that contradicts it is an error. The converted
connections are SSP LinearTransformations in system.ssp (orchestrator.cosim.ssp), so that
libcosim runs the same file.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from orchestrator.cosim.system import UNITS

#: units a port map may name: the master's (orchestrator.cosim.system.UNITS) and fractions,
#: per cent and lengths; name -> (SI unit, factor, offset), SI = factor * x + offset
MAP_UNITS = {
    **UNITS,
    "fraction": ("1", 1.0, 0.0),
    "%": ("1", 0.01, 0.0),
    "m": ("m", 1.0, 0.0),
    "mm": ("m", 1e-3, 0.0),
}

_TEMPLATE = re.compile(r"^(\w+)\[n\]$")
_ENTRY_KEYS = ("name", "unit", "scale", "offset")


@dataclass(frozen=True)
class Conversion:
    """SI = factor * vendor + offset; `unit` is the vendor unit it came from ("" = scale)."""

    factor: float = 1.0
    offset: float = 0.0
    unit: str = ""

    def to_si(self, vendor):
        return self.factor * np.asarray(vendor, dtype=float) + self.offset

    def from_si(self, si):
        return (np.asarray(si, dtype=float) - self.offset) / self.factor

    def same_as(self, other: Conversion) -> bool:
        return math.isclose(self.factor, other.factor, rel_tol=1e-12) and math.isclose(
            self.offset, other.offset, rel_tol=1e-12, abs_tol=1e-12 * abs(other.factor)
        )


@dataclass(frozen=True)
class PortMap:
    """Rename a plant's ports to the contract's and convert their units.

    names : contract port (``u[1]``, ``flywheel_speed``, ``E_true[1]``) -> the plant's
        variable name. Ports not named keep their contract name.
    units : the plant's variable name -> its unit, for plants whose modelDescription
        declares none (declared units are used otherwise).
    conversions : contract port -> `Conversion` from the plant's value to the contract's
        SI value; overrides ``units`` and the declared units.
    """

    names: Mapping[str, str] = field(default_factory=dict)
    units: Mapping[str, str] = field(default_factory=dict)
    conversions: Mapping[str, Conversion] = field(default_factory=dict)

    def plant_name(self, contract_name: str) -> str:
        """The plant's name of a contract port."""
        return self.names.get(contract_name, contract_name)


def si_unit(unit: str) -> str | None:
    """The SI unit a port-map unit converts to (None if unknown)."""
    return MAP_UNITS[unit][0] if unit in MAP_UNITS else None


def unit_conversion(unit: str) -> Conversion:
    """The conversion of a vendor unit to its SI unit (KeyError if unknown)."""
    _, factor, offset = MAP_UNITS[unit]
    return Conversion(factor, offset, unit)


def check_entry(path: str, value, problems: list[str]):
    """One ``[plant_fmu.ports]`` value checked: a name, or a table of name and unit or
    scale/offset; the value (str or dict) or None if bad (problems appended)."""
    bad = len(problems)
    if isinstance(value, str):
        if not value:
            problems.append(f"{path}: must be a variable name, got ''")
        return value if len(problems) == bad else None
    if not isinstance(value, dict):
        problems.append(
            f'{path}: must be "vendor name" or {{ name = "...", unit = "..." }} or '
            f'{{ name = "...", scale = ..., offset = ... }}, got {value!r} ({type(value).__name__})'
        )
        return None
    for key in value:
        if key not in _ENTRY_KEYS:
            problems.append(f"{path}.{key}: unknown key; allowed: {', '.join(_ENTRY_KEYS)}")
    name = value.get("name")
    if not isinstance(name, str) or not name:
        problems.append(f"{path}.name: must be the vendor variable's name, got {name!r}")
    unit = value.get("unit")
    if unit is not None and unit not in MAP_UNITS:
        problems.append(f"{path}.unit: unknown unit {unit!r}; known: {', '.join(MAP_UNITS)}")
    for key in ("scale", "offset"):
        v = value.get(key)
        if v is not None and not (
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        ):
            problems.append(f"{path}.{key}: must be a finite number, got {v!r}")
    if value.get("scale") == 0:
        problems.append(f"{path}.scale: must not be 0")
    if unit is not None and ("scale" in value or "offset" in value):
        problems.append(f"{path}: give either unit or scale and offset, not both")
    return value if len(problems) == bad else None


def expand(ports: Mapping[str, object], n_cyl: int) -> dict[str, object]:
    """The entries with every ``prefix[n]`` key expanded to ``prefix[1..N]`` (``{n}`` in
    the name replaced by the cylinder number); explicit keys win over a template."""
    out: dict[str, object] = {}
    for key, value in ports.items():
        m = _TEMPLATE.match(key)
        if not m:
            continue
        for i in range(1, n_cyl + 1):
            if isinstance(value, str):
                out[f"{m.group(1)}[{i}]"] = value.replace("{n}", str(i))
            else:
                out[f"{m.group(1)}[{i}]"] = {**value, "name": value["name"].replace("{n}", str(i))}
    out.update({k: v for k, v in ports.items() if not _TEMPLATE.match(k)})
    return out


def entry_name(value) -> str:
    return value if isinstance(value, str) else value["name"]


def entry_conversion(value) -> Conversion | None:
    """The conversion an entry writes (None: names only, the declared unit decides)."""
    if isinstance(value, str):
        return None
    if "unit" in value:
        return unit_conversion(value["unit"])
    if "scale" in value or "offset" in value:
        return Conversion(float(value.get("scale", 1.0)), float(value.get("offset", 0.0)))
    return None


def port_map_of(ports: Mapping[str, object], n_cyl: int) -> PortMap:
    """The PortMap of a scenario's ``[plant_fmu.ports]`` for an N-cylinder engine."""
    entries = expand(ports, n_cyl)
    conversions = {k: c for k, v in entries.items() if (c := entry_conversion(v)) is not None}
    return PortMap({k: entry_name(v) for k, v in entries.items()}, conversions=conversions)


def resolve_conversion(port, variable, port_map: PortMap) -> tuple[Conversion | None, str]:
    """(conversion vendor -> contract SI, problem or ""), for contract `port` (fmus.ports.Port)
    and the vendor's `variable` (with ``name`` and ``unit``): from the map if it gives one
    (then a declared unit must agree), else from the declared unit (or ``port_map.units``),
    else None (nothing says what unit the vendor uses)."""
    declared = getattr(variable, "unit", None) or port_map.units.get(variable.name) or ""
    mapped = port_map.conversions.get(port.name)
    label = f"{port.name} (mapped to {variable.name})"
    if mapped is not None:
        if mapped.unit and si_unit(mapped.unit) != port.unit:
            return None, (
                f"{label}: unit {mapped.unit!r} measures {si_unit(mapped.unit)!r}; "
                f"expected a unit of {port.unit!r}"
            )
        if declared:
            if declared not in MAP_UNITS:
                return None, f"{label}: declares unit {declared!r}, unknown to the port map"
            if not unit_conversion(declared).same_as(mapped):
                given = mapped.unit or f"scale {mapped.factor:g}, offset {mapped.offset:g}"
                return (
                    None,
                    f"{label}: declares unit {declared!r}, which contradicts the map's {given}",
                )
        return mapped, ""
    if declared:
        if si_unit(declared) != port.unit:
            return None, f"{label}: declares unit {declared!r}; expected a unit of {port.unit!r}"

        return unit_conversion(declared), ""
    return None, ""


def add_columns(data: np.ndarray, columns) -> np.ndarray:
    """A recording with more columns: ``columns`` new name -> (recorded column, Conversion),
    each the recorded one converted (a vendor's analysis output in the contract's SI); a
    new name that is the recorded one replaces it."""
    values = [(new, conv.to_si(data[old])) for new, (old, conv) in columns.items()]
    if not values:
        return data
    extra = [(n, "f8") for n, _ in values if n not in data.dtype.names]
    out = np.empty(len(data), dtype=data.dtype.descr + extra)
    for n in data.dtype.names:
        out[n] = data[n]
    for n, v in values:  # a vendor output of the contract's own name is converted in place
        out[n] = v
    return out
