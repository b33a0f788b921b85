"""One run: scenario -> the balancing loop in the chosen master -> results folder.

Masters: ``fmpy`` (the project's FMI master over the three FMUs of an SSP system),
``libcosim`` (DNV's libcosim on the same SSP) and ``monolithic`` (the models in one
process, `models.closed_loop.run_closed_loop`, no FMI: the reference).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from orchestrator.errors import CosimError, InputError
from orchestrator.results import RunResult, write_results
from orchestrator.scenario import Scenario

MASTERS = ("fmpy", "libcosim", "monolithic")


class Progress:
    """tqdm bar over simulated time [s] with the balancing iteration as postfix."""

    def __init__(self, label: str, total_s: float, iterations: int, enabled: bool = True):
        self.iterations = iterations
        self._shown = None
        self.bar = tqdm(total=round(total_s, 1), desc=label, unit="s", disable=not enabled,
                        dynamic_ncols=True, leave=True,
                        bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
                                   "simulated [{elapsed}<{remaining}] {postfix}")

    def __call__(self, t_s: float, iteration: int, state: str = "") -> None:
        shown = (iteration, state)
        if shown != self._shown:
            self._shown = shown
            self.bar.set_postfix_str(f"iteration {iteration}/{self.iterations} {state}".rstrip(),
                                     refresh=False)
        self.bar.update(max(round(t_s, 1) - self.bar.n, 0.0))

    def close(self) -> None:
        self.bar.close()


def expected_duration_s(scenario: Scenario, cycle_s: float) -> float:
    """Simulated time the balancing takes: (iterations + 1) x (settle + average + 1) cycles."""
    c = scenario.controller
    return (c.iterations + 1) * (c.settle_cycles + c.average_cycles + 1) * cycle_s


def run_scenario(scenario: Scenario, out_dir: Path, master: str = "fmpy",
                 progress: bool = True, figures: bool = True,
                 fmu_cache: Path | None = None) -> RunResult:
    """Run `scenario` in `master` and write its results folder `out_dir`.

    Raises
    ------
    InputError
        Unknown master, or an input the models refuse (exit status 2).
    CosimError
        The simulation failed (exit status 1).
    """
    if master not in MASTERS:
        raise InputError(f"master: must be one of {', '.join(MASTERS)}, got {master!r}")
    from models.errors import ModelError, SimulationError
    runner = {"monolithic": _run_monolithic, "fmpy": _run_fmpy, "libcosim": _run_libcosim}
    try:
        result = runner[master](scenario, progress, fmu_cache)
    except SimulationError as exc:
        raise CosimError(str(exc)) from exc
    except ModelError as exc:
        raise InputError(str(exc)) from exc
    out_dir = Path(out_dir)
    write_results(result, out_dir)
    if figures:
        from orchestrator.figures import write_figures
        write_figures(result.summary(), out_dir)
    return result


def print_table(result: RunResult) -> None:
    """The short table at the end of `powerbalance run`."""
    std0 = result.iterations[0].std_unbalance_J
    print(f"\n{result.scenario}: {result.engine_name} at {result.speed_rpm:g} rpm, "
          f"{result.method} (mu = {result.mu:g}), master {result.master}")
    print(f"{'k':>3} {'std(E_n - E_bar) [J]':>21} {'normalised':>10} {'E_tot [kJ]':>10} "
          f"{'max |E_n/E_bar - 1|':>19}")
    for it in result.iterations:
        E = np.asarray(it.E_J)
        dev = np.max(np.abs(E / E.mean() - 1.0))
        print(f"{it.k:>3} {it.std_unbalance_J:>21.1f} {it.std_unbalance_J / std0:>10.3f} "
              f"{it.total_work_J / 1e3:>10.2f} {dev:>18.2%}")
    print(f"std reduction {result.std_reduction:.1%} (paper: 82 % in simulation, 85 % on the "
          f"engine); simulated {result.simulated_time_s:.1f} s in {result.wall_time_s:.1f} s "
          f"(real-time factor {result.real_time_factor:.2f})")


def build_fmus(out_dir: Path | None = None, engine: str = "w7l32",
               cache_dir: Path | None = None) -> list[Path]:
    """Build (or take from the cache) the plant, encoder and balancer FMUs; their paths."""
    from fmus.build import build_fmus as build
    from models.errors import ModelError
    try:
        return list(build(out_dir, engine, cache_dir=cache_dir).values())
    except ModelError as exc:
        raise InputError(str(exc)) from exc


def _run_monolithic(scenario: Scenario, progress: bool, fmu_cache) -> RunResult:
    raise CosimError("monolithic master: not wired yet")


def _run_fmpy(scenario: Scenario, progress: bool, fmu_cache) -> RunResult:
    raise CosimError("fmpy master: not wired yet")


def _run_libcosim(scenario: Scenario, progress: bool, fmu_cache) -> RunResult:
    raise CosimError("libcosim master: not wired yet")
