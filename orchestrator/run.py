"""One run: scenario -> the balancing loop in the chosen master -> results folder.

Masters: ``fmpy`` (the project's FMI master over the three FMUs of an SSP system),
``libcosim`` (DNV's libcosim on the same SSP) and ``monolithic`` (the models in one
process, `models.closed_loop.run_closed_loop`, no FMI: the reference).
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

import orchestrator.pythonfmu_host  # noqa: F401  (the master calls pythonfmu FMUs in-process)
from models.balancing import unbalance_std
from orchestrator.errors import CosimError, InputError
from orchestrator.results import IterationResult, OrderMagnitudes, RunResult, write_results
from orchestrator.scenario import Scenario

MASTERS = ("fmpy", "libcosim", "monolithic")


class Progress:
    """tqdm bar over simulated time [s] with the balancing iteration as postfix."""

    def __init__(self, label: str, total_s: float, iterations: int, enabled: bool = True):
        self.iterations = iterations
        self._shown = None
        self.bar = tqdm(
            total=round(total_s, 1),
            desc=label,
            unit="s",
            disable=not enabled,
            dynamic_ncols=True,
            leave=True,
            bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
            "simulated [{elapsed}<{remaining}]{postfix}",
        )

    def __call__(self, t_s: float, iteration: int, state: str = "") -> None:
        if t_s > self.bar.total:  # the estimate was short: extend, never overshoot
            self.bar.total = round(t_s, 1)
        shown = (iteration, state)
        if shown != self._shown:
            self._shown = shown
            self.bar.set_postfix_str(
                f"iteration {iteration}/{self.iterations} {state}".rstrip(), refresh=False
            )
        self.bar.update(max(round(t_s, 1) - self.bar.n, 0.0))

    def close(self) -> None:
        self.bar.close()


def expected_duration_s(scenario: Scenario, cycle_s: float) -> float:
    """Simulated time the balancing takes: (iterations + 1) x (settle + average + 1) cycles."""
    c = scenario.controller
    return (c.iterations + 1) * (c.settle_cycles + c.average_cycles + 1) * cycle_s


def run_scenario(
    scenario: Scenario,
    out_dir: Path,
    master: str = "fmpy",
    progress: bool = True,
    figures: bool = True,
    fmu_cache: Path | None = None,
) -> RunResult:
    """Run `scenario` in `master` and write its results folder `out_dir`.

    Raises
    ------
    InputError
        Unknown master, or an input the models refuse (exit status 2).
    CosimError
        The simulation failed (exit status 1); the folder then holds failure.json and the
        rows so far (`orchestrator.partial_results`), and so it does on KeyboardInterrupt
        (SIGINT, SIGTERM). A previous run's files are left as they were.
    """
    if master not in MASTERS:
        raise InputError(f"master: must be one of {', '.join(MASTERS)}, got {master!r}")
    from models.errors import ModelError, SimulationError

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    from orchestrator.partial_results import clear_partial, write_partial

    with tempfile.TemporaryDirectory(prefix="powerbalance-run-") as work:
        try:
            try:
                if master == "monolithic":
                    result = _run_monolithic(scenario, progress, Path(work))
                else:
                    result = _cosim(scenario, master, progress, fmu_cache, Path(work), out_dir)
            except SimulationError as exc:
                raise CosimError(str(exc)) from exc
            except ModelError as exc:
                raise InputError(str(exc)) from exc
        except (CosimError, KeyboardInterrupt) as exc:
            rows = getattr(exc, "result", None)
            if rows is None:  # a SimulationError's rows
                rows = getattr(exc.__cause__, "result", None)
            write_partial(out_dir, scenario.name, master, exc, rows)
            raise
        write_results(result, out_dir)
        clear_partial(out_dir)
    if figures:
        from orchestrator.figures import write_figures

        write_figures(result.summary(), out_dir)
    return result


def print_table(result: RunResult) -> None:
    """The short table at the end of `powerbalance run`."""
    std0 = result.iterations[0].std_unbalance_J
    print(
        f"\n{result.scenario}: {result.engine_name} at {result.speed_rpm:g} rpm, "
        f"{result.method} (mu = {result.mu:g}), master {result.master}"
    )
    print(
        f"{'k':>3} {'std(E_n - E_bar) [J]':>21} {'normalised':>10} {'E_tot [kJ]':>10} "
        f"{'max |E_n/E_bar - 1|':>19}"
    )
    for it in result.iterations:
        E = np.asarray(it.E_J)
        dev = np.max(np.abs(E / E.mean() - 1.0))
        print(
            f"{it.k:>3} {it.std_unbalance_J:>21.1f} {it.std_unbalance_J / std0:>10.3f} "
            f"{it.total_work_J / 1e3:>10.2f} {dev:>18.2%}"
        )
    print(
        f"std reduction {result.std_reduction:.1%} (paper: 82 % in simulation, 85 % on the "
        f"engine); simulated {result.simulated_time_s:.1f} s in {result.wall_time_s:.1f} s "
        f"(real-time factor {result.real_time_factor:.2f})"
    )


def build_fmus(
    out_dir: Path | None = None, engine: str = "w7l32", cache_dir: Path | None = None
) -> list[Path]:
    """Build (or take from the cache) the plant, encoder and balancer FMUs; their paths."""
    from fmus.build import build_fmus as build
    from models.errors import ModelError

    try:
        return list(build(out_dir, engine, cache_dir=cache_dir).values())
    except ModelError as exc:
        raise InputError(str(exc)) from exc


LAWS = {"diagonal": "diagonal", "full-A": "full", "frequency": "orders"}


@dataclass(frozen=True)
class Case:
    """A scenario turned into model objects: the same for every master.

    engine_file : the engine TOML the FMUs bundle (a variant if the scenario changes it).
    u0_s : initial injections: u_nominal at the scenario's load, ideal injectors [s].
    a_J_per_s : diagonal sensitivity dE_n/du_n for eq. (17) [J/s].
    sensitivity : models.sensitivity.Sensitivity from the model (full-A, frequency) or None.
    orders : the torque orders the frequency-domain law drives to zero.
    """

    scenario: Scenario
    engine: object
    engine_file: Path
    gains: np.ndarray
    offsets_kg: np.ndarray
    encoder: object
    balancer: object
    u0_s: np.ndarray
    a_J_per_s: float
    sensitivity: object
    orders: tuple[float, ...]


def build_case(scenario: Scenario, work_dir: Path) -> Case:
    """Engine, injectors, sensors and balancer configuration of `scenario`."""
    from models.balancer import BalancerConfig
    from models.cylinder import cylinder_tables
    from models.engine_data import load_engine
    from models.estimator import EstimatorConfig
    from models.plant import nominal_injection_and_gain
    from models.sensitivity import model_sensitivity

    engine_file = scenario.engine.engine_file(work_dir)
    engine = load_engine(engine_file)
    n = engine.n_cyl
    c = scenario.controller
    encoder = scenario.sensors.encoder_config()
    estimator = EstimatorConfig(cutoff_order=c.cutoff_order, encoder=encoder)
    # Plant.u_nominal_s and eq. (17)'s a = k W_comb (as fmus.build's start values)
    u0, a = nominal_injection_and_gain(engine, cylinder_tables(engine, scenario.engine.load))
    sens, orders, extra = None, (), {}
    if c.method != "diagonal":
        sens = model_sensitivity(engine, scenario.engine.load, estimator)
        extra["A"] = sens.A_J_per_s
    if c.method == "frequency":
        orders = c.frequency_orders(n)
        extra["orders"] = orders
        extra["S_orders"] = sens.S_orders[[round(2 * o) for o in orders]]
    config = BalancerConfig(
        law=LAWS[c.method],
        mu=c.mu,
        a_J_per_s=a,
        n_iterations=c.iterations,
        settle_cycles=c.settle_cycles,
        average_cycles=c.average_cycles,
        u_min_s=engine.u_min_s,
        u_max_s=engine.u_max_s,
        estimator=estimator,
        **extra,
    )
    return Case(
        scenario,
        engine,
        engine_file,
        scenario.injectors.gains(n),
        scenario.injectors.offsets_kg(n),
        encoder,
        config,
        u0,
        a,
        sens,
        orders,
    )


def _result(
    case: Case,
    master: str,
    E,
    E_true,
    u,
    orders,
    amplitudes,
    sim_s,
    wall_s,
    timeseries=None,
    ssp=None,
    faults=None,
) -> RunResult:
    e = case.engine
    its = tuple(
        IterationResult(
            k, np.asarray(E[k]), None if E_true is None else np.asarray(E_true[k]), np.asarray(u[k])
        )
        for k in range(len(E))
    )
    om = (
        None
        if amplitudes is None
        else OrderMagnitudes(
            np.asarray(orders), np.asarray(amplitudes[0]), np.asarray(amplitudes[-1])
        )
    )
    return RunResult(
        case.scenario.name,
        master,
        e.name,
        tuple(e.firing_order),
        e.speed_rpm,
        case.scenario.controller.method,
        case.scenario.controller.mu,
        its,
        om,
        float(sim_s),
        float(wall_s),
        timeseries,
        ssp,
        faults,
    )


def fault_report(discarded, saturated, E_J) -> dict:
    """The `faults` entry of summary.json, the same from every master.

    discarded : (k, start [s], end [s], reason) of each discarded window.
    saturated : (n+1, N) bool, cylinders held as saturated by update k.
    E_J : (n+1, N) work estimates per iteration [J].
    """
    saturated = np.asarray(saturated, dtype=bool)
    return {
        "discarded": [
            {"k": int(k), "start_s": float(a), "end_s": float(b), "reason": why}
            for k, a, b, why in discarded
        ],
        "saturated_cylinders": [int(i) + 1 for i in np.flatnonzero(saturated[-1])],
        "saturated_from_update": [
            int(np.argmax(saturated[:, i])) for i in np.flatnonzero(saturated[-1])
        ],
        "std_unbalance_unsaturated_J": [unbalance_std(np.asarray(E)[~saturated[-1]]) for E in E_J],
    }


class _ProgressPlant:
    """A Plant that records its outputs every `record_interval_s` (the monolithic
    timeseries) and reports its time and the balancing iteration (the number of changes
    of u seen so far) to a Progress."""

    COLUMNS = (
        "flywheel_angle",
        "flywheel_speed",
        "generator_angle",
        "generator_speed",
        "mean_power_W",
    )

    def __init__(self, plant, progress: Progress, record_interval_s: float, h_s: float):
        self._plant, self._progress = plant, progress
        self._every = max(1, round(record_interval_s / h_s))
        self._i = 0
        self._k = 0
        self._u = None
        self.rows = []

    def __getattr__(self, name):
        return getattr(self._plant, name)

    def advance(self, h, u):
        self._plant.advance(h, u)
        self._i += 1
        if self._u is not None and not np.array_equal(u, self._u):
            self._k += 1
        self._u = np.array(u, dtype=float)
        if self._i % self._every == 0:
            p = self._plant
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


def _run_monolithic(scenario: Scenario, progress: bool, work: Path) -> RunResult:
    """models.closed_loop.run_closed_loop: plant, encoder, balancer in one process."""
    from models.closed_loop import run_closed_loop
    from models.plant import Plant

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
        from models.faults import FaultyPlant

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
    return _result(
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
        faults=fault_report(r.discarded, r.saturated, r.E_J) if faults.active else None,
    )


ROLE_FMUS = {
    "plant": "PowerBalancePlant",
    "encoders": "PowerBalanceEncoders",
    "balancer": "PowerBalanceBalancer",
}


def fmu_parameters(case: Case, algorithm: str, sensitivity_file: Path | None) -> dict:
    """Parameters of the three FMUs (role -> {variable: value}) for `case`."""
    sc = case.scenario
    sen, c = sc.sensors, sc.controller
    geometry = dict(
        holes=sen.holes,
        every=sen.every,
        generator_pulses=sen.generator_pulses,
        downsample=sen.downsample,
    )
    plant = {"load": sc.engine.load}
    plant.update({f"injector_gain[{i + 1}]": float(g) for i, g in enumerate(case.gains)})
    plant.update({f"injector_offset[{i + 1}]": float(o) for i, o in enumerate(case.offsets_kg)})
    encoders = dict(
        geometry,
        timer_hz=sen.timer_hz,
        timer_error_ppm=sen.timer_error_ppm,
        jitter=sen.jitter_s,
        ideal=sen.ideal,
        seed=sen.seed,
        flywheel_mark_error_rms=sen.mark_error_rms_rad,
        generator_mark_error_rms=sen.mark_error_rms_rad,
        mark_seed=sen.seed,
        inputs_at_step_end=algorithm == "gauss-seidel",
    )
    balancer = dict(
        geometry,
        method=LAWS[c.method],
        mu=c.mu,
        n_iterations=c.iterations,
        settle_cycles=c.settle_cycles,
        average_cycles=c.average_cycles,
        cutoff_order=c.cutoff_order,
        a=case.a_J_per_s,
        sensitivity_file=str(sensitivity_file) if sensitivity_file else "",
    )
    balancer.update({f"u0[{i + 1}]": float(u) for i, u in enumerate(case.u0_s)})
    f = sc.faults
    if f.active:  # models.faults / models.data_quality in the FMUs
        plant.update(
            fault_cylinder=f.cylinder,
            fault_factor=f.factor,
            fault_drift=f.drift_per_s,
            fault_start=f.start_s,
            fault_end=f.end_s or 0.0,
            load_step_time=f.load_step_s or 0.0,
            load_step=f.load_step if f.load_step_s is not None else 0.0,
        )
        encoders.update(
            sensor_fault=f.sensor,
            sensor_fault_start=f.sensor_start_s,
            sensor_fault_end=f.sensor_end_s or 0.0,
            sensor_fault_every=f.sensor_every,
            sensor_fault_noise=f.sensor_noise_s if f.sensor == "noise" else 0.0,
        )
        balancer["quality"] = True
    if sc.plant_fmu.path is not None:
        plant = {}  # a vendor plant keeps its own parameters
    return {"plant": plant, "encoders": encoders, "balancer": balancer}


def _write_sensitivity(case: Case, folder: Path) -> Path | None:
    """The .npz the balancer FMU reads for full-A and frequency (None for diagonal)."""
    if case.sensitivity is None:
        return None
    path = (folder / "sensitivity.npz").resolve()
    extra = {}
    if case.orders:
        extra = dict(S_orders=case.balancer.S_orders, orders=np.asarray(case.orders))
    np.savez(path, A_J_per_s=case.sensitivity.A_J_per_s, **extra)
    return path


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


class _WatchingRecorder:
    """Wraps an orchestrator.cosim.recorder.Recorder: reports progress and notices the end of
    the balancing (the balancer's `state` output reaching done)."""

    def __init__(self, recorder, progress: Progress):
        self._recorder, self._progress = recorder, progress
        names = recorder.names
        self._i_iter, self._i_state = (
            names.index("balancer.iteration"),
            names.index("balancer.state"),
        )
        self.done_time = None

    def __getattr__(self, name):
        return getattr(self._recorder, name)

    def record(self, time, values) -> None:
        self._recorder.record(time, values)
        from fmus.ports import BALANCER_STATE_CODES

        state = BALANCER_STATE_CODES.get(int(values[self._i_state]), "?")
        if state == "done" and self.done_time is None:
            self.done_time = time
        self._progress(time, int(values[self._i_iter]), state)


def _cosim(
    scenario: Scenario, master: str, progress: bool, fmu_cache, work: Path, out_dir: Path
) -> RunResult:
    """Run the scenario's system of three FMUs in the fmpy master or in libcosim.

    The balancer's sensitivity file (full-A, frequency) is written into `out_dir`, where
    the system.ssp that names it stays valid."""
    from fmus.build import build_fmus as build
    from orchestrator.cosim.ssp import write_ssp
    from orchestrator.default_system import PortMap, default_system

    faults = scenario.faults.active
    if faults and scenario.plant_fmu.path is not None and scenario.faults.plant_faults():
        raise InputError(
            "faults: engine faults (cylinder, load_step_s) act in our plant FMU; "
            "a vendor plant (plant_fmu.path) cannot take them"
        )
    algorithm = scenario.cosim.algorithm if master == "fmpy" else "jacobi"
    case = build_case(scenario, work)
    e, h = case.engine, scenario.cosim.step_s
    built = build(None, case.engine_file, cache_dir=fmu_cache)
    fmus = {role: built[name] for role, name in ROLE_FMUS.items()}
    port_map = None
    if scenario.plant_fmu.path is not None:
        fmus["plant"] = Path(scenario.plant_fmu.path)
        port_map = PortMap(names=dict(scenario.plant_fmu.ports))
    expected = expected_duration_s(scenario, e.cycle_s)
    stop = round((expected + 2 * e.cycle_s) / h) * h
    if faults:  # time for discarded windows measured again (one per measurement)
        stop = round(2 * (expected + 2 * e.cycle_s) / h) * h
    params = fmu_parameters(case, algorithm, _write_sensitivity(case, out_dir))
    system = default_system(
        fmus, stop, params, step_size=h, port_map=port_map, name=scenario.name, algorithm=algorithm
    )
    ssp = write_ssp(system, work / "system.ssp")
    record = _record_list(system, e.n_cyl, faults)
    bar = Progress(
        f"{scenario.name} [{master}]", expected, scenario.controller.iterations, progress
    )
    start = time.perf_counter()
    try:
        windows_json = {("balancer", "discarded_windows"): "[]"} if faults else None
        if master == "fmpy":
            data = _run_in_fmpy(system, algorithm, record, bar, e.cycle_s, windows_json)
        else:
            from orchestrator.cosim.libcosim import run_libcosim

            data = run_libcosim(ssp, record, None, stop, last_strings=windows_json)
            bar(float(data["time"][-1]), scenario.controller.iterations)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    E, E_true, u, t_done, windows = iterations_from_record(
        data, e.n_cyl, scenario.controller.iterations
    )
    data = data[data["time"] <= t_done]
    orders, amps = _orders_from_record(case, data, windows)
    every = max(1, round(scenario.cosim.record_interval_s / h))
    report = None
    if faults:
        discarded = json.loads(windows_json["balancer", "discarded_windows"])
        report = fault_report(discarded, saturation_from_record(data, e.n_cyl, len(E)), E)
    return _result(
        case, master, E, E_true, u, orders, amps, t_done, wall, data[::every], ssp, faults=report
    )


def _run_in_fmpy(
    system, algorithm: str, record, bar: Progress, cycle_s: float, last_strings: dict | None = None
) -> np.ndarray:
    """Step the system in orchestrator.cosim.execution until the balancer is done; with
    `last_strings` ((component, variable) keys of String outputs), put their final values
    into it."""
    from fmus.ports import BALANCER_STATE_CODES
    from orchestrator.cosim.execution import Execution
    from orchestrator.cosim.recorder import Recorder

    done = {name: code for code, name in BALANCER_STATE_CODES.items()}["done"]
    recorder = _WatchingRecorder(Recorder(record, None), bar)
    ex = Execution(system, algorithm, recorder)
    try:
        ex.initialize()
        chunk = max(1, round(cycle_s / system.step_size))
        while recorder.done_time is None and ex.time < system.stop_time - 1e-9:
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


def iterations_from_record(data: np.ndarray, n_cyl: int, iterations: int):
    """Per-iteration E, E_true, u from a recording of the balancer and plant outputs.

    E(k) is the balancer's `E` output at the first sample after measurement k closed
    (iteration k + 1 begun, or state done); u(k) the injections during measurement k;
    E_true(k) the mean of the plant's `E_true` over measurement k (None without it).
    Returns (E, E_true, u, time the balancing was done [s], window sample masks).
    """
    from fmus.ports import BALANCER_STATE_CODES

    code = {name: c for c, name in BALANCER_STATE_CODES.items()}
    it, state = data["balancer.iteration"].astype(int), data["balancer.state"].astype(int)
    done = np.flatnonzero(state == code["done"])
    if done.size == 0:
        raise CosimError(
            f"the balancer was not done by t = {data['time'][-1]:.3f} s "
            f"(iteration {it[-1]}, state {BALANCER_STATE_CODES[state[-1]]})"
        )

    def cols(prefix):
        return np.column_stack([data[f"{prefix}[{i}]"] for i in range(1, n_cyl + 1)])

    E_out, u_out = cols("balancer.E"), cols("balancer.u")
    E_true_out = cols("plant.E_true") if "plant.E_true[1]" in data.dtype.names else None
    E, u, E_true, windows = [], [], [], []
    for k in range(iterations + 1):
        window = (it == k) & (state == code["measuring"])
        if not window.any():
            raise CosimError(f"no samples of measurement {k} in the recording")
        # the last run of measuring samples: a discarded window before it was measured again
        first = np.flatnonzero(window)
        breaks = np.flatnonzero(np.diff(first) > 1)
        if breaks.size:
            window[: first[breaks[-1] + 1]] = False
        after = np.flatnonzero((it > k) | (state == code["done"]))
        after = after[after > np.flatnonzero(window)[-1]][0]
        E.append(E_out[after])
        u.append(u_out[np.flatnonzero(window)[-1]])
        if E_true_out is not None:
            E_true.append(E_true_out[window].mean(axis=0))
        windows.append(window)
    return (
        np.array(E),
        np.array(E_true) if E_true_out is not None else None,
        np.array(u),
        float(data["time"][done[0]]),
        windows,
    )


def saturation_from_record(data: np.ndarray, n_cyl: int, n_rec: int) -> np.ndarray:
    """(n_rec, N) bool: the balancer's ``saturated`` flags as update k left them (the first
    sample of iteration k; none before the first update), as Balancer.saturated_history."""
    it = data["balancer.iteration"].astype(int)
    flags = np.column_stack([data[f"balancer.saturated[{i}]"] for i in range(1, n_cyl + 1)]) != 0
    out = np.zeros((n_rec, n_cyl), dtype=bool)
    for k in range(1, n_rec):
        out[k] = flags[np.flatnonzero(it >= k)[0]]
    return out


def _orders_from_record(case: Case, data: np.ndarray, windows):
    """Torque orders below ignition of the first and last measurement, estimated again from
    the recorded plant shaft outputs through the same sensors and estimator (analysis only:
    the balancer FMU does not output them). (None, None) without the plant's shaft outputs."""
    from models.balancer import window_end_s
    from models.estimator import estimate_work
    from models.orders import orders_below_ignition
    from models.sensors import encode_trajectory

    names = [
        "plant.flywheel_angle",
        "plant.flywheel_speed",
        "plant.generator_angle",
        "plant.generator_speed",
    ]
    if case.scenario.plant_fmu.path is not None or any(n not in data.dtype.names for n in names):
        return None, None
    cfg = case.balancer
    rows = []
    for window in (windows[0], windows[-1]):
        # the balancer's window: from the cam event that started the measurement to
        # close_margin of a cycle after the average_cycles-th cam event after it
        idx = np.flatnonzero(window)
        sl = slice(max(idx[0] - 3, 0), min(idx[-1] + 3, len(data)))
        ev = encode_trajectory(case.encoder, data["time"][sl], *(data[n][sl] for n in names))
        # the opening cam event is the one reported in the step of the first measuring
        # sample (its timer-quantised time may lie just after that sample)
        cams = ev.cam_s[np.argmin(np.abs(ev.cam_s - data["time"][idx[0]])) :]
        start = cams[0]
        end = window_end_s(cams[cfg.average_cycles], cams[cfg.average_cycles - 1], cfg.close_margin)
        kept = [
            x[(x >= start) & (x <= end)]
            for x in (ev.flywheel_s, ev.generator_s, ev.cam_s, ev.generator_index_s)
        ]
        est = estimate_work(type(ev)(*kept), case.engine, cfg.estimator)
        rows.append(orders_below_ignition(np.asarray(est.torque_orders), case.engine.n_cyl))
    return rows[0][0], np.array([rows[0][1], rows[1][1]])
