"""The quantisation noise floor of E_n and what sets it (timer ticks, 167 kHz, 30 ppm).

1. Where the noise is: the error of E_n - E_bar against ideal sensors over the same
   40-cycle windows of a stationary run, split into the three terms of eq. (2)
   (J_1 phi_f'', C (w_f - w_g), K (phi_f - phi_g)), with both channels quantised, only
   the flywheel ticks, only the generator pulses.
2. Estimator variants on 40-cycle windows, for a few timer errors: the cycle average then
   Fourier analysis (the estimator), one least-squares fit of a truncated Fourier series
   (orders <= 12) plus a cubic drift to all the tick times of the window, and the
   set-membership (Chebyshev centre) fit of the same model, which uses that a floored time
   lies within one count of the truth (bounded, not Gaussian, error). The flywheel series
   of each replaces the estimator's.
3. The noise against the timer error and the window: alpha = frac(counts per cycle) is the
   quantisation phase the timer drifts by from cycle to cycle; averaging C cycles samples
   the phases n alpha mod 1, n < C, and alpha near p / q with a small q gives q clusters
   only (30 ppm: alpha = 0.802, near 4/5, the clusters close after about 0.2 / 0.0016 =
   125 cycles).
4. The closed loop (default case, identified A, four iterations) over injector-error
   seeds and sensor seeds (each draws the counter phase at t = 0, EncoderConfig.timer_phase):
   the reduction of std(E_n - E_bar) for the diagonal and the full-A law at 40 cycles
   and at the default averaging length (BalancerConfig.average_cycles).
5. The same closed loop (injector seed 7) at other timer errors, default window.

    python studies/noise_floor.py [--seeds 6] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from scipy.optimize import linprog

from models.balancer import BalancerConfig
from models.closed_loop import default_encoder, default_plant, run_closed_loop
from models.cycle_average import cycle_speeds
from models.engine_data import load_engine
from models.estimator import EstimatorConfig, estimate_work, tdc_intervals, torque_orders_eq2
from models.orders import interval_work
from models.plant_measurement import measure_plant
from models.sensitivity import identify_on_plant
from models.sensors import EncoderConfig, Events

ENGINE = load_engine("w7l32")
CONFIG = EstimatorConfig()
COUNT_S = 1.0 / default_encoder().timer_hz


def unbalance_error(E, E_ref, E_bar=None):
    """std of the P_ub part of E - E_ref, as a fraction of E_bar (default: mean of E_ref)."""
    d = E - E_ref
    return float(np.std(d - d.mean()) / (np.mean(E_ref) if E_bar is None else E_bar))


def stationary_run(seed, n_cycles):
    plant = default_plant(ENGINE, seed=seed)
    return measure_plant(
        plant, plant.u_nominal_s, (n_cycles + 1.3) * ENGINE.cycle_s, 2e-3, EncoderConfig(ideal=True)
    )


def windows(events, n_cycles, count):
    cams = events.cam_s
    period = (cams[-1] - cams[0]) / (cams.size - 1)
    return [
        events.between(cams[i * n_cycles], cams[(i + 1) * n_cycles] + 0.25 * period)
        for i in range(count)
    ]


def work_from_speeds(
    speeds,
    J=ENGINE.flywheel_inertia_kg_m2,
    K=ENGINE.coupling_stiffness_Nm_rad,
    C=ENGINE.coupling_damping_Nms_rad,
):
    m = torque_orders_eq2(speeds, J, K, C, CONFIG.cutoff_harmonic)
    return interval_work(m, *tdc_intervals(ENGINE))


def term_works(events):
    s = cycle_speeds(events, CONFIG.encoder, None)
    return np.array(
        [
            work_from_speeds(s),
            work_from_speeds(s, K=0, C=0),
            work_from_speeds(s, J=0, K=0),
            work_from_speeds(s, J=0, C=0),
        ]
    )


def where_the_noise_is(run, quantised, n_win=2):
    print(
        "\n1. Error of E_n - E_bar against ideal sensors [% of E_bar], 40-cycle windows, "
        f"RMS over {n_win} windows; terms of eq. (2)"
    )
    print(f"{'quantised channels':<22} {'E_n':>7} {'J phi_f':>8} {'C dw':>7} {'K dphi':>7}")
    ideal, q = run.events, quantised.events
    cases = (
        ("both", q),
        (
            "flywheel only",
            Events(q.flywheel_s, ideal.generator_s, q.cam_s, ideal.generator_index_s),
        ),
        (
            "generator only",
            Events(ideal.flywheel_s, q.generator_s, ideal.cam_s, q.generator_index_s),
        ),
    )
    ref = [term_works(w) for w in windows(ideal, 40, n_win)]
    for label, ev in cases:
        err = np.array(
            [
                [unbalance_error(a, b, r[0].mean()) for a, b in zip(term_works(w), r)]
                for w, r in zip(windows(ev, 40, n_win), ref)
            ]
        )
        rms = np.sqrt(np.mean(err**2, axis=0))
        print(f"{label:<22} " + " ".join(f"{x:7.3%}" for x in rms))


def _tick_design(n_ticks, per_cycle, harmonics, degree=3):
    j = np.arange(n_ticks)
    x = 2.0 * j / (n_ticks - 1) - 1.0
    cols = [np.polynomial.legendre.legval(x, np.eye(degree + 1)[d]) for d in range(degree + 1)]
    for k in range(1, harmonics + 1):
        cols += [np.cos(2 * np.pi * k * j / per_cycle), np.sin(2 * np.pi * k * j / per_cycle)]
    return np.column_stack(cols)


def fitted_speeds(events, method, harmonics=24, degree=3):
    """The estimator's cycle speeds with the flywheel series replaced by a fit to all ticks."""
    s = cycle_speeds(events, CONFIG.encoder, None)
    p = 2 * CONFIG.encoder.flywheel_ticks_per_rev
    first = np.searchsorted(events.flywheel_s, s.t_start_s)
    t = events.flywheel_s[first : first + s.cycles * p + 1]
    D = _tick_design(t.size, p, harmonics, degree)
    c = (t - t[0]) / COUNT_S  # counts
    x = np.linalg.lstsq(D, c, rcond=None)[0]
    if method == "chebyshev":
        r = c - D @ x  # truth in [r, r + 1) counts
        n, m = D.shape
        norm = np.linalg.norm(D, axis=1)[:, None]
        res = linprog(
            np.r_[np.zeros(m), -1.0],
            A_ub=np.block([[D, norm], [-D, norm]]),
            b_ub=np.r_[r + 1.0, -r],
            bounds=[(None, None)] * m + [(0, None)],
            method="highs",
        )
        x = x + res.x[:m]
    a, b = x[degree + 1 :: 2], x[degree + 2 :: 2]
    orders = np.zeros_like(s.time_orders_s)
    orders[1 : harmonics + 1] = (a - 1j * b) / 2 * COUNT_S
    return dataclasses.replace(s, time_orders_s=orders)


