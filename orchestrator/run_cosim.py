"""The co-simulation masters: the scenario's SSP system of three FMUs stepped in the
project's fmpy master (orchestrator.cosim.execution) or in libcosim."""

from __future__ import annotations

import json
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

from fmus.build import build_fmus as build
from fmus.ports import BALANCER_STATE_CODES
from orchestrator.cosim.execution import Execution
from orchestrator.cosim.observer import Observer
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.ssp import write_ssp
from orchestrator.default_system import default_system
from orchestrator.errors import InputError
from orchestrator.fmu_parameters import ROLE_FMUS, fmu_parameters, write_sensitivity_file
from orchestrator.port_map import add_columns
from orchestrator.results import RunResult
from orchestrator.run_case import build_case
from orchestrator.run_orders import orders_from_record
from orchestrator.run_progress import Progress, expected_duration_s, stop_time_s
from orchestrator.run_record import iterations_from_record, saturation_from_record
from orchestrator.run_result import assemble_result, fault_report
from orchestrator.scenario_sections import Scenario
from orchestrator.vendor_plant import SHAFT_PORTS


def _record_list(system, n_cyl: int, faults: bool = False) -> list[tuple[str, str]]:
    """Variables recorded every step: plant outputs and balancer outputs (with `faults`
    also the balancer's discarded count and saturated flags)."""
    plant = system.fmus["plant"].variables
    wanted = [
        ("plant", v)
        for v in (
            "flywheel_angle",
            "flywheel_speed",
            "generator_angle",
            "generator_speed",
            "mean_power",
        )
    ]
    wanted += [("plant", f"E_true[{i}]") for i in range(1, n_cyl + 1)]
    wanted = [(c, v) for c, v in wanted if v in plant]
    wanted += [("balancer", f"{p}[{i}]") for p in ("u", "E") for i in range(1, n_cyl + 1)]
    wanted += [("balancer", "iteration"), ("balancer", "state")]
    if faults:
        wanted += [("balancer", "discarded")]
        wanted += [("balancer", f"saturated[{i}]") for i in range(1, n_cyl + 1)]
    return wanted


class _Watcher(Observer):
    """Observes every step of the run: reports progress and notices the end of the
    balancing (the balancer's `state` output reaching done)."""

    variables = (("balancer", "iteration"), ("balancer", "state"))

    def __init__(self, progress: Progress):
        self._progress = progress
        self.done_time = None

    def observe(self, view) -> None:
        state = BALANCER_STATE_CODES.get(int(view.value("balancer", "state")), "?")
        if state == "done" and self.done_time is None:
            self.done_time = view.time
        self._progress(view.time, int(view.value("balancer", "iteration")), state)


def run_cosim(
    scenario: Scenario,
    master: str,
    progress: bool,
    fmu_cache,
    work: Path,
    results_dir: Path,
    sensitivity_file: Path | None = None,
) -> RunResult:
    """Run the scenario's system of three FMUs in the fmpy master or in libcosim.

    Every file the run writes goes into `work` (a temporary folder): the balancer's
    sensitivity file (full-A, frequency) too, which the result's system.ssp carries inside
    (:func:`_portable_ssp`). For a vendor plant the balancer's sensitivity is read from
    `sensitivity_file` (or plant_fmu.sensitivity) or measured on the plant first
    (orchestrator.plant_sensitivity); it goes to `results_dir`/sensitivity.json (the results
    folder being prepared) once the run has succeeded."""

    faults = scenario.faults.active
    if faults and scenario.plant_fmu.path is not None and scenario.faults.plant_faults():
        raise InputError(
            "faults: engine faults (cylinder, load_step_s) act in our plant FMU; "
            "a vendor plant (plant_fmu.path) cannot take them"
        )
    algorithm = scenario.cosim.algorithm if master == "fmpy" else "jacobi"
    h = scenario.cosim.step_s
    case = build_case(scenario, work)
    if sensitivity_file is not None and case.vendor is None:
        raise InputError(
            "--sensitivity: reuses a vendor plant's measured dE/du; this scenario runs "
            "the project's plant (no plant_fmu.path)"
        )
    if case.vendor is not None:
        case = build_case(scenario, work, _sensitivity(case, sensitivity_file, h, progress))
    e = case.engine
    built = build(None, case.engine_file, cache_dir=fmu_cache)
    fmus = {role: built[name] for role, name in ROLE_FMUS.items()}
    port_map = None
    if case.vendor is not None:
        fmus["plant"] = case.vendor.path
        port_map = case.vendor.port_map
    expected = expected_duration_s(scenario, e.cycle_s)
    stop = stop_time_s(scenario, e.cycle_s)  # with faults: time for discarded windows
    sensitivity = write_sensitivity_file(case, work)
    params = fmu_parameters(case, sensitivity)

    def system_with(params):
        return default_system(
            fmus,
            stop,
            params,
            step_size=h,
            port_map=port_map,
            name=scenario.name,
            algorithm=algorithm,
        )

    system = system_with(params)
    ssp = write_ssp(system, work / "system.ssp")
    saved = ssp if sensitivity is None else _portable_ssp(system_with, params, sensitivity, work)
    record = _record_list(system, e.n_cyl, faults)
    if case.vendor is not None:  # its shaft and analysis outputs by their vendor names
        shaft = [("plant", case.vendor.vendor(p)) for p in SHAFT_PORTS]
        vendor_record = list(dict.fromkeys(case.vendor.recorded + shaft))  # each once
        record = [r for r in record if r not in vendor_record] + vendor_record
    bar = Progress(
        f"{scenario.name} [{master}]", expected, scenario.controller.iterations, progress
    )
    start = time.perf_counter()
    try:
        windows_json = {("balancer", "discarded_windows"): "[]"} if faults else None
        if master == "fmpy":
            data = _run_in_fmpy(system, algorithm, record, bar, e.cycle_s, windows_json)
        else:
            from orchestrator.cosim.libcosim import (
                run_libcosim,  # libcosimpy: only for the libcosim master
            )

            def chunk_done(rows):
                bar(float(rows["time"][-1]), int(rows["balancer.iteration"][-1]))

            data = run_libcosim(
                ssp, record, None, stop, last_strings=windows_json, progress=chunk_done
            )
    finally:
        bar.close()
    wall = time.perf_counter() - start
    if case.vendor is not None:  # its shaft and analysis outputs in the contract's names and SI
        v = case.vendor
        shaft = {p: v.port_map.conversions[p] for p in SHAFT_PORTS}
        data = add_columns(
            data,
            {f"plant.{p}": (f"plant.{v.vendor(p)}", c) for p, c in (shaft | v.analysis).items()}
            | {f"plant.{k}": (f"plant.{n}", c) for k, (n, c) in v.extra.items()},
        )
    E, E_true, u, t_done, windows = iterations_from_record(
        data, e.n_cyl, scenario.controller.iterations
    )
    data = data[data["time"] <= t_done]
    orders, amps = orders_from_record(case, data, windows)
    every = max(1, round(scenario.cosim.record_interval_s / h))
    report = None
    if faults:
        discarded = json.loads(windows_json["balancer", "discarded_windows"])
        report = fault_report(discarded, saturation_from_record(data, e.n_cyl, len(E)), E, E_true)
    if case.measured is not None:  # with the run's other files: only when it succeeded
        case.measured.write(results_dir)
    reused = sensitivity_file or scenario.plant_fmu.sensitivity
    return assemble_result(
        case,
        master,
        E,
        E_true,
        u,
        orders,
        amps,
        t_done,
        wall,
        data[::every],
        saved,
        faults=report,
        sensitivity=None if case.measured is None else case.measured.summary(reused),
        orders_note=_orders_note(case, amps is not None),
    )


