"""Scenario checks that need several keys, the engine data or the files they name (the
engine TOML, a vendor plant FMU and its ports); each problem with its key path."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from models.errors import ModelError
from orchestrator.errors import InputError
from orchestrator.run_progress import stop_time_s
from orchestrator.scenario_limits import check_injection, check_limits
from orchestrator.scenario_schema import did_you_mean
from orchestrator.scenario_sections import (
    FaultsSection,
    PlantFmuSection,
    Scenario,
    plant_analysis_ports,
)


def check_injector_mode(table, problems: list[str]) -> None:
    if not isinstance(table, dict):
        return
    if "gain" in table and ("spread" in table or "seed" in table):
        problems.append(
            "injectors: set either gain (explicit) or spread and seed (random), not both"
        )
    elif "seed" in table and "spread" not in table:
        problems.append("injectors.seed: has no effect without injectors.spread")


def check_cross(sections: dict, problems: list[str]) -> None:
    """Checks that need several keys or the engine data (only when each key is valid)."""

    sensors, cosim = sections["sensors"], sections["cosim"]
    try:
        encoder = sensors.encoder_config()
    except ModelError as exc:
        problems.append(f"sensors.{exc}")
        encoder = None
    steps = cosim.record_interval_s / cosim.step_s
    if steps < 1 - 1e-9:
        problems.append(
            f"cosim.record_interval_s: must be >= cosim.step_s = {cosim.step_s}, "
            f"got {cosim.record_interval_s}"
        )
    elif abs(steps - round(steps)) > 1e-9 * steps:
        problems.append(
            f"cosim.record_interval_s: must be a whole multiple of cosim.step_s = "
            f"{cosim.step_s}, got {cosim.record_interval_s} ({steps:.6g} steps)"
        )
    try:
        engine = sections["engine"].engine_data()
    except ModelError as exc:
        problems.append(f"engine.data: {exc}")
        return
    if encoder is not None:
        try:
            encoder.check_timer(engine.omega_rad_s)
        except ModelError as exc:
            problems.append(f"sensors.{exc}")
    scenario = Scenario(**sections)
    check_limits(sections, engine, encoder, stop_time_s(scenario, engine.cycle_s), problems)
    check_injection(sections, engine, problems)
    n = engine.n_cyl
    inj = sections["injectors"]
    for key in ("gain", "offset_kg"):
        values = getattr(inj, key)
        if values is not None and len(values) != n:
            problems.append(
                f"injectors.{key}: has {len(values)} values; engine {engine.name} has {n} cylinders"
            )
    controller = sections["controller"]
    for i, o in enumerate(controller.orders or ()):
        if abs(2 * o - round(2 * o)) > 1e-9 or o >= n / 2:
            problems.append(
                f"controller.orders[{i}]: must be a multiple of 0.5 below the "
                f"ignition order {n / 2:g}, got {o:g}"
            )
    _check_plant_fmu(sections["plant_fmu"], n, problems)
    _check_faults(sections["faults"], n, problems)


def _check_faults(faults: FaultsSection, n_cyl: int, problems: list[str]) -> None:
    if faults.cylinder > n_cyl:
        problems.append(
            f"faults.cylinder: must be 0 (none) or a cylinder 1..{n_cyl}, got {faults.cylinder}"
        )
    for start, end in (("start_s", "end_s"), ("sensor_start_s", "sensor_end_s")):
        if getattr(faults, end) is not None and getattr(faults, end) <= getattr(faults, start):
            problems.append(
                f"faults.{end}: must be after faults.{start} = "
                f"{getattr(faults, start):g} s, got {getattr(faults, end):g}"
            )


def _check_plant_fmu(plant: PlantFmuSection, n_cyl: int, problems: list[str]) -> None:
    from fmus.ports import check_ports, plant_contract  # lazy: the CLI imports this at start-up

    contract = [p.name for p in plant_contract(n_cyl)] + plant_analysis_ports(n_cyl)
    for port in plant.ports:
        if port not in contract:
            problems.append(
                f"plant_fmu.ports.{port}: not a plant port of the contract"
                f"{did_you_mean(port, contract)}"
            )
    if plant.path is None:
        if plant.ports:
            problems.append("plant_fmu.ports: given without plant_fmu.path")
        return
    from fmpy import read_model_description  # fmpy and the master: ~80 ms, only with plant_fmu.path

    from orchestrator.cosim.system import read_fmu_info
    from orchestrator.fmu_archive import archive_problems

    unsafe = archive_problems(plant.path)  # entries leaving the unpack folder, a wrong .so
    if unsafe:
        problems += [f"plant_fmu.path: {p}" for p in unsafe]
        return
    info, unusable = read_fmu_info(Path(plant.path))  # not a zip, not FMI 2.0 CS, no binary
    if info is None:
        problems += [f"plant_fmu.path: {p}" for p in unusable]
        return
    try:
        variables = read_model_description(plant.path).modelVariables
    except Exception as exc:  # fmpy raises several types for a broken archive
        problems.append(f"plant_fmu.path: not a readable FMU ({exc})")
        return
    required = {k: v for k, v in plant.ports.items() if k in contract}
    unitless = [dataclasses.replace(p, unit="") for p in plant_contract(n_cyl)]
    problems += [
        f"plant_fmu: {p}"
        for p in check_ports(unitless, variables, required)
        if not p.startswith("port_map:")
    ]
    # units are converted on the connections: they need only measure the same quantity
    from orchestrator.cosim.system import unit_conversion  # as read_fmu_info above

    by_name = {v.name: v for v in variables}
    for port in plant_contract(n_cyl):
        v = by_name.get(required.get(port.name, port.name))
        if v is not None and v.unit:
            try:
                unit_conversion(v.unit, port.unit)
            except InputError as exc:
                problems.append(f"plant_fmu.ports.{port.name}: {v.name!r} [{v.unit}]: {exc}")
