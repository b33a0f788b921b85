"""Benchmark: the master's cost per communication step, for one or more source trees side by
side in one run (e.g. this branch against a copy of main, to see a change's overhead).

    python benchmarks/bench_master_step.py [--tree DIR ...] [--steps N] [--rounds R]

Two systems, both Gauss-Seidel, one variable recorded every step:

- "C": three instances of the C test FMU tests/edge_fmu (a.x -> b.ur, b.yr -> c.ur,
  a.yi -> b.ui): each FMU's own work is a few ns, so this is the master's own cost
  (bare ctypes calls, input comparison, recording);
- "python": the three trivial pythonfmu FMUs of tests/fmus_master (ramp -> gain ->
  integrator), as in benchmarks/bench_master.py.

The FMUs are built once by this tree; each tree then runs in its own subprocess (its
``orchestrator`` first on sys.path), the trees alternating for ``--rounds`` rounds; the
best wall time per step of each is printed, with the ratio to the first tree.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import orchestrator.pythonfmu_host  # noqa: F401
from orchestrator.cosim.execution import simulate
from orchestrator.cosim.system import Component, Connection, build_system
fmus, steps = json.loads(sys.argv[2]), int(sys.argv[3])
h = 0.001
systems = {
    "C": (
        [Component(n, fmus["edge"]) for n in "abc"],
        [Connection(("a", "x"), ("b", "ur")), Connection(("b", "yr"), ("c", "ur")),
         Connection(("a", "yi"), ("b", "ui"))],
        [("c", "yr")],
    ),
    "python": (
        [Component("ramp", fmus["ramp"]), Component("gain", fmus["gain"]),
         Component("integ", fmus["integrator"])],
        [Connection(("ramp", "y"), ("gain", "u")), Connection(("ramp", "steps"), ("gain", "n_in")),
         Connection(("gain", "y"), ("integ", "u"))],
        [("integ", "x")],
    ),
}
out = {}
for name, (comps, cons, record) in systems.items():
    n = steps if name == "C" else steps // 4
    system = build_system(name, comps, cons, h, n * h)
    simulate(system, record=record, stop_time=10 * h)  # warm-up: load and extract
    t0 = time.perf_counter()
    simulate(system, record=record)
    out[name] = (time.perf_counter() - t0) / n
print(json.dumps(out))
"""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tree", action="append", type=Path, help="source tree (default: this)")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    trees = args.tree or [ROOT]
    sys.path.insert(0, str(ROOT))
    from tests.edge_fmu.build import build_edge_fmu
    from tests.fmus_master import build_test_fmus

    tmp = Path(tempfile.mkdtemp(prefix="bench-master-step-"))
    fmus = {k: str(v) for k, v in build_test_fmus(tmp / "py").items()}
    fmus["edge"] = str(build_edge_fmu(tmp, variable_step=True))
    best: dict[Path, dict[str, float]] = {tree: {} for tree in trees}
    for _ in range(args.rounds):
        for tree in trees:
            run = subprocess.run(
                [sys.executable, "-c", CHILD, str(tree), json.dumps(fmus), str(args.steps)],
                capture_output=True,
                text=True,
                check=True,
                cwd=tmp,
            )
            for name, cost in json.loads(run.stdout.strip().splitlines()[-1]).items():
                best[tree][name] = min(best[tree].get(name, float("inf")), cost)
    first = best[trees[0]]
    print(f"master cost per step, best of {args.rounds} (Gauss-Seidel, 3 FMUs, h = 1 ms):")
    for tree in trees:
        row = "  ".join(
            f"{name}: {1e6 * cost:7.2f} us ({cost / first[name]:.3f}x)"
            for name, cost in best[tree].items()
        )
        print(f"  {str(tree):40s} {row}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
