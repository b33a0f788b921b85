"""The examples of section 5 of the paper, reproduced in one process (no FMI), as a table.

Default case (section 5.1, the `paper` scenario's injectors): engine w7l32 at 50 % load,
injector gains models.closed_loop.PAPER_INJECTOR_GAIN (or, with --seed, seeded random gain
errors of std DEFAULT_GAIN_STD), four iterations, quantised timer-tick sensors (167 kHz, 40 flywheel ticks and 120
generator pulses per revolution), settle 3 cycles, average 120 cycles per measurement
(BalancerConfig defaults; 120 cycles for the timer's quantisation, studies/noise_floor.py).
Prints:

1. the sensitivity A identified on the plant (one cylinder at a time, combustion part
   only) against the model, and its structure (diagonal, overlap A_n,n-1, rest);
2. per law, per iteration k: E_n / E_bar, std(E_n - E_bar) of the estimate, of an
   ideal-sensor estimate over the same windows and of the true indicated work, the total
   work, and the torque order magnitudes below ignition frequency (Fig. 2, 3, 5);
3. the linear-plant check of (1 - mu)^k, the rigid-shaft variant with identical
   cylinders, time- against frequency-domain balancing side by side, and mu near 2;
4. the checks the issue asks for, PASS or FAIL.

    python studies/paper_table.py [--average 120] [--settle 3] [--seed 7]

The sensitivity A is identified on the plant here; the `paper` scenario takes it from the
model (models.sensitivity.model_sensitivity), so its figures differ slightly.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from models.balancer import BalancerConfig
from models.balancing import diagonal_convergence_factor, diagonal_mu_limit
from models.closed_loop import (
    DEFAULT_GAIN_STD,
    DEFAULT_STEP_S,
    PAPER_INJECTOR_GAIN,
    default_encoder,
    default_plant,
    run_closed_loop,
)
from models.engine_data import load_engine
from models.plant import Plant
from models.sensitivity import identify_on_plant, model_sensitivity, sensitivity_structure

LOAD = 0.5
LOW = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
CHECKS = []


def check(name, ok, detail):
    CHECKS.append((name, bool(ok), detail))


def identify(plant, ideal=True):
    """A by perturbation on the plant: +5 % u on one cylinder at a time, settled 20 cycles."""
    return identify_on_plant(
        plant, default_encoder(ideal=ideal), rel_step=0.05, settle_cycles=20, average_cycles=2
    )


def kJ_per_100(sens_matrix, u_nom):
    return sens_matrix * u_nom * 1e-3


def print_A(title, A, firing, u_nom):
    print(f"\n{title}  [kJ per 100 % change of u_n]; rows E_m, columns u_n (cylinder number)")
    for row in kJ_per_100(A, u_nom):
        print("   " + " ".join(f"{x:6.2f}" for x in row))
    print("   " + sensitivity_structure(A, firing).summary(u_nom * 1e-3, "kJ/100%"))


def print_run(title, r):
    n = r.E_J.shape[1]
    E_bar0 = r.E_J[0].mean()
    print(f"\n{title}: law {r.law}, mu = {r.mu:g}; simulated {r.sim_time_s:.1f} s")
    print(
        f"  {'k':>2} "
        + " ".join(f"{'E' + str(c + 1) + '/Eb':>7}" for c in range(n))
        + f" | {'std est':>7} {'ideal':>6} {'true':>6} [% mean] | {'E_tot':>7} {'true':>7} [kJ]"
        + " | orders "
        + " ".join(f"{o:g}" for o in r.orders)
        + " [kNm, ideal sensors]"
    )
    for k in range(r.E_J.shape[0]):
        E = r.E_J[k]
        print(
            f"  {k:>2} "
            + " ".join(f"{x:7.4f}" for x in E / E.mean())
            + f" | {100 * r.std_J[k] / E_bar0:7.2f} {100 * r.std_ref_J[k] / E_bar0:6.2f}"
            f" {100 * r.std_true_J[k] / r.E_true_J[0].mean():6.2f}         "
            f" | {r.total_J[k] / 1e3:7.2f} {r.total_true_J[k] / 1e3:7.2f}     "
            " | " + " ".join(f"{x:5.3f}" for x in r.order_amplitude_ref_Nm[k] / 1e3)
        )
    dE = np.max(np.abs(r.total_J / r.total_J[0] - 1))
    print(
        f"  reduction of std(E_n - E_bar): {1 - r.reduction[-1]:.1%} (estimate), "
        f"{1 - r.std_ref_J[-1] / r.std_ref_J[0]:.1%} (ideal sensors), true indicated work "
        f"{1 - r.std_true_J[-1] / r.std_true_J[0]:.1%}; largest change of E_tot {dE:.2%}; "
        f"injection limits {_limits(r)}"
    )
    print(f"  {r.convergence_note()}")


def _limits(r):
    if not r.limits_bound:
        return "did not bind"
    held = {k: (np.flatnonzero(b) + 1).tolist() for k, b in enumerate(r.bound) if b.any()}
    return (
        f"BOUND (update k: cylinders held {held}; step scale {np.round(r.step_scale, 2).tolist()})"
    )


def config(law, sens, mu=1.0, orders=LOW, **kw):
    k = [int(round(2 * o)) for o in orders]
    return BalancerConfig(
        estimate="flywheel",  # the paper's estimate, eq. (4) (docs/flexible-shaft.md)
        law=law,
        mu=mu,
        A=sens.A_J_per_s,
        S_orders=sens.S_orders[k],
        orders=tuple(orders),
        **kw,
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settle", type=int, default=BalancerConfig.settle_cycles)
    ap.add_argument("--average", type=int, default=BalancerConfig.average_cycles)
    ap.add_argument(
        "--seed", type=int, default=None, help="seeded random gains instead of the paper's"
    )
    ap.add_argument("--iterations", type=int, default=4)
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    e = load_engine("w7l32")
    firing = e.firing_order
    cyc = dict(
        settle_cycles=a.settle,
        average_cycles=a.average,
        n_iterations=a.iterations,
        u_min_s=e.u_min_s,
        u_max_s=e.u_max_s,
    )

    def plant(engine):
        """The plant of the case: the paper's injector gains, or seeded ones with --seed."""
        if a.seed is None:
            return Plant(engine, LOAD, injector_gain=PAPER_INJECTOR_GAIN)
        return default_plant(engine, LOAD, seed=a.seed)

    plant0 = plant(e)
    u_nom = float(plant0.u_nominal_s[0])
    gains = (
        "of the paper case"
        if a.seed is None
        else f"1 + e_n (std {DEFAULT_GAIN_STD:g}, seed {a.seed})"
    )
    print(
        f"Engine {e.name}, {e.speed_rpm:g} rpm, load {LOAD:.0%}, injector gains {gains}: "
        f"{np.round(plant0.gain, 4).tolist()}"
    )
    print(
        f"u_nominal = {u_nom * 1e3:.4f} ms; settle {a.settle} cycles, average {a.average} "
        f"cycles, communication step {DEFAULT_STEP_S * 1e3:g} ms; sensors: 167 kHz timer "
        f"(30 ppm error), 40 ticks/rev, 120 generator pulses/rev"
    )

    # ---------------------------------------------------------------- 1. sensitivity
    sens = identify(plant0)
    model = model_sensitivity(e, LOAD, injector_gain=plant0.gain)
    print_A("A identified on the plant (ideal sensors)", sens.A_J_per_s, firing, u_nom)
    print_A(
        "A from the model (gas torque, linear shaft, eq. (2), same injector gains)",
        model.A_J_per_s,
        firing,
        u_nom,
    )
    diff = np.max(np.abs(sens.A_J_per_s - model.A_J_per_s)) / np.mean(np.diag(sens.A_J_per_s))
    print(
        f"   largest |A_plant - A_model| = {diff:.2%} of the mean diagonal; true indicated "
        f"work: diagonal only, {np.mean(np.diag(sens.A_true_J_per_s)) * u_nom * 1e-3:.2f} "
        "kJ/100% (the flywheel estimate spreads it over the neighbours)"
    )
    print(
        f"   diagonal law on this A: contraction per iteration "
        f"{diagonal_convergence_factor(sens.A_J_per_s, 1.0):.3f} at mu = 1, converges for "
        f"mu < {min(diagonal_mu_limit(sens.A_J_per_s), 2.0):.3f}"
    )

    # ---------------------------------------------------------------- 2. default case
    runs = {}
    for key, title, cfg, ideal in (
        ("diag", "Diagonal law eq. (17), Fig. 2/3 case", config("diagonal", sens, **cyc), False),
        ("full", "Full-A law eq. (14)", config("full", sens, **cyc), False),
        (
            "diag_ideal",
            "Diagonal law, ideal sensors (noise-free simulation)",
            config("diagonal", sens, **cyc),
            True,
        ),
        ("full_ideal", "Full-A law, ideal sensors", config("full", sens, **cyc), True),
        (
            "orders",
            "Frequency-domain law, orders 0.5 .. 3.0 (least squares)",
            config("orders", sens, **cyc),
            False,
        ),
        (
            "orders3",
            "Frequency-domain law, orders 0.5, 1.0, 1.5",
            config("orders", sens, orders=(0.5, 1.0, 1.5), **cyc),
            False,
        ),
        (
            "mu19",
            "Full-A law, mu = 1.9 (near the limit 2)",
            config("full", sens, mu=1.9, **cyc),
            False,
        ),
        (
            "limits",
            "Full-A law, injection range u_nominal +- 3 %",
            config("full", sens, **{**cyc, "u_min_s": 0.97 * u_nom, "u_max_s": 1.03 * u_nom}),
            False,
        ),
    ):
        r = run_closed_loop(plant(e), default_encoder(ideal=ideal), cfg)
        runs[key] = r
        print_run(title, r)

    # ---------------------------------------------------------------- 3. linear plant
    lin = dataclasses.replace(e, oscillating_mass_kg=1e-6)
    plant_lin = plant(lin)
    sens_lin = identify(plant_lin)
    mu = 0.5
    r_lin = run_closed_loop(
        plant_lin,
        default_encoder(ideal=True),
        config("full", sens_lin, mu=mu, **{**cyc, "average_cycles": 2}),
    )
    print_run("Linear plant (constant inertia, ideal sensors), full-A law", r_lin)
    k = np.arange(len(r_lin.reduction))
    ratio = r_lin.reduction / (1 - mu) ** k
    print("  std(k) / std(0) / (1 - mu)^k: " + " ".join(f"{x:.4f}" for x in ratio))

    # ---------------------------------------------------------------- 4. rigid shaft
    rigid = e.with_rigid_crankshaft(100.0)
    sens_rigid = identify(plant(rigid))
    print_A("A identified on the rigid-shaft variant", sens_rigid.A_J_per_s, firing, u_nom)
    r_rig = run_closed_loop(plant(rigid), default_encoder(), config("diagonal", sens_rigid, **cyc))
    print_run("Rigid-shaft variant, identical cylinders, diagonal law", r_rig)
    r_rig_i = run_closed_loop(
        plant(rigid),
        default_encoder(ideal=True),
        config("diagonal", sens_rigid, **cyc),
    )
    print_run("Rigid-shaft variant, ideal sensors, diagonal law", r_rig_i)

    # ---------------------------------------------------------------- 5. side by side
    print(
        "\nTime- against frequency-domain balancing, same case, after "
        f"{a.iterations} iterations (quantised sensors)"
    )
    print(
        f"  {'law':<34} {'std est':>8} {'std true':>8} [% of mean] | order magnitudes "
        + " ".join(f"{o:>5g}" for o in LOW)
        + " [kNm] (ideal sensors)"
    )
    E0 = runs["diag"].E_J[0].mean()
    T0 = runs["diag"].E_true_J[0].mean()
    print(
        f"  {'before (k = 0)':<34} {100 * runs['diag'].std_J[0] / E0:8.2f} "
        f"{100 * runs['diag'].std_true_J[0] / T0:8.2f}          | {'':>16}"
        + " ".join(f"{x:5.3f}" for x in runs["diag"].order_amplitude_ref_Nm[0] / 1e3)
    )
    for key, label in (
        ("diag", "time domain, diagonal eq. (17)"),
        ("full", "time domain, full A eq. (14)"),
        ("orders", "frequency domain, orders 0.5-3.0"),
        ("orders3", "frequency domain, orders 0.5-1.5"),
    ):
        r = runs[key]
        print(
            f"  {label:<34} {100 * r.std_J[-1] / E0:8.2f} {100 * r.std_true_J[-1] / T0:8.2f}"
            f"          | {'':>16}"
            + " ".join(f"{x:5.3f}" for x in r.order_amplitude_ref_Nm[-1] / 1e3)
        )

    # ---------------------------------------------------------------- checks
    d, f = runs["diag"], runs["full"]
    s0 = d.std_J[0] / d.E_J[0].mean()
    check("initial std(E_n - E_bar) 3 to 6 % of E_bar", 0.03 <= s0 <= 0.06, f"{s0:.2%}")
    check(
        "diagonal law >= 82 % reduction after 4 iterations (quantised)",
        1 - d.reduction[-1] >= 0.82,
        f"{1 - d.reduction[-1]:.1%}",
    )
    floor = f.std_J[-1] / f.E_J[0].mean()
    check(
        "full-A law >= 95 % reduction after 4 iterations (quantised)",
        1 - f.reduction[-1] >= 0.95,
        f"{1 - f.reduction[-1]:.1%}; the estimate at k = 4 is {floor:.2%} of E_bar, the noise "
        f"floor of a {a.average}-cycle window (0.3 % for 40 cycles); it depends on how the timer "
        "drifts against the cycle (studies/noise_floor.py, parts 3 and 4)",
    )
    fi = runs["full_ideal"]
    check(
        "full-A law >= 95 % reduction after 4 iterations (ideal sensors, noise-free simulation)",
        1 - fi.reduction[-1] >= 0.95,
        f"{1 - fi.reduction[-1]:.1%}",
    )
    check(
        "linear plant: std follows (1 - mu)^k within 2 %",
        np.all(np.abs(ratio - 1) <= 0.02),
        f"max deviation {np.max(np.abs(ratio - 1)):.2%}",
    )
    for key in ("diag", "full", "orders", "orders3"):
        r = runs[key]
        dE = np.max(np.abs(r.total_J / r.total_J[0] - 1))
        check(f"decoupling, {key}: E_tot changes < 0.5 %", dE < 0.005, f"{dE:.3%}")
    fall_flex = 1 - d.order_amplitude_ref_Nm[-1] / d.order_amplitude_ref_Nm[0]
    check(
        "flexible shaft: orders fall much less than the unbalance",
        np.min(fall_flex) < 0.5 * (1 - d.reduction[-1]),
        "order falls "
        + " ".join(f"{x:.0%}" for x in fall_flex)
        + f" vs unbalance {1 - d.reduction[-1]:.0%}",
    )
    fall_rig = 1 - r_rig_i.order_amplitude_ref_Nm[-1] / r_rig_i.order_amplitude_ref_Nm[0]
    check(
        "rigid shaft, identical cylinders: every order below ignition falls >= 90 % "
        "(ideal sensors)",
        np.all(fall_rig >= 0.9),
        " ".join(f"{x:.0%}" for x in fall_rig),
    )
    fall_rq = 1 - r_rig.order_amplitude_ref_Nm[-1] / r_rig.order_amplitude_ref_Nm[0]
    check(
        "rigid shaft, identical cylinders: every order falls >= 90 % (quantised sensors, "
        "orders from ideal sensors)",
        np.all(fall_rq >= 0.9),
        " ".join(f"{x:.0%}" for x in fall_rq),
    )
    m = runs["mu19"]
    check(
        "mu = 1.9 converges, slowly (reduction below that of mu = 1)",
        m.reduction[-1] < 1 and m.reduction[-1] > f.reduction[-1],
        f"{1 - m.reduction[-1]:.0%} after {a.iterations} iterations, "
        f"|1 - mu|^{a.iterations} = {0.9**a.iterations:.2f}",
    )
    lim = runs["limits"]
    dE = np.max(np.abs(lim.total_J / lim.total_J[0] - 1))
    check(
        "tight injection range: limits bind, are reported, decoupling kept",
        lim.limits_bound and dE < 0.005,
        f"cylinders held per update {lim.bound.sum(axis=1).tolist()}, step scale "
        f"{np.round(lim.step_scale, 2).tolist()}, E_tot change {dE:.3%}, reduction "
        f"{1 - lim.reduction[-1]:.0%}",
    )
    print("\nChecks")
    for name, ok, detail in CHECKS:
        print(f"  {'PASS' if ok else 'FAIL'}  {name}: {detail}")
    print(f"\nwall time {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
