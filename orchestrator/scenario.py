"""Scenarios: what one `powerbalance run` simulates, as frozen dataclasses built from TOML.

The built-in defaults are the paper's case (section 5.1: the W7L32 at 50 % load, four
balancing iterations of the diagonal controller, eq. (17), from an initial unbalance of 3 to
6 % of E_bar). A scenario file sets only what differs from them. One loader,
:func:`load_scenario`, validates everything before anything runs and reports every problem
at once, each with its key path (``controller.mu: must be in (0, 2), got 2.5``), as an
:class:`~orchestrator.errors.InputError`.

File layout (every key optional)::

    name = "paper"              # default: the file name without .toml
    description = "..."
    [engine]      data, load, speed_rpm, crankshaft_stiffness_factor
    [injectors]   gain, offset_kg            (explicit, per cylinder 1..N)
                  spread, seed               (or seeded zero-mean random gains, std spread)
    [sensors]     ideal, holes, every, timer_hz, timer_error_ppm, generator_pulses,
                  downsample, jitter_s, mark_error_rms_rad, seed
    [controller]  method, estimate, mu, settle_cycles, average_cycles, iterations,
                  cutoff_order, orders
    [cosim]       step_s, algorithm, record_interval_s
    [plant_fmu]   path, command, nominal, command_range, zero_fuel, sensitivity,
                  measure_step, measure_settle_cycles, measure_cycles
                  (orchestrator.scenario_plant_fmu; docs/bring-your-own-plant.md)
    [plant_fmu.ports]     contract port = "vendor name" | { name, unit } | { name, scale, offset }
    [plant_fmu.analysis]  label = { name, unit }      (more vendor outputs to record)
    [faults]      checks, cylinder, factor, drift_per_s, start_s, end_s, load_step_s,
                  load_step, sensor, sensor_start_s, sensor_end_s, sensor_every, sensor_noise_s
                  (models.faults, models.data_quality; in every master)
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from models.file_names import exists, is_file, name_problem
from orchestrator.errors import InputError
from orchestrator.scenario_checks import check_cross, check_injector_mode
from orchestrator.scenario_schema import build_section, did_you_mean, show_value
from orchestrator.scenario_sections import (
    ALGORITHMS,
    METHODS,
    PAPER_INJECTOR_GAIN,
    SECTIONS,
    TOP_KEYS,
    ControllerSection,
    CosimSection,
    EngineSection,
    FaultsSection,
    InjectorSection,
    PlantFmuSection,
    Scenario,
    SensorSection,
)
from orchestrator.scenario_toml import describe, scenario_to_toml

__all__ = [
    "ALGORITHMS",
    "METHODS",
    "PAPER_INJECTOR_GAIN",
    "SCENARIO_DIR",
    "SECTIONS",
    "ControllerSection",
    "CosimSection",
    "EngineSection",
    "FaultsSection",
    "InjectorSection",
    "PlantFmuSection",
    "Scenario",
    "SensorSection",
    "describe",
    "list_scenarios",
    "load_scenario",
    "read_toml",
    "resolve_scenario_path",
    "scenario_from_dict",
    "scenario_names",
    "scenario_to_toml",
]

SCENARIO_DIR = Path(str(resources.files("orchestrator") / "scenarios"))


def scenario_names() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def list_scenarios() -> list[Scenario]:
    """Every shipped scenario, loaded and validated."""
    return [load_scenario(name) for name in scenario_names()]


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """The file of a shipped scenario name, or the given path; InputError if neither."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or exists(path) or "/" in text:
        if not is_file(path):
            raise InputError(f"scenario file not found: {path}")
        return path
    names = scenario_names()
    if text in names:
        return SCENARIO_DIR / f"{text}.toml"
    raise InputError(
        f"unknown scenario {text!r}{did_you_mean(text, names)} "
        f"(shipped: {', '.join(names)}; or give a path to a .toml file)"
    )


def load_scenario(name_or_path: str | Path = "paper") -> Scenario:
    """Load and validate a scenario: a shipped name (``paper``) or a path to a TOML file.

    Raises
    ------
    InputError
        Listing every problem found, one per line, each with its key path.
    """
    path = resolve_scenario_path(name_or_path)
    return scenario_from_dict(
        read_toml(path), name=path.stem, source=str(path), base_dir=path.parent
    )


def read_toml(path: Path) -> dict:
    """The parsed TOML file at `path`; InputError naming the file if it cannot be read or
    is not valid TOML."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, RecursionError) as exc:  # RecursionError: deep nesting
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, ValueError) as exc:  # ValueError: not UTF-8, a NUL in the path
        raise InputError(f"{path}: cannot read (UTF-8 TOML expected): {exc}") from None


def scenario_from_dict(
    data: dict, name: str = "paper", source: str = "", base_dir: Path | None = None
) -> Scenario:
    """Build a validated Scenario from a parsed TOML table (keys absent = paper defaults)."""
    problems: list[str] = []
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    top: dict[str, Any] = {"name": name, "source": source}
    allowed = list(TOP_KEYS) + list(SECTIONS)
    for key, value in data.items():
        if key not in allowed:
            problems.append(f"{key}: unknown key{did_you_mean(key, allowed)}")
        elif key in TOP_KEYS:
            if isinstance(value, str) and value.strip():
                top[key] = value
            else:
                problems.append(f"{key}: must be a non-empty string, got {show_value(value)}")
        elif not isinstance(value, dict):
            problems.append(f"{key}: must be a table [{key}], got {show_value(value)}")
    sections = {}
    for sec_name, cls in SECTIONS.items():
        table = data.get(sec_name, {})
        sections[sec_name] = build_section(
            sec_name, cls, table if isinstance(table, dict) else {}, base_dir, problems
        )
    problem = name_problem(top["name"])  # the default results folder is results/<name>
    if problem:
        origin = "" if "name" in data else f' (the file name; set name = "..." in {source})'
        problems.append(f"name: {problem}{origin}")
    check_injector_mode(data.get("injectors"), problems)
    if "injectors" in data and sections["plant_fmu"].path is not None:
        problems.append(
            "injectors: a plant FMU of another vendor models its own injectors; "
            "remove [injectors] or plant_fmu.path"
        )
    if not problems:
        check_cross(sections, problems)
    if problems:
        where = source or "scenario"
        raise InputError(
            f"{where}: {len(problems)} problem{'s' * (len(problems) > 1)}:\n"
            + "\n".join(f"  {p}" for p in problems)
        )
    return Scenario(**top, **sections)
