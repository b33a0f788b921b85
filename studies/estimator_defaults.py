"""Measurements that choose the estimator's defaults (cut-off order, averaging length).

1. Spread of E_n, (max - min) / E_bar, with equal cylinders and ideal sensors, against the
   cut-off order ("raw" = every order below the Nyquist order of the ticks), next to the
   spread of the plant's true torque into the flywheel integrated the same way and of the
   true indicated work (zero: the cylinders are equal).
2. Noise of E_n against the number of averaged cycles with quantised ticks (167 kHz), as
   the RMS error against the ideal-sensor estimate of the same run, for an exact timer and
   for timers with a crystal frequency error (what a real timer has).
3. The response matrix to a +5 % fuel step on each cylinder in turn, estimated at the
   flywheel (columns: stepped cylinder, rows: estimated E_n change) against the true
   indicated work change, for a few cut-offs; and its diagonal margin.
4. The encoder's interpolation error against the communication step: ticks found by cubic
   Hermite interpolation between plant samples h apart, against those from 0.5 ms samples
   of the same run (largest tick time error, and the change of E_n).

    python studies/estimator_defaults.py [--engine w7l32] [--cycles 80] [--quick]

Each plant run is stationary from its first cycle (Plant starts on its periodic solution),
and a fuel step is taken as the difference of two stationary runs.

What it showed (w7l32 and w6l32, 50 % load) and the defaults taken from it:
- cut-off 3.0 orders (EstimatorConfig.cutoff_order): the equal-cylinder spread falls from
  22 % raw to 5.5 % (w7l32; 40 % to 10 % for w6l32), the estimate follows the true flywheel
  torque at every cut-off, the response matrix keeps its largest diagonal margin (0.60;
  0.66 for w6l32), and 3.0 holds every order below the ignition order of both engines
  (the ignition order adds nothing to E_n). Higher cut-offs bring in the crankshaft modes
  (spread 14 % at 4.0, 25 % at 6.0), lower ones spread each cylinder's work over its
  neighbours (margin 0.45 at 1.5).
- averaging: with quantised ticks the RMS error of E_n falls from about 2.6 % of E_bar for
  one cycle to 0.3 % for 20 (timer with a crystal error of 10 to 100 ppm), about a tenth of
  the response to a 5 % fuel step (0.72 x 2.16 kJ). An exact 167 kHz timer is commensurate
  with the synchronous cycle and keeps a fixed 2.5 % error whatever the averaging, hence
  EncoderConfig.timer_error_ppm = 30 by default. How fast the error falls with more cycles
  depends on the timer's drift per cycle (studies/noise_floor.py): at 30 ppm it stays near
  0.3 % up to 40 cycles and reaches 0.03 % at 120, the balancer's default window.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from models.engine_data import load_engine
from models.estimator import EstimatorConfig, estimate_work, tdc_intervals
from models.orders import interval_work
from models.plant import Plant
from models.plant_measurement import measure_plant
from models.sensors import EncoderConfig

LOAD = 0.5
IDEAL = EncoderConfig(ideal=True)


def stationary_run(engine, n_cycles, fuel_gain=None, step_s=2e-3):
    plant = Plant(engine, LOAD, injector_gain=fuel_gain)
    return measure_plant(plant, plant.u_nominal_s, (n_cycles + 1.3) * engine.cycle_s, step_s, IDEAL)


def spread(e):
    return float(np.ptp(e) / np.mean(e))


def spread_vs_cutoff(engine, cutoffs):
    run = stationary_run(engine, 4)
    window = run.window(0, 4)
    nyquist_k = 2 * EncoderConfig().flywheel_ticks_per_rev // 2 - 1
    print(
        f"\n1. Spread (max - min) / E_bar of E_n, equal cylinders, ideal sensors, {engine.name}, "
        f"{LOAD:.0%} load (true indicated work spread {spread(run.indicated_work_J):.2e})"
    )
    print(f"{'cut-off order':>14} {'estimate':>10} {'true torque':>12} {'E_bar [kJ]':>11}")
    for co in cutoffs:
        est = estimate_work(window, engine, EstimatorConfig(cutoff_order=co))
        true_orders = run.true_torque_orders(est.speeds.t_start_s, est.cycles, est.cutoff_harmonic)
        e_true = interval_work(true_orders, *tdc_intervals(engine))
        label = f"{co:g}" + (" (raw)" if est.cutoff_harmonic == nyquist_k else "")
        print(
            f"{label:>14} {spread(est.E_J):10.2%} {spread(e_true):12.2%} {np.mean(est.E_J) / 1e3:11.2f}"
        )


def noise_vs_cycles(engine, cutoff, n_cycles, cycle_counts, timers_ppm):
    run = stationary_run(engine, n_cycles)
    config = EstimatorConfig(cutoff_order=cutoff)
    ref = estimate_work(run.window(0, n_cycles), engine, config).E_J
    e_bar = np.mean(ref)
    print(
        f"\n2. RMS error of E_n against the ideal-sensor estimate, % of E_bar = {e_bar / 1e3:.2f} kJ, "
        f"167 kHz timer, cut-off {cutoff:g}, {engine.name}; windows of C cycles from {n_cycles} cycles"
    )
    print(f"{'timer error':>12} " + " ".join(f"{'C=' + str(c):>8}" for c in cycle_counts))
    for ppm in timers_ppm:
        seen = run.with_encoder(EncoderConfig(timer_error_ppm=ppm))
        row = []
        for c in cycle_counts:
            est = np.array(
                [
                    estimate_work(seen.window(i * c, c), engine, config).E_J
                    for i in range(n_cycles // c)
                ]
            )
            row.append(np.sqrt(np.mean((est - ref) ** 2)) / e_bar)
        print(f"{ppm:>8g} ppm " + " ".join(f"{r:8.3%}" for r in row))


def step_matrix(engine, cutoffs, n_cycles):
    n = engine.n_cyl
    base = stationary_run(engine, n_cycles)
    steps = []
    for j in range(n):
        gain = np.ones(n)
        gain[j] = 1.05
        steps.append(stationary_run(engine, n_cycles, gain))
    for co in cutoffs:
        config = EstimatorConfig(cutoff_order=co)
        e0 = estimate_work(base.window(0, n_cycles), engine, config).E_J
        d_est = np.column_stack(
            [estimate_work(s.window(0, n_cycles), engine, config).E_J - e0 for s in steps]
        )
        d_true = np.column_stack([s.indicated_work_J - base.indicated_work_J for s in steps])
        scale = np.diag(d_true)
        rel = d_est / scale[None, :]
        off = rel - np.diag(np.diag(rel))
        margin = np.min(np.diag(rel) - np.max(np.abs(off), axis=0))
        print(
            f"\n3. +5 % fuel on cylinder j (columns), estimated dE_n / true dW_j (rows n), cut-off "
            f"{co:g}, {engine.name}; true dW_j = {np.mean(scale):.0f} J, true off-diagonal "
            f"{np.max(np.abs(d_true - np.diag(scale))):.1e} J"
        )
        print("      " + " ".join(f"{'j=' + str(j + 1):>7}" for j in range(n)))
        for i in range(n):
            print(f"n={i + 1:<3} " + " ".join(f"{rel[i, j]:7.3f}" for j in range(n)))
        print(
            f"diagonal margin min_j (A_jj - max_n!=j |A_nj|) = {margin:.3f}; rises most for the "
            f"stepped cylinder: {bool(np.all(np.argmax(d_est, axis=0) == np.arange(n)))}"
        )


def step_error(engine, steps_ms):
    run = stationary_run(engine, 3, step_s=5e-4)
    config = EstimatorConfig()
    e_ref = estimate_work(run.window(0, 3), engine, config).E_J
    print(
        f"\n4. Encoder interpolation error against the communication step h, {engine.name} "
        "(reference: samples 0.5 ms apart)"
    )
    print(f"{'h [ms]':>7} {'tick error [s]':>15} {'max |dE_n| / E_bar':>19}")
    for h_ms in steps_ms:
        sub = int(round(h_ms / 0.5))
        coarse = dataclasses.replace(
            run,
            t_s=run.t_s[::sub],
            flywheel_angle_rad=run.flywheel_angle_rad[::sub],
            flywheel_speed_rad_s=run.flywheel_speed_rad_s[::sub],
            generator_angle_rad=run.generator_angle_rad[::sub],
            generator_speed_rad_s=run.generator_speed_rad_s[::sub],
        ).with_encoder(IDEAL)
        n = min(coarse.events.flywheel_s.size, run.events.flywheel_s.size)
        tick = np.max(np.abs(coarse.events.flywheel_s[:n] - run.events.flywheel_s[:n]))
        e = estimate_work(coarse.window(0, 3), engine, config).E_J
        print(f"{h_ms:7g} {tick:15.2e} {np.max(np.abs(e - e_ref)) / np.mean(e_ref):19.2e}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--engine", default="w7l32")
    ap.add_argument("--cycles", type=int, default=80, help="cycles of the noise run")
    ap.add_argument("--quick", action="store_true", help="fewer cut-offs and cycles")
    args = ap.parse_args()
    engine = load_engine(args.engine)
    t0 = time.perf_counter()
    nyq = EncoderConfig().flywheel_ticks_per_rev / 2 - 0.5
    spread_vs_cutoff(engine, [nyq, 10, 6, 4.5, 4, 3.5, 3, 2.5, 2, 1.5, 1])
    counts = (1, 2, 5, 10, 20, 40)
    noise_vs_cycles(
        engine,
        3.0,
        40 if args.quick else args.cycles,
        counts[:-1] if args.quick else counts,
        (0, 10, 30, 50, 100),
    )
    step_matrix(engine, (1.5, 3.0) if args.quick else (1.5, 2.5, 3.0, 4.5), 3)
    step_error(engine, (1, 2, 4, 5))
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
