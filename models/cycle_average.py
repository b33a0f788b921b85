"""Stage 1 of the algorithm: flywheel motion and shaft twist from encoder events, averaged
over whole cycles in the crank-angle domain and expressed as Fourier orders.

Flywheel: the tick times t(phi) at the mark angles are averaged cycle by cycle (interval by
interval, after removing a linear speed drift); the periodic part
tau(phi) = t(phi) - phi / Omega is Fourier analysed, which describes the flywheel motion
exactly (band-limited to the tick Nyquist order): speed 1 / t'(phi), acceleration
-t''(phi) / t'(phi)^3. Twist: the generator angle (numbered from its index events) is
interpolated at every flywheel tick (cubic spline through the pulses), so that
theta(phi) = phi_f - phi_g is sampled on the flywheel's grid, averaged over the cycles and
Fourier analysed; its mean is taken in (-pi, pi]. Orders follow eq. (18):
x(phi) = sum_k x_hat(k) exp(j k phi / 2), k = 0..K stored (x_hat(-k) = conj(x_hat(k))).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from models.errors import ModelError, SimulationError
from models.sensors import EncoderConfig


@dataclass(frozen=True)
class CycleSpeeds:
    """The cycle-averaged motion of one window, in the flywheel angle domain (0 = TDC 1).

    time_orders_s : (P/2 + 1,) tau_hat(k) [s] of the periodic part of t(phi_f).
    twist_orders_rad : (P/2 + 1,) theta_hat(k) [rad] of phi_f - phi_g; theta_hat(0) is the
        mean twist, in (-pi, pi].
    mean_speed_rad_s : Omega, 4 pi over the mean cycle duration.
    mean_acceleration_rad_s2 : linear speed drift of the flywheel over the window.
    cycles : number of cycles averaged; t_start_s, t_end_s : times of the first and the
        last flywheel tick of the window (cylinder 1's TDC).
    """

    time_orders_s: np.ndarray
    twist_orders_rad: np.ndarray
    mean_speed_rad_s: float
    mean_acceleration_rad_s2: float
    cycles: int
    t_start_s: float
    t_end_s: float

    @property
    def mean_twist_rad(self) -> float:
        return float(self.twist_orders_rad[0].real)

    def flywheel_speed_orders(self, max_harmonic: int) -> np.ndarray:
        """V_f(k) [rad/s], k = 0..K, to first order in the ripple: j (k Omega / 2) (-Omega tau_hat(k))."""
        k = np.arange(max_harmonic + 1)
        omega = self.mean_speed_rad_s
        v = -1j * (k * omega / 2.0) * omega * self.time_orders_s[: max_harmonic + 1]
        v[0] = omega
        return v


def _sorted_times(events, name) -> np.ndarray:
    x = np.asarray(getattr(events, name), dtype=float).ravel()
    if not np.all(np.isfinite(x)):
        raise ModelError(f"events.{name}: holds non-finite times")
    if np.any(np.diff(x) <= 0):
        i = int(np.flatnonzero(np.diff(x) <= 0)[0])
        raise SimulationError(
            f"events.{name}: times not strictly increasing at t = {x[i]:.9g} s "
            "(timer too slow or jitter larger than the event spacing)"
        )
    return x


def _average_cycle(times: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Periodic part tau_i (i = 0..P-1) of the cycle-averaged event times, mean cycle
    duration T [s] and the drift dT/dcycle [s per cycle], from a (C, P+1) time matrix."""
    n_cyc, p1 = times.shape
    p = p1 - 1
    intervals = np.diff(times, axis=1)
    durations = times[:, -1] - times[:, 0]
    drift = float(np.polyfit(np.arange(n_cyc), durations, 1)[0]) if n_cyc > 1 else 0.0
    i = np.arange(p)
    mean_interval = intervals.mean(axis=0) - drift / p * (i / p - (p - 1) / (2.0 * p))
    t = np.concatenate([[0.0], np.cumsum(mean_interval)])
    period = float(t[-1])
    return t[:-1] - i * period / p, period, drift


def _first_after_each_reference(events, refs, expected, field, what, ref_name):
    """Index of the first event after each reference event; every complete interval between
    two references must hold `expected` events, else no event may be trusted (lost events,
    or an encoder configuration that differs from the sensor's)."""
    first = np.searchsorted(events, refs, side="right")
    counts = np.diff(first)
    wrong = (counts != expected) & (first[1:] < events.size)
    if np.any(wrong):
        c = int(np.flatnonzero(wrong)[0])
        raise SimulationError(
            f"{field}: {counts[c]} {what} between the {ref_name} at t = {refs[c]:.9g} s and "
            f"{refs[c + 1]:.9g} s; expected {expected} (events lost, or the estimator's encoder "
            "configuration differs from the sensor's)"
        )
    return first


def _flywheel_cycles(ticks, cams, per_cycle, cycles):
    """Index of the TDC tick that starts each of the last `cycles` whole cycles."""
    first = _first_after_each_reference(
        ticks, cams, per_cycle, "events.flywheel_s", "ticks", "cam events"
    )
    starts = first[:-1][first[1:] < ticks.size]  # whole cycles: the closing TDC tick is present
    available = starts.size
    n = available if cycles is None else cycles
    if available == 0 or n > available:
        raise ModelError(
            f"events: the window holds {available} whole cycles (cam to cam, with the tick at "
            f"cylinder 1's TDC that closes each); {n if n else 'at least 1'} needed"
        )
    return starts[available - n :]


def _generator_angle(pulses, index, per_rev, dphi):
    """Generator angle [rad] at each pulse, 0 at the pulse after the first index event."""
    if index.size == 0:
        raise ModelError("events.generator_index_s: no generator index event in the window")
    first = _first_after_each_reference(
        pulses, index, per_rev, "events.generator_s", "pulses", "index events"
    )
    return (np.arange(pulses.size) - first[0]) * dphi


def cycle_speeds(events, encoder: EncoderConfig, cycles: int | None) -> CycleSpeeds:
    """Cycle-averaged flywheel motion and twist from a window of events.

    Parameters
    ----------
    events : object with ``flywheel_s``, ``generator_s``, ``cam_s``, ``generator_index_s``
        (models.sensors.Events), covering whole cycles from a cam event to past the tick that
        follows the last cam event, with generator pulses over the same time span.
    encoder : the sensor configuration (mark pitches).
    cycles : how many whole cycles to average (the last ones in the window); None = all.
    """
    if cycles is not None and (not isinstance(cycles, (int, np.integer)) or cycles < 1):
        raise ModelError(f"cycles: must be a whole number of cycles >= 1 or None, got {cycles!r}")
    ticks = _sorted_times(events, "flywheel_s")
    cams = _sorted_times(events, "cam_s")
    pulses = _sorted_times(events, "generator_s")
    index = _sorted_times(events, "generator_index_s")
    p = 2 * encoder.flywheel_ticks_per_rev
    starts = _flywheel_cycles(ticks, cams, p, cycles)
    n_cyc = starts.size
    grid = starts[0] + np.arange(n_cyc)[:, None] * p + np.arange(p + 1)[None, :]
    fw = ticks[grid]
    tau, period, drift = _average_cycle(fw)

    gamma = _generator_angle(pulses, index, encoder.generator_ticks_per_rev, encoder.dphi_g)
    if pulses.size < 4 or pulses[0] > fw[0, 0] or pulses[-1] < fw[-1, -1]:
        span = f"[{pulses[0]:.9g}, {pulses[-1]:.9g}] s" if pulses.size else "none"
        raise ModelError(
            f"events.generator_s: pulses span {span}; they must cover the flywheel window "
            f"[{fw[0, 0]:.9g}, {fw[-1, -1]:.9g}] s to give the twist at every tick"
        )
    theta = (grid[:, :-1] - starts[0]) * encoder.dphi_f - CubicSpline(pulses, gamma)(fw[:, :-1])
    theta = theta.mean(axis=0)
    twist_orders = np.fft.rfft(theta) / p
    mean = twist_orders[0].real
    mean -= 2.0 * np.pi * np.round(mean / (2.0 * np.pi))
    twist_orders[0] = mean + 2.0 * np.pi if mean <= -np.pi else mean
    return CycleSpeeds(
        time_orders_s=np.fft.rfft(tau) / p,
        twist_orders_rad=twist_orders,
        mean_speed_rad_s=4.0 * np.pi / period,
        mean_acceleration_rad_s2=-4.0 * np.pi * drift / period**3,
        cycles=n_cyc,
        t_start_s=float(fw[0, 0]),
        t_end_s=float(fw[-1, -1]),
    )
