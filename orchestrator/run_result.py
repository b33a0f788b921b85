"""A master's per-iteration arrays -> a RunResult, and the fault report of summary.json
(the same from every master)."""

from __future__ import annotations

import numpy as np

from models.balancing import unbalance_std
from orchestrator.results import IterationResult, OrderMagnitudes, RunResult
from orchestrator.run_case import Case


def assemble_result(
    case: Case,
    master: str,
    E,
    E_true,
    u,
    orders,
    amplitudes,
    sim_s,
    wall_s,
    timeseries=None,
    ssp=None,
    faults=None,
    sensitivity=None,
    orders_note=None,
) -> RunResult:
    e = case.engine
    its = tuple(
        IterationResult(
            k, np.asarray(E[k]), None if E_true is None else np.asarray(E_true[k]), np.asarray(u[k])
        )
        for k in range(len(E))
    )
    om = (
        None
        if amplitudes is None
        else OrderMagnitudes(
            np.asarray(orders), np.asarray(amplitudes[0]), np.asarray(amplitudes[-1])
        )
    )
    return RunResult(
        case.scenario.name,
        master,
        e.name,
        tuple(e.firing_order),
        e.speed_rpm,
        case.scenario.controller.method,
        case.scenario.controller.mu,
        its,
        om,
        float(sim_s),
        float(wall_s),
        timeseries,
        ssp,
        faults,
        case.balancer.estimate,
        sensitivity,
        orders_note,
    )


def fault_report(discarded, saturated, E_J, E_true_J=None) -> dict:
    """The `faults` entry of summary.json, the same from every master.

    discarded : (k, start [s], end [s], reason) of each discarded window.
    saturated : (n+1, N) bool, cylinders held as saturated by update k.
    E_J : (n+1, N) work estimates per iteration [J].
    E_true_J : (n+1, N) the plant's true work per iteration [J], or None.
    """
    saturated = np.asarray(saturated, dtype=bool)
    true = (
        {}
        if E_true_J is None
        else {
            "true_std_unbalance_unsaturated_J": [
                unbalance_std(np.asarray(T)[~saturated[-1]]) for T in E_true_J
            ]
        }
    )
    return {
        "discarded": [
            {"k": int(k), "start_s": float(a), "end_s": float(b), "reason": why}
            for k, a, b, why in discarded
        ],
        "saturated_cylinders": [int(i) + 1 for i in np.flatnonzero(saturated[-1])],
        "saturated_from_update": [
            int(np.argmax(saturated[:, i])) for i in np.flatnonzero(saturated[-1])
        ],
        "std_unbalance_unsaturated_J": [unbalance_std(np.asarray(E)[~saturated[-1]]) for E in E_J],
    } | true
