"""Balancing on flexible crankshafts: the paper's flywheel estimate against the shaft-corrected one.

    python studies/flexible_shaft.py [--part compare|robust|faults|all] [--engines w7l32,w6l32]

Monolithic closed loop (models.closed_loop.run_closed_loop, the reference the fmpy
co-simulation reproduces bit for bit), quantised timer-tick sensors, four iterations, mu = 1,
the balancer defaults. True = the plant's indicated work per cylinder over the same windows.

1. compare: per engine (w7l32 with the paper's injector gains, w6l32 with its scenario's,
   w9l32 with seeded 5 % errors) and method (the paper's diagonal law (17) on the flywheel
   estimate, the same law on the corrected estimate, the frequency-domain law with targets
   zero and with the orders of identical cylinders as targets): std(E - E_bar)/mean of the
   estimate and of the truth at k = 0 and k = 4, their reductions, the largest change of the
   true total work, the wall time of the run.
2. robust: the corrected diagonal law with the balancer's shaft model off from the plant's,
   one error at a time: crankshaft stiffness +-10 %, coupling stiffness +-15 %, flywheel and
   generator inertia +-5 %, shaft and coupling damping x0.5 and x2; true-spread reduction.
3. faults: the shipped scenarios (their faults, data-quality checks and sensor faults),
   monolithic, flywheel against corrected estimate: true spread of the cylinders the
   balancer did not hold as saturated, at the start and the end.
4. the cost of the correction at initialisation (load inference and the correction).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from models.balancer import BalancerConfig
from models.closed_loop import default_encoder, injector_errors, run_closed_loop
from models.engine_data import load_engine
from models.plant import Plant, nominal_injection_and_gain
from models.sensitivity import model_sensitivity

LOAD = 0.5
# the paper case's gains (orchestrator/scenario.py PAPER_INJECTOR_GAIN, scenario "paper") and
# scenario "w6l32"'s; w9l32: zero-mean 5 % errors, seed 7 (models.closed_loop.injector_errors)
GAINS = {
    "w7l32": (1.0988, 0.9662, 1.0508, 0.9376, 0.9052, 1.0794, 0.9619),
    "w6l32": (1.05, 0.96, 1.04, 0.97, 0.94, 1.04),
    "w9l32": tuple(injector_errors(9, 7, 0.05)),
}


def _spread(E):
    """std(E_n - E_bar) / E_bar per row [%]."""
    E = np.asarray(E)
    return 100 * E.std(axis=1) / E.mean(axis=1)


def run(engine, method, gains, model=None):
    """One closed loop: method in flywheel, corrected, orders-flywheel, orders-corrected;
    returns the result and the wall time from the plant's set-up to the end [s]."""
    t = time.perf_counter()
    plant = Plant(engine, LOAD, injector_gain=gains)
    a = nominal_injection_and_gain(engine, plant.tables)[1]
    law, _, estimate = method.rpartition("-")
    law = law or "diagonal"
    extra = {}
    if law == "orders":
        sens = model_sensitivity(model or engine, LOAD)
        orders = tuple(0.5 * k for k in range(1, (engine.n_cyl - 1) // 2 + 1))
        extra = dict(
            A=sens.A_J_per_s,
            S_orders=sens.S_orders[[round(2 * o) for o in orders]],
            orders=orders,
        )
    cfg = BalancerConfig(law=law, estimate=estimate, a_J_per_s=a, **extra)
    r = run_closed_loop(plant, default_encoder(), cfg, reference=False, balancer_engine=model)
    return r, time.perf_counter() - t


def compare(engines):
    print("1. side by side, same plant and sensors; spread = std(E - E_bar)/E_bar [%]")
    print(
        f"   {'engine':6} {'method':17} {'est k=0':>7} {'k=4':>6} {'red.':>6} | "
        f"{'true k=0':>8} {'k=4':>6} {'red.':>6} | {'dE_tot':>6} | {'wall [s]':>8}"
    )
    for name in engines:
        e = load_engine(name)
        for method in ("flywheel", "corrected", "orders-flywheel", "orders-corrected"):
            r, wall = run(e, method, GAINS[name])
            est, true = _spread(r.E_J), _spread(r.E_true_J)
            d_tot = np.max(np.abs(r.total_true_J / r.total_true_J[0] - 1))
            print(
                f"   {name:6} {method:17} {est[0]:7.2f} {est[-1]:6.2f} "
                f"{100 * (1 - r.std_J[-1] / r.std_J[0]):5.1f}% | {true[0]:8.2f} {true[-1]:6.2f} "
                f"{100 * (1 - r.std_true_J[-1] / r.std_true_J[0]):5.1f}% | "
                f"{100 * d_tot:5.2f}% | {wall:8.1f}"
            )


def _perturbed(e, what, f):
    J = e.inertia_kg_m2.copy()
    if what == "crankshaft stiffness":
        return dataclasses.replace(e, shaft_stiffness_Nm_rad=e.shaft_stiffness_Nm_rad * f)
    if what == "coupling stiffness":
        return dataclasses.replace(e, coupling_stiffness_Nm_rad=e.coupling_stiffness_Nm_rad * f)
    if what == "flywheel inertia":
        J[e.flywheel_index] *= f
        return dataclasses.replace(e, inertia_kg_m2=J)
    if what == "generator inertia":
        J[e.generator_index] *= f
        return dataclasses.replace(e, inertia_kg_m2=J)
    if what == "shaft damping":
        return dataclasses.replace(
            e,
            shaft_damping_Nms_rad=e.shaft_damping_Nms_rad * f,
            crank_absolute_damping_Nms_rad=e.crank_absolute_damping_Nms_rad * f,
        )
    if what == "coupling damping":
        return dataclasses.replace(e, coupling_damping_Nms_rad=e.coupling_damping_Nms_rad * f)
    raise ValueError(what)


ERRORS = (
    ("crankshaft stiffness", (0.9, 1.1)),
    ("coupling stiffness", (0.85, 1.15)),
    ("flywheel inertia", (0.95, 1.05)),
    ("generator inertia", (0.95, 1.05)),
    ("shaft damping", (0.5, 2.0)),
    ("coupling damping", (0.5, 2.0)),
)


def robust(engines):
    print(
        "\n2. the balancer's shaft model off from the plant's (corrected estimate, diagonal law);"
        "\n   true spread [%] k = 0 -> 4 and its reduction; flywheel = the paper's method, exact model"
    )
    for name in engines:
        e = load_engine(name)
        r, _ = run(e, "flywheel", GAINS[name])
        t = _spread(r.E_true_J)
        print(
            f"   {name} flywheel (paper), exact model: {t[0]:.2f} -> {t[-1]:.2f} "
            f"({100 * (1 - r.std_true_J[-1] / r.std_true_J[0]):.1f} %)"
        )
        r, _ = run(e, "corrected", GAINS[name])
        t = _spread(r.E_true_J)
        print(
            f"   {name} corrected, exact model:       {t[0]:.2f} -> {t[-1]:.2f} "
            f"({100 * (1 - r.std_true_J[-1] / r.std_true_J[0]):.1f} %)"
        )
        for what, factors in ERRORS:
            cells = []
            for f in factors:
                r, _ = run(e, "corrected", GAINS[name], model=_perturbed(e, what, f))
                t = _spread(r.E_true_J)
                red = 100 * (1 - r.std_true_J[-1] / r.std_true_J[0])
                cells.append(f"x{f:<4g}: {t[0]:.2f} -> {t[-1]:.2f} ({red:5.1f} %)")
            print(f"   {name} {what:21} " + "   ".join(cells))


def faults():
    from models.faults import FaultyPlant
    from orchestrator.run import build_case
    from orchestrator.scenario import load_scenario, scenario_names

    print(
        "\n3. shipped scenarios, monolithic with their faults; true spread [%] of the cylinders "
        "not held as saturated, k = 0 -> end"
    )
    print(f"   {'scenario':18} {'flywheel (paper)':31}  corrected")
    work = Path(tempfile.mkdtemp(prefix="flexible_shaft_"))  # engine variants of scenarios
    for name in scenario_names():
        sc = load_scenario(name)
        if sc.plant_fmu.path:
            continue
        case = build_case(sc, work)
        cells, held = [], ""
        for estimate in ("flywheel", "corrected"):
            plant = Plant(
                case.engine,
                sc.engine.load,
                injector_gain=case.gains,
                injector_offset_kg=case.offsets_kg,
            )
            if sc.faults.plant_faults():
                plant = FaultyPlant(plant, sc.faults.plant_faults())
            r = run_closed_loop(
                plant,
                case.encoder,
                dataclasses.replace(case.balancer, estimate=estimate),
                h_s=sc.cosim.step_s,
                u0_s=case.u0_s,
                reference=False,
                quality=sc.faults.quality(),
                sensor_faults=sc.faults.sensor_faults(),
            )
            n = case.engine.n_cyl
            free = ~r.saturated[-1] if r.saturated is not None else np.ones(n, bool)
            t = _spread(r.E_true_J[:, free])
            mark = "  LARGER" if t[-1] > t[0] else ""
            held = ",".join(str(c + 1) for c in np.flatnonzero(~free)) or "-"
            cells.append(f"{t[0]:6.2f} -> {t[-1]:5.2f}{mark:8} held {held:3}")
        print(f"   {name:18} " + "  ".join(cells))


def init_cost(engines, repeat=3):
    """Initialisation cost of the correction, and the paper case's wall time side by side."""
    from fmus.PowerBalanceBalancer import PowerBalanceBalancer
    from models.engine_settings import estimator_for_engine
    from models.shaft_correction import load_for_injection, shaft_correction

    print("\n4. cost of the correction (this 2-core machine, shared; medians of alternating runs)")
    for name in engines:
        e = load_engine(name)
        u0 = Plant(e, LOAD).u_nominal_s
        t0 = time.perf_counter()
        load = load_for_injection(e, u0)
        t1 = time.perf_counter()
        shaft_correction(e, load, estimator_for_engine(e, default_encoder()))
        t2 = time.perf_counter()
        line = f"   {name}: load from u0 {t1 - t0:.2f} s, correction {t2 - t1:.2f} s (tables shared with its plant)"
        if e.n_cyl == 7:  # the adapter's default build (7 ports), its own engine object
            fmu = PowerBalanceBalancer(instance_name="b")
            fmu.setup_experiment(0.0)
            fmu.vars[fmu._by_name["engine"]].setter(name)
            fmu.set_real([fmu._by_name[f"u0[{i + 1}]"] for i in range(e.n_cyl)], list(u0))
            fmu.enter_initialization_mode()
            t3 = time.perf_counter()
            fmu.exit_initialization_mode()
            line += f"; balancer FMU exitInitializationMode {time.perf_counter() - t3:.2f} s"
        print(line)
    walls = {"flywheel": [], "corrected": []}
    e = load_engine("w7l32")
    for _ in range(repeat):
        for method in walls:
            walls[method].append(run(e, method, GAINS["w7l32"])[1])
    fly, cor = (float(np.median(walls[m])) for m in walls)
    print(
        f"   paper case (w7l32), whole monolithic run incl. plant set-up: flywheel {fly:.2f} s, "
        f"corrected {cor:.2f} s, ratio {cor / fly:.2f} (runs: "
        + ", ".join(f"{m} " + " ".join(f"{w:.2f}" for w in walls[m]) for m in walls)
        + ")"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="all", choices=("compare", "robust", "faults", "init", "all"))
    ap.add_argument("--engines", default="w7l32,w6l32,w9l32")
    args = ap.parse_args(argv)
    engines = args.engines.split(",")
    if args.part in ("compare", "all"):
        compare(engines)
    if args.part in ("robust", "all"):
        robust([n for n in engines if n != "w9l32"] if args.part == "all" else engines)
    if args.part in ("faults", "all"):
        faults()
    if args.part in ("init", "all"):
        init_cost(engines)


if __name__ == "__main__":
    main()
