"""`powerbalance validate`: fmpy's FMU validation plus the project's plant port contract.

Without a scenario an FMU counts as a plant if it has inputs u[1..N]. With
``--scenario FILE`` every FMU is checked as that scenario's plant (its ``[plant_fmu]``
section with the FMU's path): every contract port through the port map (present, causality,
type, converted unit), then a short trial run of the plant alone at its nominal command,
whose outputs must be plausible (speeds near nominal, angles increasing at the speed,
the speed's strongest oscillation at the firing frequency, true work in range). Every
problem is named; pythonfmu's usual empty InitialUnknowns is a note, not a failure. Every
FMU first gets the checks `run` makes of it (archive entries, a loadable binary for this
platform, FMI 2.0 co-simulation).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmus.ports import check_ports, plant_contract
from orchestrator.errors import CosimError, InputError
from orchestrator.fmu_archive import archive_problems

#: fmpy's complaint about a modelDescription without InitialUnknowns (pythonfmu writes none)
_EMPTY_INITIAL_UNKNOWNS = re.compile(r"ModelStructure/InitialUnknowns .* but was \{\}")
#: tolerances of the trial run
SPEED_TOLERANCE = 0.05  # mean speed within 5 % of nominal
RATE_TOLERANCE = 0.02  # angle advance per second within 2 % of the mean speed
TRIAL_SETTLE_CYCLES, TRIAL_CYCLES = 2, 4


def contract_problems(model_description) -> list[str]:
    """Port contract problems of a plant FMU (docs/architecture.md), [] if it complies.

    An FMU counts as a plant if it has inputs u[1]..u[N]; it must then meet
    `fmus.ports.plant_contract(N)` (u[1..N] inputs [s], the four shaft outputs).
    """
    variables = model_description.modelVariables
    n = sum(1 for v in variables if v.causality == "input" and re.fullmatch(r"u\[\d+\]", v.name))
    if not n:
        return []
    return [f"plant contract: {p}" for p in check_ports(plant_contract(n), variables)]


def validate_fmu_file(path: Path) -> list[str]:
    """All problems of one .fmu file: unreadable, not FMI 2.0 co-simulation for this
    platform, fmpy validation, plant port contract."""
    return validate_report(path)[0]


def validate_report(path: Path, scenario_file=None) -> tuple[list[str], list[str]]:
    """(problems, notes) of one .fmu file; with `scenario_file` checked as its plant."""
    path = Path(path)
    if not path.is_file():
        return [f"file not found: {path}"], []
    unsafe = archive_problems(path)  # before fmpy reads it
    if unsafe:
        return unsafe, []
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises zip, XML and schema errors of several types
        return [f"not a readable FMU: {exc}"], []
    from orchestrator.cosim.system import read_fmu_info

    problems, notes = read_fmu_info(path)[1], []  # FMI 2.0 co-simulation with our binary
    for p in map(str, validate_fmu(str(path))):
        if _EMPTY_INITIAL_UNKNOWNS.search(p):
            notes.append(
                "fmpy: the modelDescription has no InitialUnknowns (as pythonfmu writes it); "
                "masters then assume every output depends on every input: not a failure"
            )
        else:
            problems.append(p)
    if scenario_file is None:
        return problems + contract_problems(md), notes
    try:
        scenario = _scenario_with_plant(scenario_file, path)
    except InputError as exc:
        lines = str(exc).splitlines()
        return problems + [line.strip() for line in (lines[1:] or lines)], notes
    return problems + trial_problems(scenario), notes


def _scenario_with_plant(scenario_file, fmu: Path):
    """The scenario of `scenario_file` with plant_fmu.path = `fmu` (InputError listing
    every problem, the port map's among them)."""
    from orchestrator.scenario import read_toml, resolve_scenario_path, scenario_from_dict

    source = resolve_scenario_path(scenario_file)
    data = read_toml(source)
    section = data.get("plant_fmu", {})
    if not isinstance(section, dict):
        raise InputError(f"{source}: plant_fmu: must be a table [plant_fmu]")
    data["plant_fmu"] = {**section, "path": str(fmu.resolve())}
    return scenario_from_dict(data, source.stem, str(source), source.parent)


def trial_problems(scenario) -> list[str]:
    """Problems of a short run of the scenario's plant alone at its nominal command."""
    from orchestrator.vendor_plant import PlantAlone, vendor_plant

    engine = scenario.engine.engine_data()
    h, T = scenario.cosim.step_s, engine.cycle_s
    try:
        plant = vendor_plant(scenario.plant_fmu, engine, (engine.u_min_s, engine.u_max_s))
        with PlantAlone(plant, h, (TRIAL_SETTLE_CYCLES + TRIAL_CYCLES + 1) * T) as run:
            run.run(h)  # what a plant outputs before its first step is not judged
            run.command(plant.u0)
            run.run(TRIAL_SETTLE_CYCLES * T)
            t0 = run.time
            run.run(TRIAL_CYCLES * T)
            t, phi_f, w_f, phi_g, w_g, work = run.shaft()
    except (InputError, CosimError) as exc:
        return [f"trial run: {exc}"]
    keep = t >= t0 - 1e-9
    t, phi_f, w_f, phi_g, w_g = (x[keep] for x in (t, phi_f, w_f, phi_g, w_g))
    problems = []
    w0 = engine.omega_rad_s
    for port, phi, w in (("flywheel", phi_f, w_f), ("generator", phi_g, w_g)):
        label = f"trial run: {port}_speed ({plant.vendor(f'{port}_speed')})"
        mean = float(np.mean(w))
        if abs(mean / w0 - 1) > SPEED_TOLERANCE:
            problems.append(
                f"{label}: mean {mean:.4g} rad/s; expected the nominal {w0:.4g} rad/s "
                f"({engine.speed_rpm:g} rpm) within {SPEED_TOLERANCE:.0%} (is its unit right?)"
            )
        alabel = f"trial run: {port}_angle ({plant.vendor(f'{port}_angle')})"
        if not np.all(np.diff(phi) > 0):
            problems.append(f"{alabel}: does not increase at every step (cumulative angle?)")
        else:
            rate = float((phi[-1] - phi[0]) / (t[-1] - t[0]))
            if abs(rate / mean - 1) > RATE_TOLERANCE:
                problems.append(
                    f"{alabel}: advances {rate:.4g} rad/s, its speed says {mean:.4g} rad/s "
                    "(is its unit right?)"
                )
    problems += _firing_problems(t, w_f, engine, plant.vendor("flywheel_speed"))
    if work is not None:
        problems += _work_problems(work[keep], engine, plant)
    return problems


def _firing_problems(t, w, engine, vendor: str) -> list[str]:
    """The flywheel speed's strongest oscillation must be the firing frequency, N per cycle."""
    n, T = engine.n_cyl, engine.cycle_s
    samples = len(t)
    x = (w - np.mean(w)) * np.hanning(samples)
    spectrum = np.abs(np.fft.rfft(x))
    cycles = (t[-1] - t[0] + (t[1] - t[0])) / T
    harmonics = np.arange(1, min(len(spectrum), round(2 * n * cycles) + 1))
    if len(harmonics) < round(n * cycles) or not spectrum[harmonics].any():
        return [f"trial run: flywheel_speed ({vendor}): no speed oscillation to check"]
    per_cycle = harmonics[np.argmax(spectrum[harmonics])] / cycles
    if abs(per_cycle - n) > 0.5:
        return [
            f"trial run: flywheel_speed ({vendor}): oscillates strongest {per_cycle:.3g} times "
            f"per cycle; {n} cylinders firing in the order {list(engine.firing_order)} give "
            f"{n} per cycle of {T * 1e3:.4g} ms (cylinder count or speed wrong?)"
        ]
    return []


def _work_problems(work, engine, plant) -> list[str]:
    """True work per cylinder must be positive and a plausible share of rated power."""
    full = engine.rated_power_W * engine.cycle_s / engine.n_cyl  # J per cylinder and cycle
    mean = np.mean(work, axis=0)
    return [
        f"trial run: E_true[{i}] ({plant.vendor(f'E_true[{i}]')}): mean {m:.4g} J; expected "
        f"positive and below twice the full-load cycle work {full:.4g} J (is its unit right?)"
        for i, m in enumerate(mean, 1)
        if not 0 < m < 2 * full
    ]
