"""The shipped fault scenarios in every master: reduction, what was reported, agreement.

For each scenario and master (fmpy Gauss-Seidel, libcosim Jacobi, monolithic) it runs
`powerbalance run` and prints the std reduction of all cylinders and of the unsaturated
ones, the discarded windows, the saturated cylinders and whether summary.json's `faults`
entry and the work estimates equal the monolithic run's.

    python studies/fault_scenarios_masters.py [--scenarios misfire load-step ...] [--masters ...]
"""

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from orchestrator.cli import main as powerbalance

FAULT_SCENARIOS = ("misfire", "weak-cylinder", "injector-drift", "load-step", "sensor-faults")
MASTERS = ("monolithic", "fmpy", "libcosim")


def run(scenario: str, master: str, folder: Path) -> dict:
    out = folder / f"{scenario}-{master}"
    code = powerbalance(
        ["run", scenario, "--master", master, "--out", str(out), "--quiet", "--no-figures"]
    )
    if code != 0:
        return {"error": f"exit {code}"}
    return json.loads((out / "summary.json").read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=FAULT_SCENARIOS)
    ap.add_argument("--masters", nargs="+", default=MASTERS, choices=MASTERS)
    args = ap.parse_args(argv)
    print(
        f"{'scenario':<15} {'master':<10} {'reduction':>9} {'unsat.':>7} {'disc.':>5} "
        f"{'saturated':>9} {'= mono':>6} {'wall [s]':>8}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in args.scenarios:
            ref = None
            for master in args.masters:
                s = run(scenario, master, Path(tmp))
                if "error" in s:
                    print(f"{scenario:<15} {master:<10} {s['error']}")
                    continue
                f = s["faults"]
                std = f["std_unbalance_unsaturated_J"]
                if master == "monolithic":
                    ref = s
                same = (
                    "-"
                    if ref is None or ref is s
                    else (
                        "yes"
                        if f == ref["faults"]
                        and all(
                            np.array_equal(a["E_J"], b["E_J"])
                            for a, b in zip(s["iterations"], ref["iterations"])
                        )
                        else "no"
                    )
                )
                print(
                    f"{scenario:<15} {master:<10} {s['std_reduction']:>9.1%} "
                    f"{1 - std[-1] / std[0]:>7.1%} {len(f['discarded']):>5} "
                    f"{str(f['saturated_cylinders']):>9} {same:>6} {s['wall_time_s']:>8.1f}"
                )


if __name__ == "__main__":
    main()
