"""Is a measurement window fit to act on? Bad sensor data and non-steady operation.

The balancer (models.balancer) estimates the work of each cylinder from a window of whole
cycles and changes the injections by it. Acting on a window of bad data, or on one in
which the operation changed (section 6: run again after load changes), would move the
injections the wrong way; such a window is discarded instead, the injections held, and
the measurement repeated after the settling time.

Sensor data, from the flywheel ticks of each cycle (cam event to cam event):

- ``stuck timer``: tick, generator or cam times that do not increase;
- ``missing ticks``: a cycle with fewer (or more) ticks than holes / every x 2;
- ``noise``: the RMS change of each tick interval from one cycle to the next (in steady
  operation the motion repeats every cycle, so only the timing noise differs), in timer
  periods (quantisation alone gives 1/sqrt(3) = 0.58);
- ``tooth spacing``: the RMS, in rad, of the cycle-averaged tick angle error above the
  estimator's orders: the part of the cycle-averaged tick intervals that a Fourier series
  to ``tooth_order`` (per revolution) does not explain; mark errors of the flywheel rim
  repeat every revolution and are white across teeth, the shaft motion is smooth.

Operation, not steady if either:

- the mean torque through the flexible coupling changes within the window by more than
  ``max_total_change`` of the mean torque E_tot / (4 pi): the cycle means of the twist
  phi_f - phi_g (flywheel ticks against the generator pulses interpolated at each tick, eq.
  (2)'s K (phi_f - phi_g) term) span more than max_total_change E_tot / (4 pi K);
- the work estimated over the first and the second half of the window (``estimate``, the
  balancer's estimator) differs by more than ``max_cylinder_change`` of E_bar in any
  cylinder (one cylinder drifting).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.errors import ModelError
from models.measurement_window import window_end_s
from models.sensors import CHANNELS, Events


@dataclass(frozen=True)
class QualityConfig:
    """Limits of a window fit to act on (defaults: measured, see tests/test_faults_sensors.py).

    max_noise_counts : RMS cycle-to-cycle change of the tick intervals [timer periods].
    max_tooth_error_rad : RMS tick angle error above ``tooth_order`` [rad].
    tooth_order : highest order per revolution the shaft motion is expected to hold.
    max_total_change : |E_tot(second half) - E_tot(first half)| / E_tot.
    max_cylinder_change : max_n |E_n(second half) - E_n(first half)| / E_bar.
    min_response : a cylinder whose work changed by less than this fraction of the change
        g_n du_n its injection step should have given is saturated (fuel cut, a failed
        injector): it is held and the others balanced without it (`step_around`).
    min_response_step : the check needs |g_n du_n| of at least this fraction of E_bar.
    """

    max_noise_counts: float = 1.5
    max_tooth_error_rad: float = 7e-5
    tooth_order: int = 10
    max_total_change: float = 0.005
    max_cylinder_change: float = 0.03
    min_response: float = 0.3
    min_response_step: float = 0.1

    def __post_init__(self):
        for name in (
            "max_noise_counts",
            "max_tooth_error_rad",
            "max_total_change",
            "max_cylinder_change",
            "min_response",
            "min_response_step",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ModelError(f"{name}: must be finite and > 0, got {v!r}")
        if not isinstance(self.tooth_order, (int, np.integer)) or self.tooth_order < 1:
            raise ModelError(f"tooth_order: must be an integer >= 1, got {self.tooth_order!r}")


@dataclass(frozen=True)
class SensorReport:
    """Figures of a window's sensor data and the problems found (empty: good data)."""

    cycles: int
    ticks_per_cycle: tuple[int, ...]
    noise_counts: float
    tooth_error_rad: float
    problems: tuple[str, ...]


def _cycle_matrix(events: Events, ticks: int):
    """Flywheel tick times per whole cycle (cycles, ticks) and the ticks counted per cycle."""
    cams = np.asarray(events.cam_s, dtype=float)
    fw = np.asarray(events.flywheel_s, dtype=float)
    counts = [int(np.count_nonzero((fw >= a) & (fw < b))) for a, b in zip(cams[:-1], cams[1:])]
    rows = [fw[(fw >= a) & (fw < b)] for a, b in zip(cams[:-1], cams[1:])]
    return counts, (np.array(rows) if rows and all(c == ticks for c in counts) else None)


def check_sensor_data(
    events: Events, encoder, config: QualityConfig = QualityConfig()
) -> SensorReport:
    """The sensor figures and problems of a window of whole cycles (see the module)."""
    ticks = 2 * encoder.flywheel_ticks_per_rev
    problems = []
    for c in CHANNELS:
        x = np.asarray(getattr(events, c), dtype=float)
        repeated = int(np.count_nonzero(np.diff(x) <= 0.0))
        if repeated:
            problems.append(f"stuck timer: {repeated} {c} times do not increase")
    counts, rows = _cycle_matrix(events, ticks)
    wrong = [(i, c) for i, c in enumerate(counts) if c != ticks]
    if wrong:
        problems.append(
            f"missing ticks: {len(wrong)} of {len(counts)} cycles do not hold "
            f"{ticks} flywheel ticks (cycle {wrong[0][0]}: {wrong[0][1]})"
        )
    noise = tooth = np.nan
    if rows is not None and len(rows) >= 2:
        q = 1.0 / encoder.timer_hz
        intervals = np.diff(rows, axis=1)
        noise = float(np.sqrt(np.mean(np.diff(intervals, axis=0) ** 2)) / q)
        tooth = _tooth_error_rad(rows, config.tooth_order)
        if not encoder.ideal and noise > config.max_noise_counts:
            problems.append(
                f"noise: tick intervals change by {noise:.2f} timer periods RMS "
                f"from cycle to cycle; at most {config.max_noise_counts:g}"
            )
        if tooth > config.max_tooth_error_rad:
            problems.append(
                f"tooth spacing: {tooth:.3g} rad RMS tick angle error above order "
                f"{config.tooth_order}; at most {config.max_tooth_error_rad:g} rad"
            )
    return SensorReport(len(counts), tuple(counts), noise, tooth, tuple(problems))


