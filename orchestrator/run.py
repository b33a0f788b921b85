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

import shutil
import tempfile
from pathlib import Path

import numpy as np

import orchestrator.pythonfmu_host  # noqa: F401  (the master calls pythonfmu FMUs in-process)
from fmus.build import build_fmus as build
from models.errors import ModelError, SimulationError
from orchestrator.cosim.signals import raise_pending
from orchestrator.errors import CosimError, InputError
from orchestrator.partial_results import write_partial
from orchestrator.results import RunResult, write_results
from orchestrator.results_folder import ResultsFolder
from orchestrator.run_cosim import run_cosim
from orchestrator.run_monolithic import run_monolithic
from orchestrator.run_signals import signals_noted
from orchestrator.scenario_sections import Scenario

MASTERS = ("fmpy", "libcosim", "monolithic")


def run_scenario(
    scenario: Scenario,
    out_dir: Path | ResultsFolder,
    master: str = "fmpy",
    progress: bool = True,
    figures: bool = True,
    fmu_cache: Path | None = None,
) -> RunResult:
    """Run `scenario` in `master` and write its results folder `out_dir` (a path, or a
    ResultsFolder prepared while the run started up), replaced in one step
    (:mod:`orchestrator.results_folder`): a reader finds the previous results or the complete
    new ones, never a mix.

    Raises
    ------
    InputError
        Unknown master, an --out that cannot take the results, or an input the models
        refuse (exit status 2).
    CosimError
        The simulation failed (exit status 1); the folder then holds failure.json and the
        rows so far (`orchestrator.partial_results`) beside a previous run's files, left as
        they were; and so it does on KeyboardInterrupt (SIGINT, SIGTERM), also one received
        while the run started up or wrote its results.
    """
    if master not in MASTERS:
        raise InputError(f"master: must be one of {', '.join(MASTERS)}, got {master!r}")
    with signals_noted():  # start-up: a signal is raised below, where failure.json is written
        folder = out_dir if isinstance(out_dir, ResultsFolder) else ResultsFolder(out_dir)
        work = Path(tempfile.mkdtemp(prefix="powerbalance-run-"))
    out = folder.out
    try:
        try:
            raise_pending()  # a signal received during start-up
            if master == "monolithic":
                result = run_monolithic(scenario, progress, work)
            else:
                result = run_cosim(scenario, master, progress, fmu_cache, work)
            write_results(result, folder.staging)
            if figures:
                from orchestrator.figures import write_figures  # matplotlib: ~0.1 s

                write_figures(result.summary(), folder.staging)
        except SimulationError as exc:
            raise CosimError(str(exc)) from exc
        except ModelError as exc:
            raise InputError(str(exc)) from exc
    except (CosimError, KeyboardInterrupt) as exc:
        rows = getattr(exc, "result", None)
        if rows is None:  # a SimulationError's rows
            rows = getattr(exc.__cause__, "result", None)
        with signals_noted():  # a second signal does not cut the failure files short
            write_partial(out, scenario.name, master, exc, rows)
            _clean_up(folder, work)
        raise
    except BaseException:
        with signals_noted():
            _clean_up(folder, work)
        raise
    with signals_noted():  # the results go into place whole, whatever signal comes now
        folder.commit()
        shutil.rmtree(work, ignore_errors=True)
    raise_pending()  # a signal during the commit: exit 130 / 143, the new results complete
    return result


def _clean_up(folder: ResultsFolder, work: Path) -> None:
    folder.discard()
    shutil.rmtree(work, ignore_errors=True)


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
