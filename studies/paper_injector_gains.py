"""Injector gains of the `paper` scenario: initial estimated unbalance of 3 to 6 % of E_bar.

Section 5.1 of the paper starts the simulation "so that the initial power unbalances match
those in the full-scale test", i.e. the work integrals E_n of eq. (4), as the balancer
estimates them, deviate from E_bar by 3 to 6 %. With ideal injectors the estimate already
deviates (crankshaft modes below the cut-off order, sensor quantisation): E_n = E_bar (1 + b_n).
Linear in the fuel, eq. (15): E = E_ideal + A diag(u0 - u_dead) (g - 1), with A the model
sensitivity (models.sensitivity.model_sensitivity). This solves for g so that
E_n / E_bar - 1 = TARGET_n, with zero-mean (g - 1) (total fuel unchanged; P_ub only), and
checks the result by measuring the estimate with those gains.

    python studies/paper_injector_gains.py
"""

import tempfile
from pathlib import Path

import numpy as np

from models.closed_loop import run_closed_loop
from models.plant import Plant
from orchestrator.run_case import build_case
from orchestrator.scenario import scenario_from_dict

#: wanted initial unbalance E_n / E_bar - 1 per cylinder 1..7 (3 to 6 %, zero mean)
TARGET = np.array([0.05, -0.035, 0.05, -0.035, -0.035, 0.04, -0.035])


def measure(gains) -> np.ndarray:
    """E(0) of the paper case with these injector gains [J]."""
    sc = scenario_from_dict(
        {"injectors": {"gain": [float(g) for g in gains]}, "controller": {"iterations": 0}}
    )
    case = build_case(sc, Path(tempfile.mkdtemp()))
    plant = Plant(case.engine, sc.engine.load, injector_gain=case.gains)
    return run_closed_loop(
        plant, case.encoder, case.balancer, h_s=sc.cosim.step_s, u0_s=case.u0_s
    ).E_J[0]


def main():
    from models.sensitivity import model_sensitivity

    sc = scenario_from_dict({})
    case = build_case(sc, Path(tempfile.mkdtemp()))
    e = case.engine
    A = model_sensitivity(e, sc.engine.load, case.balancer.estimator).A_J_per_s
    A_g = A * (case.u0_s - e.injector_dead_time_s)  # dE/dg [J]
    g = np.ones(e.n_cyl)
    best = (np.inf, g)
    for it in range(4):  # Newton on the measured E
        E = measure(g)
        dev = E / E.mean() - 1.0
        miss = np.max(np.abs(dev - TARGET))
        print(f"pass {it}: E_n/E_bar - 1 = {np.round(100 * dev, 2)} % (miss {100 * miss:.2f} %)")
        best = min(best, (miss, g), key=lambda b: b[0])
        # zero-mean correction with A_g dg = E_bar (TARGET - dev)
        M = np.vstack([A_g, np.ones(e.n_cyl)])
        g = g + np.linalg.lstsq(M, np.append(E.mean() * (TARGET - dev), 0.0), rcond=None)[0]
    print(
        "gain = [" + ", ".join(f"{x:.4f}" for x in best[1]) + "]"
        f"  (largest miss {100 * best[0]:.2f} % of E_bar)"
    )


if __name__ == "__main__":
    main()
