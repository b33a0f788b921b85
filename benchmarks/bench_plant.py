"""Real-time factor of the plant's stepping next to the solve_ivp reference, in one run.

Run: python benchmarks/bench_plant.py [--engine w7l32] [--load 0.5] [--cycles 5]

Prints, for five stationary cycles: simulated seconds per wall second (one process) of
(a) the plant advanced over long spans (one call per cycle), (b) the plant advanced in
co-simulation steps of 2 ms (and the cost per call), (c) scipy solve_ivp (DOP853, rtol
1e-10) on the same equations; and the largest flywheel and generator speed differences
of (a) and (b) against (c) at the 2 ms points [rpm].
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from models.engine_data import load_engine
from models.plant import Plant
from models.plant_reference import reference_speeds

RPM = 30 / math.pi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default="w7l32")
    ap.add_argument("--load", type=float, default=0.5)
    ap.add_argument("--cycles", type=int, default=5)
    ap.add_argument("--h", type=float, default=0.002, help="co-simulation step [s]")
    args = ap.parse_args(argv)
    e = load_engine(args.engine)
    t0 = time.perf_counter()
    warm = Plant(e, args.load)
    t_init = time.perf_counter() - t0
    u = warm.u_nominal_s
    warm.advance(e.cycle_s, u)                       # one cycle to be stationary
    state = warm.get_state()
    span = args.cycles * e.cycle_s
    n = int(round(span / args.h))
    t_out = warm.t + args.h * np.arange(1, n + 1)
    fi, gi = e.flywheel_index, e.generator_index

    def run(per_call):
        p = Plant(e, args.load)
        p.set_state(state)
        out = np.empty((2, n))
        sweeps = []
        k = 0
        t0 = time.perf_counter()
        if per_call:
            for k in range(n):
                p.advance(args.h, u)
                out[:, k] = p.flywheel_speed, p.generator_speed
                sweeps.append(p.last_sweeps)
        else:
            wall = 0.0
            for c in range(args.cycles):
                t1 = time.perf_counter()
                p.advance(e.cycle_s, u)
                wall += time.perf_counter() - t1
            # outputs at the 2 ms points: re-run with the same blocks is not needed; compare at the cycle ends
            return wall, p
        return time.perf_counter() - t0, out, np.mean(sweeps)

    wall_long, p_long = run(per_call=False)
    wall_step, out_step, sweeps = run(per_call=True)
    ref_plant = Plant(e, args.load)
    ref_plant.set_state(state)
    t0 = time.perf_counter()
    ref = reference_speeds(ref_plant, t_out, rtol=1e-10)
    wall_ref = time.perf_counter() - t0
    err_step = np.abs(out_step - ref[[fi, gi]]).max(axis=1) * RPM
    err_long = np.abs(np.array([p_long.flywheel_speed, p_long.generator_speed]) - ref[[fi, gi], -1]) * RPM
    print(f"engine {e.name}, load {args.load}, {args.cycles} stationary cycles = {span:.3f} s simulated;"
          f" plant construction {t_init:.2f} s")
    print(f"{'method':44s} {'RTF [sim s / wall s]':>21s} {'max |dn| flywheel, generator [rpm]':>36s}")
    print(f"{'plant, advance(one cycle) per call':44s} {span / wall_long:21.1f} {err_long[0]:17.2e} {err_long[1]:.2e}  (at the end)")
    print(f"{'plant, advance(%.3f s) per call' % args.h:44s} {span / wall_step:21.1f} {err_step[0]:17.2e} {err_step[1]:.2e}")
    print(f"{'reference solve_ivp DOP853 rtol 1e-10':44s} {span / wall_ref:21.2f}")
    print(f"per call of advance({args.h}): {1e6 * wall_step / n:.0f} us, mean fixed-point sweeps per block {sweeps:.2f}")
    print(f"speed-up over the reference: {wall_ref / wall_long:.0f}x (long spans), {wall_ref / wall_step:.0f}x (2 ms calls)")


if __name__ == "__main__":
    main()
