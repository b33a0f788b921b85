"""Torque orders of a co-simulation, estimated again from the recorded plant shaft outputs
through the same sensors and estimator (analysis only: the balancer FMU does not output
them)."""

from __future__ import annotations

import numpy as np

from models.estimator import estimate_work
from models.measurement_window import window_end_s
from models.orders import orders_below_ignition
from models.sensors import encode_trajectory
from orchestrator.errors import CosimError
from orchestrator.run_case import Case


def orders_from_record(case: Case, data: np.ndarray, windows):
    """Torque orders below ignition of the first and last measurement, estimated again from
    the recorded plant shaft outputs through the same sensors and estimator (analysis only:
    the balancer FMU does not output them). (None, None) without the plant's shaft outputs.
    A vendor plant's recording holds them in the contract's names and SI (run_cosim converts
    its mapped shaft outputs), so its orders are estimated the same way."""

    names = [
        "plant.flywheel_angle",
        "plant.flywheel_speed",
        "plant.generator_angle",
        "plant.generator_speed",
    ]
    if any(n not in data.dtype.names for n in names):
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
        est = estimate_from_cam(
            case,
            ev,
            int(np.argmin(np.abs(ev.cam_s - data["time"][idx[0]]))),
            cfg.average_cycles,
        )
        rows.append(orders_below_ignition(np.asarray(est.torque_orders), case.engine.n_cyl))
    return rows[0][0], np.array([rows[0][1], rows[1][1]])


def estimate_from_cam(case: Case, events, first_cam: int, cycles: int):
    """models.estimator.WorkEstimate over the balancer's window: from cam event `first_cam`
    of `events` to close_margin of a cycle after the `cycles`-th cam event after it."""
    cams = events.cam_s[first_cam:]
    if len(cams) <= cycles:
        raise CosimError(
            f"a measurement window of {cycles} cycles needs {cycles + 1} cam events; "
            f"the recording has {len(cams)} after t = {events.cam_s[first_cam]:.4f} s"
        )
    start = cams[0]
    end = window_end_s(cams[cycles], cams[cycles - 1], case.balancer.close_margin)
    kept = [
        x[(x >= start) & (x <= end)]
        for x in (events.flywheel_s, events.generator_s, events.cam_s, events.generator_index_s)
    ]
    return estimate_work(type(events)(*kept), case.engine, case.balancer.estimator)
