"""Speed of the co-simulation master on the full default case, side by side in one run.

    python benchmarks/bench_master.py [--iterations 4] [--step 0.004] [--repeat 1]

The default case (models.closed_loop: W7L32 at 50 % load, seeded injector gain errors,
section 5.2 sensors, diagonal law, four iterations of 3 + 120 cycles, the BalancerConfig
defaults) runs

1. monolithic: ``models.closed_loop.run_closed_loop`` (plant, encoder and balancer objects
   in one loop, no FMI);
2. this master, Gauss-Seidel (plant -> encoders -> balancer, the monolithic order), on the
   three FMUs of fmus/build.py, to the monolithic's simulated time;
3. this master, Jacobi, and 4. libcosim (its fixed-step algorithm is Jacobi) on the same
   SSP file, same FMUs, same step.

Printed: wall and CPU time (best of --repeat), real-time factor (simulated / wall), master
overhead per step (co-simulation minus monolithic CPU time, per step), the ratios asked
for (this master >= 10x real time, >= 4x faster than libcosim, <= 2x the monolithic wall
time), the largest difference of E(k) between the Gauss-Seidel co-simulation and the
monolithic loop per iteration in % of E_bar(k) (asked: <= 0.5 %), Jacobi against
libcosim, and the cost per step of each master alone on three trivial test FMUs
(tests/fmus_master), where the FMUs' own work is negligible.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository: tests.fmus_master

import orchestrator.pythonfmu_host  # noqa: F401  (the pythonfmu hook, as in a run)
from fmus.build import build_fmus
from models.balancer import BalancerConfig
from models.closed_loop import (
    DEFAULT_GAIN_STD,
    DEFAULT_SEED,
    DEFAULT_STEP_S,
    DEFAULT_TIMER_HZ,
    default_encoder,
    default_plant,
    injector_errors,
    run_closed_loop,
)
from models.plant import nominal_injection_and_gain
from orchestrator.cosim.execution import simulate
from orchestrator.cosim.libcosim import run_libcosim
from orchestrator.cosim.ssp import read_ssp, write_ssp
from orchestrator.cosim.system import Component, Connection, build_system
from orchestrator.default_system import write_default_ssp
from tests.fmus_master import build_test_fmus


def estimates_per_iteration(result, n_cyl: int) -> np.ndarray:
    """E(0), E(1), ... from recorded balancer outputs: the distinct successive E vectors."""
    E = np.column_stack([result[f"balancer.E[{n}]"] for n in range(1, n_cyl + 1)])
    changed = np.any(E[1:] != E[:-1], axis=1)
    rows = E[1:][changed]
    return rows[np.any(rows != 0.0, axis=1)]


def best_of(repeat: int, run):
    """(result, best wall time [s], its CPU time [s]) of ``repeat`` calls of ``run``.

    CPU time is that of the whole process (all threads): on a machine shared with other
    work it shows the cost that wall time hides in waiting.
    """
    best, result = (np.inf, np.inf), None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        result = run()
        best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
    return result, best[0], best[1]


def toy_costs(tmp: Path, h: float, repeat: int, seconds: float = 40.0) -> dict[str, float]:
    """Wall and CPU time per step [s] of each master on three trivial pythonfmu FMUs (Jacobi)."""
    fmus = build_test_fmus(tmp / "toy")
    system = build_system(
        "toy",
        [
            Component("ramp", fmus["ramp"]),
            Component("gain", fmus["gain"]),
            Component("integ", fmus["integrator"]),
        ],
        [
            Connection(("ramp", "y"), ("gain", "u")),
            Connection(("ramp", "steps"), ("gain", "n_in")),
            Connection(("gain", "y"), ("integ", "u")),
        ],
        h,
        seconds,
        algorithm="jacobi",
    )
    ssp = write_ssp(system, tmp / "toy.ssp")
    steps = round(seconds / h)
    record = [("integ", "x")]
    _, ours, ours_cpu = best_of(repeat, lambda: simulate(read_ssp(ssp), "jacobi", record=record))
    _, theirs, theirs_cpu = best_of(repeat, lambda: run_libcosim(ssp, record=record))
    return {
        "ours": ours / steps,
        "libcosim": theirs / steps,
        "ours cpu": ours_cpu / steps,
        "libcosim cpu": theirs_cpu / steps,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument(
        "--step",
        type=float,
        default=DEFAULT_STEP_S,
        help="communication step [s] (default: the contract's)",
    )
    parser.add_argument("--repeat", type=int, default=1, help="runs per case; the best is shown")
    args = parser.parse_args(argv)
    h = args.step

    reference = default_plant()
    engine, n = reference.engine, reference.engine.n_cyl
    a = nominal_injection_and_gain(engine, reference.tables)[1]
    config = BalancerConfig(
        law="diagonal",
        a_J_per_s=a,
        n_iterations=args.iterations,
        u_min_s=engine.u_min_s,
        u_max_s=engine.u_max_s,
    )
    mono, wall_mono, cpu_mono = best_of(
        args.repeat, lambda: run_closed_loop(default_plant(), default_encoder(), config, h_s=h)
    )
    sim_s = mono.sim_time_s
    steps = round(sim_s / h)

    with tempfile.TemporaryDirectory() as tmp:
        built = build_fmus(Path(tmp) / "fmus")
        fmus = {
            "plant": built["PowerBalancePlant"],
            "encoders": built["PowerBalanceEncoders"],
            "balancer": built["PowerBalanceBalancer"],
        }
        gains = injector_errors(n, DEFAULT_SEED, DEFAULT_GAIN_STD)
        params = {
            "plant": {f"injector_gain[{i}]": float(g) for i, g in enumerate(gains, 1)},
            "encoders": {"timer_hz": DEFAULT_TIMER_HZ},
            "balancer": {"n_iterations": args.iterations, "a": a},
        }
        record = [("balancer", f"E[{i}]") for i in range(1, n + 1)] + [("balancer", "state")]
        gs = write_default_ssp(Path(tmp) / "gs.ssp", fmus, sim_s + 0.5, params, h)
        jac = write_default_ssp(
            Path(tmp) / "jacobi.ssp", fmus, sim_s + 4 * h, params, h, algorithm="jacobi"
        )
        every = 10 * h  # E changes only when a measurement window closes
        runs = {}
        runs["this master, Gauss-Seidel"] = best_of(
            args.repeat,
            lambda: simulate(
                read_ssp(gs),
                "gauss-seidel",
                record=record,
                record_interval=every,
                stop_when=("balancer", "state", 3),
            ),
        )
        runs["this master, Jacobi"] = best_of(
            args.repeat,
            lambda: simulate(read_ssp(jac), "jacobi", record=record, record_interval=every),
        )
        runs["libcosim"] = best_of(
            args.repeat, lambda: run_libcosim(jac, record=record, record_interval=every)
        )
        toy = toy_costs(Path(tmp), h, args.repeat)

    print(
        f"default case: {n} cylinders, {args.iterations} iterations, h = {h * 1e3:g} ms, "
        f"{sim_s:.3f} s simulated ({steps} steps)"
    )
    print(f"{'run':32s} {'wall [s]':>9s} {'CPU [s]':>8s} {'x real time':>12s}")
    rows = [("monolithic (models.closed_loop)", wall_mono, cpu_mono)] + [
        (label, runs[label][1], runs[label][2])
        for label in ("this master, Gauss-Seidel", "this master, Jacobi", "libcosim")
    ]
    for label, wall, cpu in rows:
        print(f"{label:32s} {wall:9.2f} {cpu:8.2f} {sim_s / wall:12.2f}")
    gs_res, gs_wall, gs_cpu = runs["this master, Gauss-Seidel"]
    _, jac_wall, jac_cpu = runs["this master, Jacobi"]
    _, lib_wall, lib_cpu = runs["libcosim"]
    print("ratios by wall time (by CPU time, which a loaded machine distorts less):")
    print(
        f"  this master (GS) real-time factor: {sim_s / gs_wall:.2f} ({sim_s / gs_cpu:.2f}) "
        "(asked >= 10)"
    )
    print(
        f"  libcosim / this master (Jacobi, same FMUs and step): {lib_wall / jac_wall:.2f} "
        f"({lib_cpu / jac_cpu:.2f}) (asked >= 4)"
    )
    print(
        f"  this master (GS) / monolithic: {gs_wall / wall_mono:.2f} ({gs_cpu / cpu_mono:.2f}) "
        "(asked <= 2)"
    )
    print(
        f"  master overhead over monolithic, CPU: GS {(gs_cpu - cpu_mono) / steps * 1e6:.0f}, "
        f"Jacobi {(jac_cpu - cpu_mono) / steps * 1e6:.0f}, libcosim "
        f"{(lib_cpu - cpu_mono) / steps * 1e6:.0f} us/step"
    )
    print(
        f"trivial FMUs (ramp -> gain -> integrator), per step: this master "
        f"{toy['ours'] * 1e6:.1f} us (Jacobi), libcosim {toy['libcosim'] * 1e6:.1f} us: "
        f"ratio {toy['libcosim'] / toy['ours']:.1f} (CPU {toy['ours cpu'] * 1e6:.1f} vs "
        f"{toy['libcosim cpu'] * 1e6:.1f} us: {toy['libcosim cpu'] / toy['ours cpu']:.1f})"
    )

    E_gs = estimates_per_iteration(gs_res, n)
    print(
        f"GS co-simulation: balancer done at t = {gs_res['time'][-1]:.3f} s "
        f"(monolithic {sim_s:.3f} s), {len(E_gs)} measurements"
    )
    print("k   max |E_cosim - E_mono| / E_bar [%]   std(E_n - E_bar): mono / cosim [J]")
    for k in range(min(len(E_gs), len(mono.E_J))):
        diff = np.max(np.abs(E_gs[k] - mono.E_J[k])) / np.mean(mono.E_J[k]) * 100
        print(
            f"{k}   {diff:12.2e}                        {mono.std_J[k]:9.1f} / {np.std(E_gs[k]):9.1f}"
        )
    ours, theirs = runs["this master, Jacobi"][0], runs["libcosim"][0]
    rel = max(
        np.max(np.abs(ours[c] - theirs[c]) / np.maximum(np.abs(theirs[c]), 1e-300))
        for c in ours.dtype.names
        if c.startswith("balancer.E")
    )
    print(f"Jacobi: this master vs libcosim, max relative difference of E: {rel:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
