"""Estimator and balancer settings that fit the engine: derived from, and checked against,
its cylinder count, ignition order and torsional modes before anything runs.

- cut-off order (stage 2): the work sequence of N cylinders has floor(N/2) unbalance bins
  (eq. (19)); harmonics 1..floor(N/2) (orders up to floor(N/2)/2) are needed for the
  estimate to see every unbalance, eq. (21). The ignition order N/2 and its multiples add
  nothing to E_n. Orders near the first crankshaft mode are amplified by the resonance (and
  with them every error of the shaft model). Default: the highest half order below both
  the ignition order and CUTOFF_MODE_FRACTION of the first crankshaft mode's order.
- harmonics kept: the orders below ignition (0.5 .. (N-1)/2, Fig. 3) are always
  estimated (models.estimator.estimate_work), so they must lie below the ticks' Nyquist order.
- windows: a measurement averages whole cycles; the frequency-domain law's orders must lie
  below ignition and be estimated.

:func:`settings_problems` returns every problem at once, each naming the setting, its value
and what is allowed, so that a caller can refuse a run before the first step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: The default cut-off stays below this fraction of the first crankshaft mode's order.
CUTOFF_MODE_FRACTION = 0.8


@dataclass(frozen=True)
class SettingProblem:
    """One setting that does not fit the engine: its name, value and what is allowed."""

    setting: str
    value: object
    allowed: str

    def __str__(self) -> str:
        return f"{self.setting}: {self.value!r} does not fit the engine; allowed: {self.allowed}"


def first_mode_order(engine) -> float:
    """Order (per revolution) of the first crankshaft mode at the nominal speed."""
    from models.shaft import first_crankshaft_mode_Hz

    return first_crankshaft_mode_Hz(engine) / (engine.speed_rpm / 60.0)


def minimum_cutoff_order(engine) -> float:
    """Lowest cut-off that sees every unbalance bin of eq. (19): floor(N/2) / 2 orders."""
    return max(0.5, math.floor(engine.n_cyl / 2) / 2.0)


def default_cutoff_order(engine) -> float:
    """The highest half order below the ignition order N/2 and below CUTOFF_MODE_FRACTION
    of the first crankshaft mode's order, not below :func:`minimum_cutoff_order`.

    w7l32: 3.0 (mode at order 4.73), w6l32: 2.5 (mode 5.35; 3.0 adds nothing, eq. (21)),
    w9l32: 3.0 (mode 3.94, below the ignition order 4.5).
    """
    below_ignition = (engine.n_cyl - 1) / 2.0
    below_mode = math.floor(2.0 * CUTOFF_MODE_FRACTION * first_mode_order(engine)) / 2.0
    return max(minimum_cutoff_order(engine), min(below_ignition, below_mode))


def default_cutoff_reason(engine) -> str:
    """Why :func:`default_cutoff_order` is what it is on `engine`, in words, e.g. w9l32:
    "the highest half order below 0.8 x its first crankshaft mode (order 3.94)"."""
    mode = first_mode_order(engine)
    below_mode = math.floor(2.0 * CUTOFF_MODE_FRACTION * mode) / 2.0
    if default_cutoff_order(engine) > min((engine.n_cyl - 1) / 2.0, below_mode):
        return (
            f"the lowest that sees every unbalance bin of eq. (19), floor(N/2)/2 "
            f"(first crankshaft mode at order {mode:.2f})"
        )
    if below_mode < (engine.n_cyl - 1) / 2.0:
        return (
            f"the highest half order below {CUTOFF_MODE_FRACTION:g} x its first crankshaft "
            f"mode (order {mode:.2f})"
        )
    return (
        f"the highest half order below its ignition order {engine.n_cyl / 2:g} (first "
        f"crankshaft mode at order {mode:.2f})"
    )


def estimator_for_engine(engine, encoder=None, **options):
    """EstimatorConfig with the cut-off of :func:`default_cutoff_order` unless given."""
    from models.estimator import EstimatorConfig

    options.setdefault("cutoff_order", default_cutoff_order(engine))
    if encoder is not None:
        options["encoder"] = encoder
    return EstimatorConfig(**options)


def settings_problems(engine, balancer_config=None, estimator_config=None) -> list[SettingProblem]:
    """Every setting of the estimator (and balancer) that cannot work on `engine`.

    Parameters
    ----------
    engine : EngineData.
    balancer_config : models.balancer.BalancerConfig or None; its estimator is checked when
        `estimator_config` is not given.
    estimator_config : models.estimator.EstimatorConfig or None (the defaults).
    """
    from models.estimator import EstimatorConfig

    est = estimator_config
    if est is None and balancer_config is not None:
        est = balancer_config.estimator
    est = EstimatorConfig() if est is None else est
    n = engine.n_cyl
    problems = []
    enc = est.encoder
    nyquist = min(enc.flywheel_ticks_per_rev, enc.generator_ticks_per_rev) / 2.0
    lowest, mode = minimum_cutoff_order(engine), first_mode_order(engine)
    if est.cutoff_order < lowest:
        problems.append(
            SettingProblem(
                "cutoff_order",
                est.cutoff_order,
                f">= {lowest:g} for {n} cylinders (orders up to floor(N/2)/2 carry the "
                "unbalance, eq. (21))",
            )
        )
    if est.cutoff_order >= mode:
        problems.append(
            SettingProblem(
                "cutoff_order",
                est.cutoff_order,
                f"below the first crankshaft mode at order {mode:.2f} of {engine.name} "
                f"(default {default_cutoff_order(engine):g})",
            )
        )
    below_ignition = (n - 1) / 2.0
    if below_ignition >= nyquist:
        problems.append(
            SettingProblem(
                "sensors.holes/every/generator_pulses/downsample",
                f"Nyquist order {nyquist:g}",
                f"above order {below_ignition:g}, the highest order below ignition of {n} cylinders",
            )
        )
    if balancer_config is not None and balancer_config.law == "orders":
        for o in balancer_config.orders:
            if not (0 < o < n / 2.0) or abs(2 * o - round(2 * o)) > 1e-9:
                problems.append(
                    SettingProblem(
                        "orders",
                        o,
                        f"multiples of 0.5 below the ignition order {n / 2:g} of {n} cylinders",
                    )
                )
    return problems
