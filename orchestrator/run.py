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

import orchestrator.pythonfmu_host  # noqa: F401  (the master calls pythonfmu FMUs in-process)
from fmus.build import build_fmus as build
from models.errors import ModelError, SimulationError
from orchestrator import MASTERS
from orchestrator.cosim.signals import raise_pending
from orchestrator.errors import CosimError, InputError
from orchestrator.partial_results import write_partial
from orchestrator.results import RunResult, write_results
from orchestrator.results_folder import ResultsFolder
from orchestrator.run_cosim import run_cosim
from orchestrator.run_monolithic import run_monolithic
from orchestrator.run_signals import signals_noted
from orchestrator.scenario_sections import Scenario


def run_scenario(
    scenario: Scenario,
    out_dir: Path | ResultsFolder,
    master: str = "fmpy",
    progress: bool = True,
    figures: bool = True,
    fmu_cache: Path | None = None,
    sensitivity: Path | None = None,
) -> RunResult:
    """Run `scenario` in `master` and write its results folder `out_dir` (a path, or a
    ResultsFolder prepared while the run started up), replaced in one step
    (:mod:`orchestrator.results_folder`): a reader finds the previous results or the complete
    new ones, never a mix. `sensitivity`: a vendor plant's sensitivity.json to reuse instead
    of measuring it.

    Raises
    ------
    InputError
        Unknown master, a vendor plant in the monolithic master, an --out that cannot take
        the results (nothing written), or an input the models refuse once the run has
        started (exit status 2; failure.json as below, with the rows so far).
    CosimError
        The simulation failed (exit status 1); the folder then holds failure.json and the
        rows so far (`orchestrator.partial_results`) beside a previous run's files, left as
        they were; and so it does on KeyboardInterrupt (SIGINT, SIGTERM), also one received
        while the run started up or wrote its results.
    """
    if master not in MASTERS:
        raise InputError(f"master: must be one of {', '.join(MASTERS)}, got {master!r}")
    if master == "monolithic" and scenario.plant_fmu.path is not None:
        raise InputError(
            "master: monolithic runs the project's plant model; a vendor plant "
            "(plant_fmu.path) runs in fmpy or libcosim"
        )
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
                result = run_cosim(
                    scenario, master, progress, fmu_cache, work, folder.staging, sensitivity
                )
            write_results(result, folder.staging)
            if figures:
                from orchestrator.figures import write_figures  # matplotlib: ~0.1 s

                write_figures(result.summary(), folder.staging)
        except SimulationError as exc:
            raise CosimError(str(exc)) from exc
        except ModelError as exc:
            raise InputError(str(exc)) from exc
    except (CosimError, InputError, KeyboardInterrupt) as exc:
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
    """The table at the end of `powerbalance run`: the true spread of the cylinders' work
    first (the plant's E_true, when it gives one), then the estimate the balancer equalised.
    Its last line is the verdict (RunResult.true_spread_verdict); `cmd_run` prints it last."""
    its = result.iterations
    true0, est0 = its[0].true_std_unbalance_J, its[0].std_unbalance_J
    print(
        f"\n{result.scenario}: {result.engine_name} at {result.speed_rpm:g} rpm, "
        f"{result.method} on the {result.estimate} estimate (mu = {result.mu:g}), "
        f"master {result.master}"
    )
    print(f"{'':>3} {'TRUE cylinder work E_true':^38} | {'ESTIMATE the balancer equalised':^31}")
    print(
        f"{'k':>3} {'std(E - mean) [J]':>17} {'std/mean':>9} {'normalised':>10} | "
        f"{'std(E - mean) [J]':>17} {'normalised':>13} {'E_tot [kJ]':>10}"
    )
    for it in its:
        if it.true_std_unbalance_J is None:
            true = f"{'-':>17} {'-':>9} {'-':>10}"
        else:
            norm = it.true_std_unbalance_J / true0 if true0 > 0 else float("nan")
            true = f"{it.true_std_unbalance_J:>17.1f} {it.true_spread:>9.2%} {norm:>10.3f}"
        print(
            f"{it.k:>3} {true} | {it.std_unbalance_J:>17.1f} "
            f"{it.std_unbalance_J / est0:>13.3f} {it.total_work_J / 1e3:>10.2f}"
        )
    true_red = "-" if result.true_std_reduction is None else f"{result.true_std_reduction:.1%}"
    if result.saturated_cylinders and result.true_std_reduction is not None:
        sat = ", ".join(str(n) for n in result.saturated_cylinders)
        true_red = (
            f"{result.true_std_reduction_unsaturated:.1%} over the unsaturated cylinders "
            f"({true_red} over all, {sat} saturated)"
        )
    print(
        f"TRUE std reduction {true_red}; estimate std reduction {result.std_reduction:.1%} "
        f"(paper: 82 % in simulation, 85 % on the engine, of its estimate); simulated "
        f"{result.simulated_time_s:.1f} s in {result.wall_time_s:.1f} s "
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
