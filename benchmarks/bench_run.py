"""The README's figures: `powerbalance run` of shipped scenarios in every master, side by side.

    python benchmarks/bench_run.py [SCENARIO ...] [--masters fmpy,libcosim,monolithic]

For each scenario (default: paper) and master this runs exactly what `powerbalance run`
runs (orchestrator.run.run_scenario, results into a temporary folder, no figures) and
prints the std reduction of the unbalance (1 - std(E(last)) / std(E(0)), paper: 82 %),
the largest reduction of a torque order below ignition, simulated and wall time, the
real-time factor, and the wall time relative to the monolithic run of the same scenario.
The FMUs are built (or taken from the cache) before the clock starts.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from orchestrator.run import MASTERS, build_fmus, run_scenario
from orchestrator.scenario import load_scenario


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", default=["paper"])
    parser.add_argument("--masters", default=",".join(MASTERS))
    args = parser.parse_args(argv)
    masters = args.masters.split(",")
    print(
        f"{'scenario':<17} {'master':<11} {'reduction':>9} {'orders':>14} {'sim [s]':>8} "
        f"{'wall [s]':>8} {'RTF':>6} {'wall/mono':>9}"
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
            print(
                f"{name:<17} {master:<11} {r.std_reduction:>9.1%} {ratio:>14} "
                f"{r.simulated_time_s:>8.1f} {r.wall_time_s:>8.1f} {r.real_time_factor:>6.2f} "
                f"{rel}"
            )


if __name__ == "__main__":
    main()
