"""Measurements that choose the balancer's settle and average cycles (and the timer offset).

1. Settling: the diagonal law with ideal sensors (no noise) for several settle_cycles:
   the unbalance after each iteration; a settle long enough makes it independent of it.
2. Averaging: the same with quantised timer ticks for several average_cycles, next to
   the ideal-sensor estimate over the same windows (the measurement error).
3. Timer: a 167 kHz timer exactly commensurate with the grid-locked cycle against timers
   with a crystal frequency error, default windows (BalancerConfig.average_cycles).
   studies/noise_floor.py explains the averaging length: how the timer's quantisation
   phase drifts from cycle to cycle.

    python studies/balancer_defaults.py [--iterations 4]
"""

from __future__ import annotations

import argparse
import time

from models.balancer import BalancerConfig
from models.closed_loop import default_encoder, default_plant, run_closed_loop
from models.engine_data import load_engine
from models.sensitivity import model_sensitivity


def run(engine, A, encoder, settle, average, iterations):
    cfg = BalancerConfig(
        estimate="flywheel",  # the paper's estimate, eq. (4) (docs/flexible-shaft.md)
        law="diagonal",
        mu=1.0,
        A=A,
        n_iterations=iterations,
        settle_cycles=settle,
        average_cycles=average,
    )
    t0 = time.perf_counter()
    r = run_closed_loop(default_plant(engine), encoder, cfg)
    return r, time.perf_counter() - t0


def row(label, r, wall):
    E_bar = r.E_J[0].mean()
    est = " ".join(f"{x:5.2f}" for x in 100 * r.std_J / E_bar)
    ref = " ".join(f"{x:5.2f}" for x in 100 * r.std_ref_J / E_bar)
    print(f"{label:<26} {est}  | {ref}  | {1 - r.reduction[-1]:6.1%} {wall:6.1f}")


def header(title, n):
    ks = " ".join(f"{'k=' + str(k):>5}" for k in range(n + 1))
    print(
        f"\n{title}\n{'':<26} std(E_n - E_bar) / E_bar [%], estimate {ks} | ideal-sensor "
        f"estimate, same windows | reduction, wall [s]"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=4)
    a = ap.parse_args(argv)
    e = load_engine("w7l32")
    A = model_sensitivity(e, 0.5).A_J_per_s
    n = a.iterations
    header("1. settle cycles, ideal sensors, 4-cycle windows", n)
    for settle in (0, 1, 3, 5, 10):
        row(f"settle {settle}", *run(e, A, default_encoder(ideal=True), settle, 4, n))
    header("2. average cycles, quantised ticks (timer error 30 ppm), settle 5", n)
    for avg in (10, 20, 40, 80, 120):
        row(f"average {avg}", *run(e, A, default_encoder(), 5, avg, n))
    average = BalancerConfig.average_cycles
    header(f"3. timer frequency error, settle 5, average {average}", n)
    for ppm in (0.0, 13.7, 23.1, 30.0):
        row(
            f"167 kHz {ppm:+g} ppm", *run(e, A, default_encoder(timer_error_ppm=ppm), 5, average, n)
        )


if __name__ == "__main__":
    main()
