"""Measurement noise: the achieved reduction of the work unbalance against the averaging
length, over several noise seeds (issue 8).

The default case (section 5.1 plant and injector errors, diagonal law eq. (17), mu 0.8,
four iterations, settle 5 cycles) with quantised 167 kHz ticks plus Gaussian timing jitter
of ``--jitter`` s RMS on every event; each seed draws another jitter sequence (and the
same injector errors). For each averaging length the table gives the reduction
1 - std(E_n - E_bar)(4) / std(E_n - E_bar)(0) of the estimate, and of the true indicated
work, as mean, standard deviation, worst over the seeds, and the simulated time needed.

    python studies/noise_vs_averaging.py [--seeds 5] [--cycles 5 10 20 40] [--jitter 3e-6]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from models.balancer import BalancerConfig
from models.closed_loop import default_encoder, default_plant, run_closed_loop
from models.cylinder import cylinder_tables
from models.engine_data import load_engine


def reduction(average_cycles: int, seed: int, jitter_s: float) -> tuple[float, float, float]:
    """(estimated reduction, true reduction, simulated time [s]) of one run."""
    engine = load_engine("w7l32")
    a = engine.injector_rate_kg_s * cylinder_tables(engine, 0.5).work_comb_J_per_kg
    cfg = BalancerConfig(
        estimate="flywheel",  # the paper's estimate, eq. (4) (docs/flexible-shaft.md)
        law="diagonal",
        mu=0.8,
        a_J_per_s=a,
        n_iterations=4,
        settle_cycles=5,
        average_cycles=average_cycles,
        u_min_s=engine.u_min_s,
        u_max_s=engine.u_max_s,
    )
    r = run_closed_loop(
        default_plant(), default_encoder(jitter_s=jitter_s, seed=seed), cfg, reference=False
    )
    return (1 - r.std_J[-1] / r.std_J[0], 1 - r.std_true_J[-1] / r.std_true_J[0], r.sim_time_s)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--cycles", type=int, nargs="+", default=[5, 10, 20, 40])
    parser.add_argument("--jitter", type=float, default=3e-6, help="timing jitter RMS [s]")
    args = parser.parse_args(argv)
    print(
        f"default case, diagonal law, mu 0.8, 4 iterations, 167 kHz ticks + "
        f"{args.jitter * 1e6:g} us jitter, seeds 0..{args.seeds - 1}"
    )
    print(
        f"{'cycles':>6} {'reduction (estimate)':>28} {'reduction (true work)':>28} "
        f"{'simulated':>10} {'wall':>6}"
    )
    for cycles in args.cycles:
        start = time.perf_counter()
        rows = np.array([reduction(cycles, seed, args.jitter) for seed in range(args.seeds)])
        est, true = rows[:, 0], rows[:, 1]
        print(
            f"{cycles:>6} {est.mean():>9.1%} +- {est.std():5.1%} (min {est.min():5.1%})"
            f" {true.mean():>9.1%} +- {true.std():5.1%} (min {true.min():5.1%})"
            f" {rows[0, 2]:>8.1f} s {time.perf_counter() - start:>5.0f} s"
        )


if __name__ == "__main__":
    main()