def estimator_variants(run, ppms, n_win=4):
    print(
        f"\n2. RMS error of E_n - E_bar [% of E_bar], {n_win} windows of 40 cycles, both channels "
        "quantised, flywheel series from:"
    )
    methods = (
        ("cycle average (estimator)", lambda w: cycle_speeds(w, CONFIG.encoder, None)),
        ("LS fit, all ticks", lambda w: fitted_speeds(w, "lsq")),
        ("set membership", lambda w: fitted_speeds(w, "chebyshev")),
    )
    print(f"{'timer error':>12} " + " ".join(f"{label:>26}" for label, _ in methods))
    ref = [estimate_work(w, ENGINE).E_J for w in windows(run.events, 40, n_win)]
    for ppm in ppms:
        qw = windows(run.with_encoder(EncoderConfig(timer_error_ppm=ppm)).events, 40, n_win)
        row = []
        for _, speeds in methods:
            err = [unbalance_error(work_from_speeds(speeds(w)), r) for w, r in zip(qw, ref)]
            row.append(np.sqrt(np.mean(np.square(err))))
        print(f"{ppm:>8g} ppm " + " ".join(f"{x:26.3%}" for x in row), flush=True)


def noise_vs_timer(run, ppms, lengths):
    counts = ENGINE.cycle_s * default_encoder().timer_hz
    print(
        f"\n3. RMS error of E_n - E_bar [% of E_bar] against the ideal-sensor estimate, windows "
        f"of C cycles from {run.events.cam_s.size - 1} cycles; alpha = frac(counts per cycle)"
    )
    print(f"{'timer error':>12} {'alpha':>6} " + " ".join(f"{'C=' + str(c):>7}" for c in lengths))
    n_run = run.events.cam_s.size - 1
    ref = {
        c: [estimate_work(w, ENGINE).E_J for w in windows(run.events, c, n_run // c)]
        for c in lengths
    }
    for ppm in ppms:
        q = run.with_encoder(EncoderConfig(timer_error_ppm=ppm)).events
        row = []
        for c in lengths:
            err = [
                unbalance_error(estimate_work(w, ENGINE).E_J, r)
                for w, r in zip(windows(q, c, n_run // c), ref[c])
            ]
            row.append(np.sqrt(np.mean(np.square(err))))
        alpha = (counts * (1 + 1e-6 * ppm)) % 1.0
        print(f"{ppm:>8g} ppm {alpha:6.3f} " + " ".join(f"{x:7.3%}" for x in row), flush=True)


def closed_loop_seeds(seeds, lengths):
    print(
        "\n4. Closed loop, default case (w7l32, 50 % load, 30 ppm, settle 3), reduction of "
        "std(E_n - E_bar) after 4 iterations; A identified on each plant (ideal sensors)"
    )
    print(
        f"{'injector seed':>13} {'sensor seed':>11} {'phase':>6} {'std(0)':>7} "
        + " ".join(
            f"{law[:4] + ' C=' + str(c):>11}" for c in lengths for law in ("diagonal", "full")
        )
    )
    table = []
    for i, seed in enumerate(seeds):
        sensor_seed = i
        phase = float(np.random.default_rng(sensor_seed).uniform())
        enc = default_encoder(timer_phase=phase)
        A = identify_on_plant(
            default_plant(ENGINE, seed=seed),
            default_encoder(ideal=True),
            rel_step=0.05,
            settle_cycles=20,
            average_cycles=2,
        ).A_J_per_s
        row, std0 = [], np.nan
        for c in lengths:
            for law in ("diagonal", "full"):
                cfg = BalancerConfig(
                    estimate="flywheel",  # the paper's estimate, eq. (4)
                    law=law,
                    A=A,
                    average_cycles=c,
                    u_min_s=ENGINE.u_min_s,
                    u_max_s=ENGINE.u_max_s,
                )
                r = run_closed_loop(default_plant(ENGINE, seed=seed), enc, cfg, reference=False)
                std0 = r.std_J[0] / r.E_J[0].mean()
                row.append(1 - r.reduction[-1])
        table.append(row)
        print(
            f"{seed:>13} {sensor_seed:>11} {phase:6.3f} {std0:7.2%} "
            + " ".join(f"{x:11.1%}" for x in row),
            flush=True,
        )
    t = np.array(table)
    for name, f in (("min", np.min), ("median", np.median), ("max", np.max)):
        print(f"{name:>40} " + " ".join(f"{x:11.1%}" for x in f(t, axis=0)))


def closed_loop_timers(ppms, seed=7):
    average = BalancerConfig.average_cycles
    print(
        f"\n5. Closed loop, injector seed {seed}, other timer errors, {average}-cycle windows: "
        "reduction after 4 iterations"
    )
    print(f"{'timer error':>12} {'alpha':>6} {'diagonal':>9} {'full':>9}")
    A = identify_on_plant(
        default_plant(ENGINE, seed=seed),
        default_encoder(ideal=True),
        rel_step=0.05,
        settle_cycles=20,
        average_cycles=2,
    ).A_J_per_s
    counts = ENGINE.cycle_s * default_encoder().timer_hz
    for ppm in ppms:
        row = []
        for law in ("diagonal", "full"):
            cfg = BalancerConfig(
                estimate="flywheel", law=law, A=A, u_min_s=ENGINE.u_min_s, u_max_s=ENGINE.u_max_s
            )
            r = run_closed_loop(
                default_plant(ENGINE, seed=seed),
                default_encoder(timer_error_ppm=ppm),
                cfg,
                reference=False,
            )
            row.append(1 - r.reduction[-1])
        alpha = (counts * (1 + 1e-6 * ppm)) % 1.0
        print(f"{ppm:>8g} ppm {alpha:6.3f} " + " ".join(f"{x:9.1%}" for x in row), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6, help="closed-loop seed pairs")
    ap.add_argument(
        "--quick", action="store_true", help="parts 1 to 3 on shorter runs, 3 seed pairs"
    )
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    default_c = BalancerConfig.average_cycles
    run = stationary_run(7, 120 if a.quick else 240)
    where_the_noise_is(run, run.with_encoder(default_encoder()))
    estimator_variants(run, (30, 28, 23.1, 50), 2 if a.quick else 4)
    noise_vs_timer(
        run,
        (0, 7.5, 12.5, 23.1, 25, 28, 30, 32, 37.5, 50),
        (40, 120) if a.quick else (40, 80, 120, 240),
    )
    closed_loop_seeds((7, 1, 2, 3, 4, 5, 8, 9)[: 3 if a.quick else a.seeds], (40, default_c))
    closed_loop_timers((23.1,) if a.quick else (23.1, 26, 28, 32, 34, 25, 12.5))
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
