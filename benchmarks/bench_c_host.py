"""The paper case in a plain C host (tests/c_host) against the same host on fmpy: exit
statuses and time per communication step, side by side.

    python benchmarks/bench_c_host.py [--runs 20] [--seconds 3]

Builds the three FMUs (fmus/build.py, cache reused), writes the default system of the
paper case (unequal injectors, diagonal law, Gauss-Seidel, 4 ms) as a plan, compiles the C
host with the system compiler and runs it --runs times as a process of its own in a bare
environment (PATH only: no LD_PRELOAD, PYTHONHOME, PYTHONPATH or locale), each run
followed by the same plan through fmpy's FMU2Slave (``python -m tests.c_host.host``, the
same call sequence, in a normal environment). Prints every exit status, the median time
per step of each host (stepping loop only, start-up excluded) and their ratio, whether the
C outputs equal fmpy's bit for bit, and the true cylinder-work spread beside the
estimate's at the end of the run (spread = (max - min) / mean).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fmus.build import build_fmus  # noqa: E402
from models.closed_loop import DEFAULT_GAIN_STD, DEFAULT_SEED, injector_errors  # noqa: E402
from orchestrator.default_system import default_system  # noqa: E402
from tests.c_host.host import compile_host, parse_output, write_plan  # noqa: E402

BARE_ENV = {"PATH": "/usr/bin:/bin"}


def spread_pct(values) -> float:
    """(max - min) / mean [%]."""
    return 100.0 * (max(values) - min(values)) / (sum(values) / len(values))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="runs of each host")
    parser.add_argument("--seconds", type=float, default=3.0, help="simulated time per run [s]")
    args = parser.parse_args(argv)
    built = build_fmus()
    fmus = {
        "plant": built["PowerBalancePlant"],
        "encoders": built["PowerBalanceEncoders"],
        "balancer": built["PowerBalanceBalancer"],
    }
    n = 7
    gains = injector_errors(n, DEFAULT_SEED, DEFAULT_GAIN_STD)
    params = {
        "plant": {f"injector_gain[{i}]": float(g) for i, g in enumerate(gains, 1)},
        "balancer": {"settle_cycles": 1, "average_cycles": 4},
    }
    outputs = [("plant", f"E_true[{i}]") for i in range(1, n + 1)]
    outputs += [("balancer", f"E[{i}]") for i in range(1, n + 1)]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        system = default_system(fmus, args.seconds, params)
        plan = write_plan(system, tmp / "plan.txt", tmp / "unzipped", outputs)
        exe = compile_host(tmp)
        c_status, c_us, py_status, py_us, same = [], [], [], [], []
        for k in range(args.runs):
            c = subprocess.run([str(exe), str(plan)], capture_output=True, text=True, env=BARE_ENV)
            py = subprocess.run(
                [sys.executable, "-m", "tests.c_host.host", str(plan)],
                capture_output=True,
                text=True,
                cwd=ROOT,
                env={**os.environ, "PYTHONPATH": str(ROOT)},
            )
            c_status.append(c.returncode)
            py_status.append(py.returncode)
            c_outs, us = parse_output(c.stdout)
            py_outs, us_py = parse_output(py.stdout)
            c_us.append(us)
            py_us.append(us_py)
            same.append(c.returncode == 0 and c_outs == py_outs)
            print(
                f"run {k + 1:2d}: C host exit {c.returncode:3d}, {us:7.1f} us/step | "
                f"fmpy exit {py.returncode}, {us_py:7.1f} us/step | outputs equal: {same[-1]}",
                flush=True,
            )
    ok = [u for u, s in zip(c_us, c_status) if s == 0]
    print(f"\nC host exit statuses ({args.runs} runs): {c_status}")
    print(f"fmpy host exit statuses ({args.runs} runs): {py_status}")
    if ok:
        c_med, py_med = statistics.median(ok), statistics.median(py_us)
        print(
            f"time per step, median: C host {c_med:.1f} us, fmpy {py_med:.1f} us, "
            f"C / fmpy = {c_med / py_med:.2f} ({len(system.components)} FMUs, "
            f"{round(args.seconds / system.step_size)} steps of {system.step_size * 1e3:g} ms)"
        )
    print(f"C outputs equal fmpy's bit for bit in {sum(same)} of {args.runs} runs")
    values = list(c_outs.values())
    print(
        f"at t = {args.seconds:g} s: true cylinder-work spread {spread_pct(values[:n]):.2f} %, "
        f"estimate spread {spread_pct(values[n:]):.2f} %"
    )
    return 0 if set(c_status) == {0} and all(same) else 1


if __name__ == "__main__":
    sys.exit(main())
