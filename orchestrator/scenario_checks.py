"""Scenario checks that need several keys, the engine data or the files they name (the
engine TOML, a vendor plant FMU and its ports); each problem with its key path."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from models.errors import ModelError
from orchestrator.run_progress import stop_time_s
from orchestrator.scenario_limits import check_injection, check_limits
from orchestrator.scenario_plant_fmu import PlantFmuSection, plant_analysis_ports
from orchestrator.scenario_schema import did_you_mean
from orchestrator.scenario_sections import FaultsSection, Scenario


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
    for key in ("gain", "offset_kg") if sections["plant_fmu"].path is None else ():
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
    if encoder is not None:
        _check_engine_settings(controller, engine, encoder, problems)
    _check_plant_fmu(sections["plant_fmu"], n, problems)
    _check_faults(sections["faults"], n, problems)


#: models.engine_settings.SettingProblem.setting -> the scenario key that sets it
_SETTING_KEYS = {"cutoff_order": "controller.cutoff_order", "orders": "controller.orders"}


def _check_engine_settings(controller, engine, encoder, problems: list[str]) -> None:
    """The estimator settings against the engine's cylinder count, ignition order and first
    crankshaft mode (models.engine_settings.settings_problems), before any step."""
    from models.engine_settings import estimator_for_engine, settings_problems

    cutoff = {} if controller.cutoff_order is None else {"cutoff_order": controller.cutoff_order}
    derived = "" if cutoff else " (derived from the engine)"
    try:
        estimator = estimator_for_engine(engine, encoder, **cutoff)
    except ModelError as exc:
        problems.append(f"controller.{exc}{derived}")
        return
    for p in settings_problems(engine, estimator_config=estimator):
        key = _SETTING_KEYS.get(p.setting, p.setting)
        problems.append(
            f"{key}: {p.value!r}{derived if key == 'controller.cutoff_order' else ''} does not "
            f"fit engine {engine.name}; allowed: {p.allowed}"
        )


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
    from fmus.ports import (  # lazy: CLI start-up
        SHAFT_TIME_PORT,
        plant_analysis_contract,
        plant_contract,
    )

    contract = plant_contract(n_cyl, plant.command_si_unit())
    analysis = plant_analysis_contract(n_cyl)
    names = [p.name for p in contract] + [SHAFT_TIME_PORT[0]]
    names += plant_analysis_ports(n_cyl) + ["u[n]", "E_true[n]"]
    for port in plant.ports:
        if port not in names:
            problems.append(
                f"plant_fmu.ports.{port}: not a plant port of the contract{did_you_mean(port, names)}"
            )
    for key, allowed in (("nominal", (1, n_cyl)), ("command_range", (2,))):
        values = getattr(plant, key)
        if values is not None and len(values) not in allowed:
            problems.append(
                f"plant_fmu.{key}: has {len(values)} values; expected "
                + (f"1 or {n_cyl} (engine cylinders)" if key == "nominal" else "2, [min, max]")
            )
    if plant.command_range is not None and len(plant.command_range) == 2:
        lo, hi = plant.command_range
        if not lo < hi:
            problems.append(
                f"plant_fmu.command_range: must be [min, max] with min < max, got {[lo, hi]}"
            )
    if plant.path is None:
        for key in ("ports", "analysis", "nominal", "command_range", "sensitivity"):
            if getattr(plant, key):
                problems.append(f"plant_fmu.{key}: given without plant_fmu.path")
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
    problems += [
        f"plant_fmu: {p}" for p in port_problems(plant, n_cyl, variables, contract, analysis)
    ]


def port_problems(plant: PlantFmuSection, n_cyl: int, variables, contract, analysis) -> list[str]:
    """Problems of a vendor FMU's variables against the contract through the scenario's port
    map: each contract port (and each mapped analysis port) present with the right causality
    and type, and a unit conversion that the map or the declared unit gives (the two agreeing)."""
    from fmus.ports import Port, check_ports
    from orchestrator.port_map import port_map_of, resolve_conversion

    port_map = port_map_of(plant.ports, n_cyl)
    mapped_analysis = [p for p in analysis if p.name in port_map.names]
    extra = port_map_of(plant.analysis, n_cyl)
    wanted = contract + mapped_analysis
    wanted += [Port(label, "Real", "output", "") for label in extra.names]
    names = {**port_map.names, **extra.names}
    unitless = [dataclasses.replace(p, unit="") for p in wanted]
    problems = [p for p in check_ports(unitless, variables, names) if not p.startswith("port_map:")]
    by_name = {v.name: v for v in variables}
    for port in contract + mapped_analysis:
        v = by_name.get(port_map.plant_name(port.name))
        if v is None:
            continue
        conversion, problem = resolve_conversion(port, v, port_map)
        if problem:
            problems.append(f"ports.{problem}")
        elif conversion is None and port.name in port_map.names:
            problems.append(
                f"ports.{port.name} (mapped to {v.name}): the FMU declares no unit and the map "
                f'gives none; write {{ name = "{v.name}", unit = "..." }} (unit = '
                f'"{port.unit or "1"}" if it is SI already) or scale and offset'
            )
    return problems
