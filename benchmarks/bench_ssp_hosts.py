"""libcosim against this master on the system.ssp of a default run, the file unchanged.

    python benchmarks/bench_ssp_hosts.py [SCENARIO] [--repeat N]

Runs `powerbalance run SCENARIO` (default `paper`; fmpy master, Gauss-Seidel, the default)
into a temporary folder, then steps the run's system.ssp as it is, to its stop time, in
libcosim (`CosimExecution.from_ssp_file`, Jacobi) and in this master (orchestrator.cosim, the
algorithm the file names), alternately N times. Prints per iteration k the largest
|E_n(libcosim) - E_n(run)| in % of E_bar, the std reduction of both (estimate and true
work), and the wall-time ratio libcosim / this master on the same file (each run's best).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrator.cosim.execution import simulate
from orchestrator.cosim.libcosim import run_libcosim
from orchestrator.cosim.ssp import read_ssp
from orchestrator.run import run_scenario
from orchestrator.run_record import iterations_from_record
from orchestrator.scenario import load_scenario


def record_list(n_cyl: int) -> list[tuple[str, str]]:
    """The balancer's and the plant's outputs that iterations_from_record decodes."""
    rec = [("balancer", f"{p}[{i}]") for p in ("E", "u") for i in range(1, n_cyl + 1)]
    rec += [("plant", f"E_true[{i}]") for i in range(1, n_cyl + 1)]
    return rec + [("balancer", "iteration"), ("balancer", "state")]


def reduction(E: np.ndarray) -> float:
    """1 - std(E(last) - mean) / std(E(0) - mean)."""
    return float(1.0 - np.std(E[-1]) / np.std(E[0]))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="paper")
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    iterations = scenario.controller.iterations
    with tempfile.TemporaryDirectory() as tmp:
        run = run_scenario(scenario, Path(tmp), progress=False, figures=False)
        ssp = Path(tmp) / "system.ssp"
        system = read_ssp(ssp)
        n = run.n_cyl
        E_run = np.array([it.E_J for it in run.iterations])
        walls = {"libcosim": [], "this master": []}
        data = {}
        for _ in range(args.repeat):
            for host in walls:
                start = time.perf_counter()
                if host == "libcosim":
                    data[host] = run_libcosim(ssp, record_list(n), None, system.stop_time)
                else:
                    data[host] = simulate(system, record=record_list(n))
                walls[host].append(time.perf_counter() - start)
    print(
        f"{args.scenario}: system.ssp of a `powerbalance run` (master fmpy, "
        f"{system.algorithm}), {system.stop_time:.1f} s simulated, step {system.step_size} s"
    )
    decoded = {h: iterations_from_record(d, n, iterations) for h, d in data.items()}
    E_lib, E_true_lib = decoded["libcosim"][0], decoded["libcosim"][1]
    E_ours = decoded["this master"][0]
    E_bar = E_run.mean(axis=1, keepdims=True)
    diff = np.max(np.abs(E_lib - E_run) / E_bar, axis=1)
    same = np.max(np.abs(E_ours - E_run) / E_bar, axis=1)
    for k in range(iterations + 1):
        print(
            f"  k = {k}: max |E_n(libcosim) - E_n(run)| = {100 * diff[k]:.2e} % of E_bar "
            f"(this master on the file: {100 * same[k]:.1e} %)"
        )
    E_true_run = np.array([it.E_true_J for it in run.iterations])
    print(
        f"  std reduction, estimate: run {run.std_reduction:.2%}, libcosim {reduction(E_lib):.2%}; "
        f"true work: run {reduction(E_true_run):.2%}, libcosim {reduction(E_true_lib):.2%}"
    )
    print(
        f"  largest E difference libcosim vs this master: {100 * diff.max():.2e} % of E_bar "
        f"(asked: < 0.5 %)"
    )
    best = {h: min(w) for h, w in walls.items()}
    print(
        f"  wall time to the stop time, best of {args.repeat}: libcosim {best['libcosim']:.2f} s, "
        f"this master {best['this master']:.2f} s, ratio {best['libcosim'] / best['this master']:.2f}"
    )


if __name__ == "__main__":
    main()
