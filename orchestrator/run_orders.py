"""Torque orders of a co-simulation, estimated again from the recorded plant shaft outputs
through the same sensors and estimator (analysis only: the balancer FMU does not output
them)."""

from __future__ import annotations

import numpy as np

from models.estimator import estimate_work
from models.measurement_window import window_end_s
from models.orders import orders_below_ignition
from models.sensors import encode_trajectory
from orchestrator.run_case import Case


def orders_from_record(case: Case, data: np.ndarray, windows):
    """Torque orders below ignition of the first and last measurement, estimated again from
    the recorded plant shaft outputs through the same sensors and estimator (analysis only:
    the balancer FMU does not output them). (None, None) without the plant's shaft outputs."""

    names = [
        "plant.flywheel_angle",
        "plant.flywheel_speed",
        "plant.generator_angle",
        "plant.generator_speed",
    ]
    if case.scenario.plant_fmu.path is not None or any(n not in data.dtype.names for n in names):
        return None, None
    cfg = case.balancer
    rows = []
    for window in (windows[0], windows[-1]):
        # the balancer's window: from the cam event that started the measurement to
        # close_margin of a cycle after the average_cycles-th cam event after it
        idx = np.flatnonzero(window)
        sl = slice(max(idx[0] - 3, 0), min(idx[-1] + 3, len(data)))
        ev = encode_trajectory(case.encoder, data["time"][sl], *(data[n][sl] for n in names))
        # the opening cam event is the one reported in the step of the first measuring
        # sample (its timer-quantised time may lie just after that sample)
        cams = ev.cam_s[np.argmin(np.abs(ev.cam_s - data["time"][idx[0]])) :]
        start = cams[0]
        end = window_end_s(cams[cfg.average_cycles], cams[cfg.average_cycles - 1], cfg.close_margin)
        kept = [
            x[(x >= start) & (x <= end)]
            for x in (ev.flywheel_s, ev.generator_s, ev.cam_s, ev.generator_index_s)
        ]
        est = estimate_work(type(ev)(*kept), case.engine, cfg.estimator)
        rows.append(orders_below_ignition(np.asarray(est.torque_orders), case.engine.n_cyl))
    return rows[0][0], np.array([rows[0][1], rows[1][1]])
