"""Real-time factor of the plant's stepping next to the solve_ivp reference, in one run.

Run: python benchmarks/bench_plant.py [--engine w7l32] [--load 0.5] [--cycles 5] [--repeat 3] [--block-s B] [--step-s S]

From one stationary state, over `cycles` engine cycles, prints the real-time factor
(simulated seconds per CPU second of this process on one core: BLAS threads are limited
to one and the CPU time is used, so that a shared, busy machine does not distort it;
best of `repeat` runs) of
  (a) the plant advanced over long spans (one call per cycle),
  (b) the plant advanced in co-simulation steps of h = 2 ms, also after a +5 % step of one
      cylinder's injection (the sweeps then need more iterations for a few cycles),
  (c) scipy solve_ivp (DOP853, rtol 1e-10) on the same equations,
with the largest flywheel and generator speed differences of (a) and (b) from (c) [rpm],
the cost per call of advance(h) and the mean number of fixed-point sweeps per block.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, before numpy loads

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from models.engine_data import load_engine  # noqa: E402
from models.plant import Plant  # noqa: E402
from models.plant_reference import reference_speeds  # noqa: E402

RPM = 30 / math.pi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default="w7l32")
    ap.add_argument("--load", type=float, default=0.5)
    ap.add_argument("--cycles", type=int, default=5)
    ap.add_argument("--h", type=float, default=0.002, help="co-simulation step [s]")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--block-s", type=float, default=None, help="Plant block_s [s] (default: the Plant's)"
    )
    ap.add_argument(
        "--step-s", type=float, default=None, help="Plant step_s [s] (default: the Plant's)"
    )
    args = ap.parse_args(argv)
    e = load_engine(args.engine)
    t0 = time.process_time()
    options = {
        k: v for k, v in (("block_s", args.block_s), ("step_s", args.step_s)) if v is not None
    }
    plant = Plant(e, args.load, **options)
    t_init = time.process_time() - t0
    u = plant.u_nominal_s
    plant.advance(e.cycle_s, u)  # one cycle more on the stationary orbit
    state = plant.get_state()
    span = args.cycles * e.cycle_s
    n = int(round(span / args.h))
    fi, gi = e.flywheel_index, e.generator_index
    u_step = u.copy()
    u_step[0] *= 1.05

    def long_spans():
        plant.set_state(state)
        t1 = time.process_time()
        for _ in range(args.cycles):
            plant.advance(e.cycle_s, u)
        return (
            time.process_time() - t1,
            np.array([plant.flywheel_speed, plant.generator_speed])[:, None],
            0.0,
        )

    def short_steps(command):
        plant.set_state(state)
        out = np.empty((2, n))
        sweeps = 0
        t1 = time.process_time()
        for k in range(n):
            plant.advance(args.h, command)
            out[:, k] = plant.flywheel_speed, plant.generator_speed
            sweeps += plant.last_sweeps
        return time.process_time() - t1, out, sweeps / n

    def best(fn, *a):
        runs = [fn(*a) for _ in range(args.repeat)]
        return min(r[0] for r in runs), runs[0][1], runs[0][2]

    wall_long, out_long, _ = best(long_spans)
    wall_step, out_step, _ = best(short_steps, u)
    wall_trans, _, _ = best(short_steps, u_step)
    plant.set_state(state)
    t1 = time.process_time()
    ref = reference_speeds(plant, plant.t + args.h * np.arange(1, n + 1), rtol=1e-10)[[fi, gi]]
    wall_ref = time.process_time() - t1
    # sweeps per block: count blocks, not calls
    plant.set_state(state)
    blocks = sweeps = 0
    for _ in range(n):
        before = plant._blk
        plant.advance(args.h, u)
        if plant._blk is not before:
            blocks, sweeps = blocks + 1, sweeps + plant.last_sweeps
    err_long = np.abs(out_long[:, 0] - ref[:, -1]) * RPM
    err_step = np.abs(out_step - ref).max(axis=1) * RPM
    print(
        f"engine {e.name}, load {args.load}, {args.cycles} stationary cycles = {span:.3f} s simulated; "
        f"internal step {plant.step_s * 1e3:.3f} ms, block {plant.block_s * 1e3:.0f} ms; "
        f"construction {t_init:.2f} s"
    )
    print(
        f"{'method':46s} {'RTF':>8s}   max |dn| flywheel, generator [rpm]   (RTF: simulated s per CPU s)"
    )
    print(
        f"{'plant, advance(one cycle) per call':46s} {span / wall_long:8.1f}   {err_long[0]:.2e}  {err_long[1]:.2e}"
        "  (at the end)"
    )
    print(
        f"{f'plant, advance({args.h} s) per call':46s} {span / wall_step:8.1f}   {err_step[0]:.2e}  {err_step[1]:.2e}"
    )
    print(f"{f'plant, advance({args.h} s), after +5 % u[1] step':46s} {span / wall_trans:8.1f}")
    print(f"{'reference solve_ivp DOP853 rtol 1e-10':46s} {span / wall_ref:8.2f}")
    print(
        f"cost per call of advance({args.h}): {1e6 * wall_step / n:.0f} us stationary, "
        f"{1e6 * wall_trans / n:.0f} us after the step; mean sweeps per block {sweeps / max(blocks, 1):.2f}"
    )
    print(
        f"plant / reference speed: {wall_ref / wall_long:.0f}x (long spans), {wall_ref / wall_step:.0f}x ({args.h} s calls)"
    )


if __name__ == "__main__":
    main()
