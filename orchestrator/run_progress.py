"""The progress bar of a run: simulated time and balancing iteration (tqdm), and the
run's wall-time limit (:func:`time_limit`), checked whenever the bar is told the time."""

from __future__ import annotations

import contextlib
import threading
import time

from tqdm import tqdm

from orchestrator.errors import CosimError
from orchestrator.scenario_sections import Scenario

_limit = threading.local()  # per thread: a sweep's dask worker runs a run in its own


@contextlib.contextmanager
def time_limit(seconds: float | None, what: str = "time limit"):
    """Within the block, a run stops with a CosimError once it has run `seconds` of wall
    time (checked at every progress report of its master: each recorded step of fmpy and
    the monolithic master, each chunk of libcosim). None: no limit."""
    previous = getattr(_limit, "deadline", None), getattr(_limit, "what", "")
    _limit.deadline = None if seconds is None else time.monotonic() + seconds
    _limit.what = f"{what} = {seconds:g} s" if seconds is not None else ""
    try:
        yield
    finally:
        _limit.deadline, _limit.what = previous


class Progress:
    """tqdm bar over simulated time [s] with the balancing iteration as postfix."""

    def __init__(self, label: str, total_s: float, iterations: int, enabled: bool = True):
        self.iterations = iterations
        self._shown = None
        self.bar = tqdm(
            total=round(total_s, 1),
            desc=label,
            unit="s",
            disable=not enabled,
            dynamic_ncols=True,
            leave=True,
            bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
            "simulated [{elapsed}<{remaining}]{postfix}",
        )

    def __call__(self, t_s: float, iteration: int, state: str = "") -> None:
        deadline = getattr(_limit, "deadline", None)
        if deadline is not None and time.monotonic() > deadline:
            raise CosimError(f"stopped at simulated t = {t_s:.3f} s: {_limit.what} reached")
        if t_s > self.bar.total:  # the estimate was short: extend, never overshoot
            self.bar.total = round(t_s, 1)
        shown = (iteration, state)
        if shown != self._shown:
            self._shown = shown
            self.bar.set_postfix_str(
                f"iteration {iteration}/{self.iterations} {state}".rstrip(), refresh=False
            )
        self.bar.update(max(round(t_s, 1) - self.bar.n, 0.0))

    def close(self) -> None:
        self.bar.close()


def expected_duration_s(scenario: Scenario, cycle_s: float) -> float:
    """Simulated time the balancing takes: (iterations + 1) x (settle + average + 1) cycles."""
    c = scenario.controller
    return (c.iterations + 1) * (c.settle_cycles + c.average_cycles + 1) * cycle_s


def stop_time_s(scenario: Scenario, cycle_s: float) -> float:
    """Stop time of a co-simulation run [s], a whole number of steps: the balancing's
    duration and two cycles; with faults twice that, plus one settle-and-measure time per
    window the balancer may discard (as the monolithic master allows,
    models.closed_loop.MAX_RETRIES_PER_MEASUREMENT per measurement)."""
    from models.closed_loop import MAX_RETRIES_PER_MEASUREMENT

    h, c = scenario.cosim.step_s, scenario.controller
    stop = expected_duration_s(scenario, cycle_s) + 2 * cycle_s
    if scenario.faults.active:
        retries = MAX_RETRIES_PER_MEASUREMENT * (c.iterations + 1)
        stop = 2 * stop + retries * (c.settle_cycles + c.average_cycles + 2) * cycle_s
    return round(stop / h) * h