def _orders_note(case, estimated: bool) -> str:
    """How summary.json's `orders` were obtained, or why they are null."""
    if not estimated:
        return "not estimated: the recording lacks the plant's shaft outputs " + ", ".join(
            SHAFT_PORTS
        )
    source = "the plant's recorded shaft outputs"
    if case.vendor is not None:
        names = ", ".join(case.vendor.vendor(p) for p in SHAFT_PORTS)
        source = f"the vendor plant's recorded {names} (converted to SI by the port map)"
    return (
        f"estimated again after the run from {source} through the scenario's sensors and "
        "the balancer's estimator, over the first and the last measurement window"
    )


def _sensitivity(case, sensitivity_file, step_s: float, progress: bool):
    """The vendor plant's sensitivity: from the file given, else measured on the plant."""
    from orchestrator.plant_sensitivity import measure_sensitivity, read_sensitivity

    path = sensitivity_file or case.scenario.plant_fmu.sensitivity
    v = case.vendor
    if path is not None:
        method = case.scenario.controller.method
        return read_sensitivity(path, method, v.n_cyl, v.command, v.command_unit)
    if progress:
        print(f"{case.scenario.name}: measuring dE/du on the plant ...", file=sys.stderr)
    return measure_sensitivity(case, v, step_s)


#: Where a results folder's system.ssp carries the balancer's sensitivity file.
SSP_SENSITIVITY = "resources/sensitivity.npz"


def _portable_ssp(system_with, params: dict, sensitivity: Path, work: Path) -> Path:
    """The system.ssp of the results: the sensitivity file inside the archive, named by
    its path relative to the archive's root (the run's own .ssp names the temporary file)."""
    relative = {**params, "balancer": {**params["balancer"], "sensitivity_file": SSP_SENSITIVITY}}
    (work / "results").mkdir(exist_ok=True)
    path = write_ssp(system_with(relative), work / "results" / "system.ssp")
    with zipfile.ZipFile(path, "a", zipfile.ZIP_DEFLATED) as zf:
        zf.write(sensitivity, SSP_SENSITIVITY)
    return path


def _run_in_fmpy(
    system, algorithm: str, record, bar: Progress, cycle_s: float, last_strings: dict | None = None
) -> np.ndarray:
    """Step the system in orchestrator.cosim.execution until the balancer is done; with
    `last_strings` ((component, variable) keys of String outputs), put their final values
    into it."""

    done = {name: code for code, name in BALANCER_STATE_CODES.items()}["done"]
    watcher = _Watcher(bar)
    ex = Execution(system, algorithm, Recorder(record), observers=[watcher])
    try:
        ex.initialize()
        chunk = max(1, round(cycle_s / system.step_size))
        while watcher.done_time is None and ex.time < system.stop_time - 1e-9:
            ex.step(
                min(chunk, round((system.stop_time - ex.time) / system.step_size)),
                stop_when=("balancer", "state", done),
            )
        for comp, name in last_strings or ():
            value = ex.slaves[comp].fmu.getString([system.variable(comp, name).value_reference])[0]
            last_strings[comp, name] = value.decode() if isinstance(value, bytes) else value
        ex.terminate()
    except BaseException as exc:
        if getattr(exc, "result", None) is None:
            exc.result = ex.result()  # the rows so far, for failure files
        raise
    return ex.result()
