"""The communication points of a fixed-step run: exact rational ticks.

The step ``h`` and the start time are taken as the fractions they stand for, the
nearest rationals with a denominator up to 10^9 (0.1 -> 1/10, 0.002 -> 1/500, 1/3 s ->
1/3, any whole number of nanoseconds exactly): communication point k is
``t_k = start + k * h`` evaluated exactly in integers and rounded once to the nearest
double, so no rounding error accumulates however long the run, and 1/3 s steps land on
t = 1.0 s exactly after 3 steps. Every full step passes the same ``h`` to fmi2DoStep.
(fmpy's `simulate_fmu` computes ``start + k * h`` in floating point: its times differ
from these by at most one unit in the last place.)

A stop time that is not a whole number of steps after the start (beyond a relative 1e-9
of a step, fmpy's `isclose` tolerance) ends with one shorter last step ``stop - t_n``,
which FMI 2.0 allows only for FMUs that declare ``canHandleVariableCommunicationStepSize``;
for the others the run is refused before any FMU is instantiated.
"""

from __future__ import annotations

import math
from fractions import Fraction

from orchestrator.cosim.errors import InputError

#: Largest denominator of the rational step and start time.
DENOMINATOR = 10**9


class Grid:
    """Communication points ``start + k * h`` [s] as exact rational ticks."""

    def __init__(self, start: float, h: float):
        step = Fraction(h).limit_denominator(DENOMINATOR)
        first = Fraction(start).limit_denominator(DENOMINATOR)
        self.Q = (
            step.denominator * first.denominator // math.gcd(step.denominator, first.denominator)
        )
        self.P = step.numerator * (self.Q // step.denominator)  # h = P / Q
        self.S = first.numerator * (self.Q // first.denominator)  # start = S / Q
        self.h = float(h)

    def time(self, k: int) -> float:
        """t_k [s], correctly rounded."""
        return (self.S + k * self.P) / self.Q


#: Relative tolerance (of one step) under which a time counts as a communication point.
TOLERANCE = 1e-9


def split(start: float, stop: float, h: float) -> tuple[int, float]:
    """``(n, last)``: n full steps of ``h`` from ``start``, then a last step of ``last`` [s]
    (0.0 when ``stop`` is a communication point) to reach ``stop``."""
    grid = Grid(start, h)
    ratio = (Fraction(stop) * grid.Q - grid.S) / grid.P
    n = round(ratio)
    if abs(ratio - n) <= TOLERANCE * max(1, abs(ratio)):
        return n, 0.0
    n = math.floor(ratio)
    return n, stop - grid.time(n)


def fixed_step_fmus(fmus) -> list[str]:
    """Names (of ``{name: FMUInfo}``) of the FMUs that cannot take a shorter last step."""
    return [name for name, info in fmus.items() if not info.variable_step]


def partial_step_problem(start: float, stop: float, h: float, fmus) -> str | None:
    """Why the run from ``start`` to ``stop`` [s] with step ``h`` cannot be done, or None."""
    n, last = split(start, stop, h)
    fixed = fixed_step_fmus(fmus)
    if last == 0.0 or not fixed:
        return None
    return (
        f"stop_time = {stop!r} s is {n} steps of {h!r} s and a last step of {last:.9g} s "
        f"after start_time = {start!r} s, but {', '.join(map(repr, fixed))} do not declare "
        f"canHandleVariableCommunicationStepSize; allowed: a stop time start + k * step "
        f"(e.g. {start + n * h!r} or {start + (n + 1) * h!r} s)"
    )


def check_stop(start: float, stop: float, h: float, fmus) -> None:
    """InputError if the run from ``start`` to ``stop`` cannot be done with step ``h``."""
    problem = partial_step_problem(start, stop, h, fmus)
    if problem is not None:
        raise InputError(problem)
