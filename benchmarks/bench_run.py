"""The README's figures: `powerbalance run` of shipped scenarios in every master, side by side.

    python benchmarks/bench_run.py [SCENARIO ...] [--masters fmpy,libcosim,monolithic]

For each scenario (default: every shipped one) and master this runs exactly what
`powerbalance run` runs (orchestrator.run.run_scenario, results into a temporary folder, no
figures) and prints, the truth first, the TRUE reduction of the cylinder-work spread
(1 - std(E_true(last)) / std(E_true(0)), from the plant's true work; WORSE where it grew),
the true spread std/mean first -> last, the TRUE reduction over the cylinders the balancer
may move (fault scenarios: without the saturated ones, which are named), the change of the
true total work sum(E_true(last)) / sum(E_true(0)) - 1 (decoupling: the balancer keeps the
total of its estimate; issue 13 allows 0.5 %), the estimate's std reduction (1 - std(E(last)) /
std(E(0)), what the balancer equalised; the paper reports 82 % of its estimate), the
estimate balanced (corrected or the paper's flywheel), the range of the torque orders below
ignition after / before, simulated and wall time, the real-time factor, and the wall time
relative to the monolithic run of the same scenario. The FMUs are built (or taken from the
cache) before the clock starts.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from orchestrator.run import MASTERS, build_fmus, run_scenario
from orchestrator.scenario import load_scenario, scenario_names


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", default=scenario_names())
    parser.add_argument("--masters", default=",".join(MASTERS))
    args = parser.parse_args(argv)
    masters = args.masters.split(",")
    print(
        f"{'scenario':<17} {'master':<11} {'TRUE red.':>15} {'true spread 0 -> k':>18} "
        f"{'TRUE red. unsat.':>22} {'dE_true,tot':>11} "
        f"{'est. red.':>9} {'estimate':>9} {'orders':>11} {'sim [s]':>7} {'wall [s]':>8} "
        f"{'RTF':>6} {'wall/mono':>9}"
    )
    for name in args.scenarios:
        scenario = load_scenario(name)
        with tempfile.TemporaryDirectory() as tmp:
            build_fmus(None, scenario.engine.engine_file(Path(tmp)))
        results = {}
        for master in masters:
            with tempfile.TemporaryDirectory() as tmp:
                results[master] = run_scenario(
                    scenario, Path(tmp), master=master, progress=False, figures=False
                )
        mono = results.get("monolithic")
        for master, r in results.items():
            o = r.orders
            ratio = (
                ""
                if o is None
                else f"{np.min(o.after_Nm / o.before_Nm):.2f}..{np.max(o.after_Nm / o.before_Nm):.2f}"
            )
            rel = f"{r.wall_time_s / mono.wall_time_s:9.2f}" if mono else ""
            true, spread, unsat, total = "-", "-", "-", "-"
            if r.true_std_reduction is not None:
                true = f"{r.true_std_reduction:.1%}"
                first, last = r.iterations[0].true_spread, r.iterations[-1].true_spread
                spread = f"{first:.2%} -> {last:.2%}"
                unsat = f"{r.true_std_reduction_unsaturated:.1%}" + (
                    " WORSE" if r.true_spread_worse else ""
                )
                if r.saturated_cylinders:
                    unsat += f" ({','.join(map(str, r.saturated_cylinders))} sat.)"
                T0, T1 = (np.sum(r.iterations[k].E_true_J) for k in (0, -1))
                total = f"{T1 / T0 - 1:+.3%}"
            print(
                f"{name:<17} {master:<11} {true:>15} {spread:>18} {unsat:>22} {total:>11} "
                f"{r.std_reduction:>9.1%} "
                f"{r.estimate:>9} {ratio:>11} {r.simulated_time_s:>7.1f} "
                f"{r.wall_time_s:>8.1f} {r.real_time_factor:>6.2f} {rel}"
            )


if __name__ == "__main__":
    main()
