"""The monolithic master: plant, encoder and balancer in one process
(models.closed_loop.run_closed_loop, no FMI), the reference of the co-simulations."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from models.closed_loop import run_closed_loop
from models.faults import FaultyPlant
from models.plant import Plant
from models.stepping import PLANT_OUTPUTS, forwards
from orchestrator.results import RunResult
from orchestrator.run_case import build_case
from orchestrator.run_progress import Progress, expected_duration_s
from orchestrator.run_result import assemble_result, fault_report
from orchestrator.scenario_sections import Scenario


@forwards("plant", PLANT_OUTPUTS)
class _ProgressPlant:
    """A `models.stepping.SteppablePlant` that records the outputs of the plant it wraps every
    `record_interval_s` (the monolithic timeseries) and reports its time and the balancing
    iteration (the number of changes of u seen so far) to a Progress."""

    COLUMNS = (
        "flywheel_angle",
        "flywheel_speed",
        "generator_angle",
        "generator_speed",
        "mean_power_W",
    )

    def __init__(self, plant, progress: Progress, record_interval_s: float, h_s: float):
        self.plant, self._progress = plant, progress
        self._every = max(1, round(record_interval_s / h_s))
        self._i = 0
        self._k = 0
        self._u = None
        self.rows = []

    def advance(self, h, u):
        self.plant.advance(h, u)
        self._i += 1
        if self._u is not None and not np.array_equal(u, self._u):
            self._k += 1
        self._u = np.array(u, dtype=float)
        if self._i % self._every == 0:
            p = self.plant
            self.rows.append((p.t, *(getattr(p, c) for c in self.COLUMNS), *p.indicated_work_J, *u))
            self._progress(p.t, self._k)

    def timeseries(self, n_cyl: int) -> np.ndarray:
        names = (
            ["time"]
            + [f"plant.{c}" for c in self.COLUMNS]
            + [f"plant.E_true[{i}]" for i in range(1, n_cyl + 1)]
            + [f"balancer.u[{i}]" for i in range(1, n_cyl + 1)]
        )
        names[5] = "plant.mean_power"
        return np.array(self.rows, dtype=[(n, float) for n in names])


def run_monolithic(scenario: Scenario, progress: bool, work: Path) -> RunResult:
    """models.closed_loop.run_closed_loop: plant, encoder, balancer in one process."""

    case = build_case(scenario, work)
    e = case.engine
    h = scenario.cosim.step_s
    bar = Progress(
        f"{scenario.name} [monolithic]",
        expected_duration_s(scenario, e.cycle_s),
        scenario.controller.iterations,
        progress,
    )
    plant = Plant(
        e, scenario.engine.load, injector_gain=case.gains, injector_offset_kg=case.offsets_kg
    )
    faults = scenario.faults
    if faults.plant_faults():
        plant = FaultyPlant(plant, faults.plant_faults())
    watched = _ProgressPlant(plant, bar, scenario.cosim.record_interval_s, h)
    start = time.perf_counter()
    try:
        r = run_closed_loop(
            watched,
            case.encoder,
            case.balancer,
            h_s=h,
            u0_s=case.u0_s,
            quality=faults.quality(),
            sensor_faults=faults.sensor_faults(),
        )
    except BaseException as exc:
        exc.result = watched.timeseries(e.n_cyl)  # the rows so far, for failure files
        raise
    finally:
        bar.close()
    wall = time.perf_counter() - start
    return assemble_result(
        case,
        "monolithic",
        r.E_J,
        r.E_true_J,
        r.u_s,
        r.orders,
        r.order_amplitude_Nm,
        r.sim_time_s,
        wall,
        watched.timeseries(e.n_cyl),
        faults=fault_report(r.discarded, r.saturated, r.E_J, r.E_true_J) if faults.active else None,
        orders_note="the closed loop's estimator over the first and the last measurement window",
    )
