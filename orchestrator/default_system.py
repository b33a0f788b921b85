"""The default system: plant -> encoders -> balancer -> plant, and port maps for other plants.

Roles and their FMUs (fmus/build.py builds ours): ``plant`` (inputs ``u[1..N]`` [s],
outputs ``flywheel_angle`` [rad], ``flywheel_speed`` [rad/s], ``generator_angle`` [rad],
``generator_speed`` [rad/s], optionally ``shaft_time`` [s]), ``encoders`` (those as inputs,
event slots out) and ``balancer`` (event slots in, ``u[1..N]`` out); docs/architecture.md
has the contract. Connections are made by name: every encoder input from the plant
output of that name (``shaft_time`` only where the plant has it), every balancer input
from the encoder output of that name, every plant input ``u[n]`` from the balancer
output ``u[n]``. Every FMU takes its inputs as values at t (FMI 2.0), so the system is
the same for every master and algorithm.

A third-party plant with its own names and units drops in through a
:class:`orchestrator.port_map.PortMap`: contract name -> the plant's variable name, and
per port an optional conversion to the contract's SI value. Units are converted on the
connections (SSP LinearTransformation): by the map's conversion where it gives one, else
from the units the FMUs declare (e.g. the plant's ``rpm`` to the encoder's ``rad/s``, the
balancer's ``s`` to the plant's ``ms``). The map may also name the plant's analysis
outputs (``E_true[n]``, ``mean_power``), which are recorded, not connected.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from fmus.ports import SHAFT_TIME_PORT, plant_analysis_contract
from models.closed_loop import DEFAULT_STEP_S
from orchestrator.cosim.ssp import write_ssp
from orchestrator.cosim.system import (
    Component,
    Connection,
    SystemError,
    build_system,
    read_fmu_info,
    unit_conversion,
)
from orchestrator.port_map import PortMap

__all__ = ["DEFAULT_STEP_S", "ROLES", "PortMap", "default_system"]

ROLES = ("plant", "encoders", "balancer")


def _unit(variable, port_map: PortMap, is_plant: bool):
    if is_plant and variable.name in port_map.units:
        return port_map.units[variable.name]
    return variable.unit


def _transformed(start, end, start_var, end_var, port_map, start_is_plant) -> Connection:
    """A connection with the port map's conversion of that contract port (SI = f x + o on
    the plant's value), else the conversion between the two variables' declared units."""
    port = end[1] if start_is_plant else start[1]
    conv = port_map.conversions.get(port)
    if conv is not None:
        if start_is_plant:
            return Connection(start, end, conv.factor, conv.offset)
        return Connection(start, end, 1.0 / conv.factor, -conv.offset / conv.factor)
    u_from = _unit(start_var, port_map, start_is_plant)
    u_to = _unit(end_var, port_map, not start_is_plant)
    factor, offset = (1.0, 0.0) if not (u_from and u_to) else unit_conversion(u_from, u_to)
    return Connection(start, end, factor, offset)


def default_system(
    fmus: Mapping[str, Path],
    stop_time: float,
    parameters=None,
    step_size: float = DEFAULT_STEP_S,
    port_map: PortMap | None = None,
    name: str = "powerbalance",
    algorithm: str = "gauss-seidel",
):
    """Build and validate the default system.

    Parameters
    ----------
    fmus : mapping
        Role (``plant``, ``encoders``, ``balancer``) -> .fmu path.
    stop_time : float
        Simulated time [s].
    parameters : mapping or None
        Role -> {variable name: value}: parameters and start values.
    step_size : float
        Communication step [s].
    port_map : PortMap, mapping or None
        Renames and unit conversions for a third-party plant (a mapping is the names).
    algorithm : {"gauss-seidel", "jacobi"}
        The algorithm this project's master runs the system with (an annotation of the
        SSP; the FMUs and their parameters do not depend on it: libcosim and other SSP
        tools run any of these systems, Jacobi).

    Raises
    ------
    SystemError
        Every problem found (also a contract port that the plant lacks).
    """
    port_map = PortMap(dict(port_map)) if isinstance(port_map, Mapping) else port_map or PortMap()
    parameters = dict(parameters or {})
    problems = [
        f"role {r!r} is unknown; roles: {', '.join(ROLES)}"
        for r in set(fmus) | set(parameters)
        if r not in ROLES
    ]
    problems += [f"role {r!r}: no FMU given" for r in ROLES if r not in fmus]
    if problems:
        raise SystemError(name, problems)
    infos = {}
    for role in ROLES:
        info, found = read_fmu_info(fmus[role])
        if info is None:
            problems += [f"{role}: {p}" for p in found]
        infos[role] = info
    if problems:
        raise SystemError(name, problems)
    plant, enc, bal = (infos[r].variables for r in ROLES)
    n_cyl = sum(1 for v in bal.values() if v.causality == "output" and v.name.startswith("u["))
    contract = (
        {v.name for v in enc.values() if v.causality == "input"}
        | {v.name for v in bal.values() if v.causality == "output"}
        | {p.name for p in plant_analysis_contract(max(n_cyl, 1))}
    )
    problems += [
        f"port map: {k!r} is not a contract port; contract ports: {', '.join(sorted(contract))}"
        for k in port_map.names
        if k not in contract
    ]
    connections = []
    for var in enc.values():
        if var.causality == "input":
            source = port_map.plant_name(var.name)
            if source not in plant and var.name == SHAFT_TIME_PORT[0] == source:
                continue  # optional: the encoders then take the shaft at t
            if source not in plant:
                problems.append(f"plant has no output {source!r} for encoders.{var.name}")
                continue
            connections.append(
                _transformed(
                    ("plant", source), ("encoders", var.name), plant[source], var, port_map, True
                )
            )
    for var in bal.values():
        if var.causality == "input":
            connections.append(Connection(("encoders", var.name), ("balancer", var.name)))
        elif var.causality == "output" and port_map.plant_name(var.name) in plant:
            target = port_map.plant_name(var.name)
            if plant[target].causality == "input":
                connections.append(
                    _transformed(
                        ("balancer", var.name),
                        ("plant", target),
                        var,
                        plant[target],
                        port_map,
                        False,
                    )
                )
    driven = {c.end[1] for c in connections if c.end[0] == "plant"}
    problems += [
        f"plant input {v.name!r} is not driven by the balancer (no port map entry?)"
        for v in plant.values()
        if v.causality == "input" and v.name not in driven
    ]
    if problems:
        raise SystemError(name, problems)
    components = [
        Component(role, Path(fmus[role]), dict(parameters.get(role, {}))) for role in ROLES
    ]
    return build_system(name, components, connections, step_size, stop_time, algorithm=algorithm)


def write_default_ssp(
    path,
    fmus,
    stop_time,
    parameters=None,
    step_size=DEFAULT_STEP_S,
    port_map=None,
    algorithm: str = "gauss-seidel",
) -> Path:
    """Build the default system and write it as an SSP 1.0 archive at ``path``."""
    return write_ssp(
        default_system(fmus, stop_time, parameters, step_size, port_map, algorithm=algorithm), path
    )
