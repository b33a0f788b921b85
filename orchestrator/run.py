"""One run: scenario -> the balancing loop in the chosen master -> results folder.

Masters: ``fmpy`` (the project's FMI master over the three FMUs of an SSP system),
``libcosim`` (DNV's libcosim on the same SSP) and ``monolithic`` (the models in one
process, `models.closed_loop.run_closed_loop`, no FMI: the reference). The steps of a run
live in their own modules: :mod:`orchestrator.run_case` (scenario -> models),
:mod:`orchestrator.fmu_parameters`, :mod:`orchestrator.run_monolithic`,
:mod:`orchestrator.run_cosim` (fmpy and libcosim), :mod:`orchestrator.run_record` and
:mod:`orchestrator.run_orders` (decoding a recording), :mod:`orchestrator.run_result`.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

import orchestrator.pythonfmu_host  # noqa: F401  (the master calls pythonfmu FMUs in-process)
from fmus.build import build_fmus as build
from models.errors import ModelError, SimulationError
from orchestrator import MASTERS
from orchestrator.errors import CosimError, InputError
from orchestrator.partial_results import clear_partial, write_partial
from orchestrator.results import RunResult, write_results
from orchestrator.run_cosim import run_cosim
from orchestrator.run_monolithic import run_monolithic
from orchestrator.scenario_sections import Scenario


def run_scenario(
    scenario: Scenario,
    out_dir: Path,
    master: str = "fmpy",
    progress: bool = True,
    figures: bool = True,
    fmu_cache: Path | None = None,
    sensitivity: Path | None = None,
) -> RunResult:
    """Run `scenario` in `master` and write its results folder `out_dir`; `sensitivity`:
    a vendor plant's sensitivity.json to reuse instead of measuring it.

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
    if master == "monolithic" and scenario.plant_fmu.path is not None:
        raise InputError(
            "master: monolithic runs the project's plant model; a vendor plant "
            "(plant_fmu.path) runs in fmpy or libcosim"
        )

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    with tempfile.TemporaryDirectory(prefix="powerbalance-run-") as work:
        try:
            try:
                if master == "monolithic":
                    result = run_monolithic(scenario, progress, Path(work))
                else:
                    result = run_cosim(
                        scenario, master, progress, fmu_cache, Path(work), out_dir, sensitivity
                    )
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
        from orchestrator.figures import write_figures  # matplotlib: ~0.1 s, only with figures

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

    try:
        return list(build(out_dir, engine, cache_dir=cache_dir).values())
    except ModelError as exc:
        raise InputError(str(exc)) from exc