def _tooth_error_rad(rows: np.ndarray, order: int) -> float:
    """RMS tick angle error [rad] above ``order`` per revolution in the cycle-mean tick times."""
    period = rows[:, -1:] - rows[:, :1]
    phase = (rows - rows[:, :1]) / period  # per cycle, 0 .. (ticks-1)/ticks
    mean = phase.mean(axis=0)
    n = mean.size
    dev = (mean - np.arange(n) / (n - 1)) * 4.0 * np.pi * (n - 1) / n  # tick angle [rad]
    spectrum = np.fft.rfft(dev - dev.mean())
    spectrum[: 2 * order + 1] = 0.0  # cycle harmonics: 2 per revolution order
    return float(np.sqrt(np.mean(np.fft.irfft(spectrum, n) ** 2)))


def cycle_twist_rad(events: Events, encoder) -> np.ndarray:
    """Cycle means of the coupling twist phi_f - phi_g [rad], up to one constant, per whole
    cycle of the window (ticks counted from the first one, pulses likewise)."""
    cams = np.asarray(events.cam_s, dtype=float)
    fw = np.asarray(events.flywheel_s, dtype=float)
    gen = np.asarray(events.generator_s, dtype=float)
    phi_f = np.arange(fw.size) * encoder.dphi_f
    phi_g = np.interp(fw, gen, np.arange(gen.size) * encoder.dphi_g)
    twist = phi_f - phi_g
    inside = (fw >= gen[0]) & (fw <= gen[-1])
    return np.array(
        [twist[(fw >= a) & (fw < b) & inside].mean() for a, b in zip(cams[:-1], cams[1:])]
    )


def split_window(events: Events, close_margin: float = 0.25):
    """The two halves of a window of whole cycles (each cam event to cam event plus the
    margin that takes in the closing tick), or None if it holds fewer than two cycles."""
    cams = np.asarray(events.cam_s, dtype=float)
    m = (cams.size - 1) // 2
    if m < 1:
        return None

    def part(a, b):
        end = window_end_s(cams[b], cams[b - 1], close_margin)
        return Events(
            *(
                np.asarray(getattr(events, c), dtype=float)[
                    (np.asarray(getattr(events, c)) >= cams[a])
                    & (np.asarray(getattr(events, c)) <= end)
                ]
                for c in CHANNELS
            )
        )

    return part(0, m), part(cams.size - 1 - m, cams.size - 1)


def steady_change(events: Events, engine, estimator, estimate, close_margin: float = 0.25):
    """(E_tot of the two halves' mean [J], largest change of a cylinder's work between the
    window's halves relative to E_bar); None if too short to split."""
    halves = split_window(events, close_margin)
    if halves is None:
        return None
    first, second = (np.asarray(estimate(h, engine, estimator).E_J, dtype=float) for h in halves)
    mean = 0.5 * (first + second)
    return float(mean.sum()), float(np.max(np.abs(second - first)) / abs(mean.mean()))


def window_problems(
    events: Events,
    engine,
    estimator,
    estimate,
    config: QualityConfig = QualityConfig(),
    close_margin: float = 0.25,
) -> list[str]:
    """Every reason not to act on a window: bad sensor data first, then non-steady operation."""
    problems = list(check_sensor_data(events, estimator.encoder, config).problems)
    if problems:
        return problems
    twist = cycle_twist_rad(events, estimator.encoder)
    change = steady_change(events, engine, estimator, estimate, close_margin)
    if change is None or twist.size < 2:
        return problems
    total_work, cylinder = change[0], change[1]
    torque = engine.coupling_stiffness_Nm_rad * (twist.max() - twist.min())
    total = torque * 4.0 * np.pi / abs(total_work)
    if total > config.max_total_change or cylinder > config.max_cylinder_change:
        problems.append(
            f"not steady: the mean torque changed by {total:.2%} within the window "
            f"and a cylinder's work by up to {cylinder:.2%} of E_bar between its "
            f"halves (at most {config.max_total_change:.2%}, "
            f"{config.max_cylinder_change:.2%})"
        )
    return problems


def unresponsive(E_prev, E, du, g, config: QualityConfig = QualityConfig()) -> np.ndarray:
    """(N,) bool: cylinders whose work changed by less than ``min_response`` of g_n du_n
    after an injection step du [s] large enough to tell (``min_response_step`` of E_bar)."""
    E_prev, E, du, g = (np.asarray(x, dtype=float) for x in (E_prev, E, du, g))
    expected = g * du
    big = np.abs(expected) >= config.min_response_step * abs(np.mean(E_prev))
    ratio = np.divide(E - E_prev, expected, out=np.ones_like(E), where=big)
    return big & (ratio < config.min_response)


def step_around(du, saturated, g, target_J: float) -> np.ndarray:
    """The step ``du`` [s] with the saturated cylinders held (du_n = 0) and the others
    shifted along g so that they change the total work by ``target_J`` [J]: the free
    cylinders are balanced among themselves (the law's step, whose common part the shift
    replaces) and together make up what the total lost (decoupling, eq. (13), on them)."""
    step = np.array(du, dtype=float)
    sat = np.asarray(saturated, dtype=bool)
    g = np.asarray(g, dtype=float)
    step[sat] = 0.0
    free = ~sat
    if not free.any():
        return step
    step[free] += g[free] * (target_J - g[free] @ step[free]) / (g[free] @ g[free])
    return step
