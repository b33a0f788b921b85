"""Stage 1 of the algorithm: speeds of flywheel and generator from encoder events, averaged
over whole cycles in the crank-angle domain and expressed as Fourier orders.

Each channel's event times t(phi) at its known mark angles are averaged cycle by cycle
(interval by interval, after removing a linear speed drift), and the periodic part of
tau(phi) = t(phi) - phi / Omega is Fourier analysed. To first order in the speed ripple the
angle deviation from uniform rotation is psi = -Omega tau, so the speed has the orders
V_k = j (k Omega / 2) psi_hat_k (order k / 2). Generator orders are referred to the flywheel
angle through the mean twist: phi_g = phi_f - theta_bar. Speed orders follow the convention
of eq. (18): w(phi) = sum_{k=-K..K} V_k exp(j k phi / 2), V_{-k} = conj(V_k), V_0 the mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from models.errors import ModelError, SimulationError
from models.sensors import EncoderConfig


@dataclass(frozen=True)
class CycleSpeeds:
    """Cycle-averaged speed orders of flywheel and generator in the flywheel angle domain.

    flywheel_orders, generator_orders : (K+1,) complex V_k [rad/s], k = 0..K (V_0 = mean speed).
    mean_speed_rad_s : Omega, 4 pi over the mean cycle duration of the flywheel.
    mean_twist_rad : mean phi_f - phi_g over whole generator cycles, in (-pi, pi].
    mean_acceleration_rad_s2 : linear speed drift of the flywheel over the window.
    cycles : number of cycles averaged; t_start_s, t_end_s : times of the first and the
        last flywheel tick of the window (cylinder 1's TDC).
    """

    flywheel_orders: np.ndarray
    generator_orders: np.ndarray
    mean_speed_rad_s: float
    mean_twist_rad: float
    mean_acceleration_rad_s2: float
    cycles: int
    t_start_s: float
    t_end_s: float


def _sorted_times(events, name) -> np.ndarray:
    x = np.asarray(getattr(events, name), dtype=float).ravel()
    if not np.all(np.isfinite(x)):
        raise ModelError(f"events.{name}: holds non-finite times")
    if np.any(np.diff(x) <= 0):
        i = int(np.flatnonzero(np.diff(x) <= 0)[0])
        raise SimulationError(f"events.{name}: times not strictly increasing at t = {x[i]:.9g} s "
                              "(timer too slow or jitter larger than the event spacing)")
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


def _speed_orders(tau: np.ndarray, period: float, max_harmonic: int, phase_rad: float = 0.0):
    """V_k, k = 0..K, of a channel from its tau samples (origin shifted by phase_rad)."""
    omega = 4.0 * np.pi / period
    k = np.arange(max_harmonic + 1)
    tau_hat = np.fft.rfft(tau)[: max_harmonic + 1] / tau.size
    v = 1j * (k * omega / 2.0) * (-omega * tau_hat) * np.exp(-0.5j * k * phase_rad)
    v[0] = omega
    return v


def _flywheel_cycles(ticks, cams, per_cycle, cycles):
    """Index of the TDC tick that starts each of the last `cycles` whole cycles."""
    first = np.searchsorted(ticks, cams, side="right")  # first tick after each cam event
    counts = np.diff(first)
    if np.any(counts[first[1:] < ticks.size] != per_cycle):
        c = int(np.flatnonzero((counts != per_cycle) & (first[1:] < ticks.size))[0])
        raise SimulationError(
            f"events.flywheel_s: {counts[c]} ticks between the cam events at t = {cams[c]:.9g} s and "
            f"{cams[c + 1]:.9g} s; expected {per_cycle} (events lost, or the estimator's encoder "
            "configuration differs from the sensor's)"
        )
    starts = first[:-1][first[1:] < ticks.size]  # whole cycles: the closing TDC tick is present
    available = starts.size
    n = available if cycles is None else cycles
    if available == 0 or n > available:
        raise ModelError(
            f"events: the window holds {available} whole cycles (cam to cam, with the tick at "
            f"cylinder 1's TDC that closes each); {n if n else 'at least 1'} needed"
        )
    return starts[available - n:]


def _generator_numbers(pulses, index, per_rev):
    """Pulse numbers with pulse 0 at the first index revolution (angle 2 pi m)."""
    if index.size == 0:
        raise ModelError("events.generator_index_s: no generator index event in the window")
    first = np.searchsorted(pulses, index, side="right")
    gaps = np.diff(first)
    wrong = (gaps != per_rev) & (first[1:] < pulses.size)
    if np.any(wrong):
        c = int(np.flatnonzero(wrong)[0])
        raise SimulationError(
            f"events.generator_s: {gaps[c]} pulses between the index events at t = {index[c]:.9g} s "
            f"and {index[c + 1]:.9g} s; expected {per_rev} (events lost or encoder configuration differs)"
        )
    return np.arange(pulses.size) - first[0]


def cycle_speeds(events, encoder: EncoderConfig, cycles: int | None, max_harmonic: int) -> CycleSpeeds:
    """Cycle-averaged speed orders V_k, k = 0..max_harmonic, from a window of events.

    Parameters
    ----------
    events : object with ``flywheel_s``, ``generator_s``, ``cam_s``, ``generator_index_s``
        (models.sensors.Events), covering whole cycles from a cam event to past the next.
    encoder : the sensor configuration (mark pitches).
    cycles : how many whole cycles to average (the last ones in the window); None = all.
    max_harmonic : K, below the Nyquist harmonic of the flywheel ticks.
    """
    if cycles is not None and (not isinstance(cycles, (int, np.integer)) or cycles < 1):
        raise ModelError(f"cycles: must be a whole number of cycles >= 1 or None, got {cycles!r}")
    ticks = _sorted_times(events, "flywheel_s")
    cams = _sorted_times(events, "cam_s")
    pulses = _sorted_times(events, "generator_s")
    index = _sorted_times(events, "generator_index_s")
    p = 2 * encoder.flywheel_ticks_per_rev
    g = 2 * encoder.generator_ticks_per_rev
    if not 0 <= max_harmonic < p / 2:
        raise ModelError(f"max_harmonic: {max_harmonic} must be below the Nyquist harmonic {p // 2} "
                         f"of {p} flywheel ticks per cycle")
    starts = _flywheel_cycles(ticks, cams, p, cycles)
    n_cyc = starts.size
    if np.any(np.diff(starts) != p):
        raise ModelError("events: the whole cycles of the window are not consecutive")
    i0 = int(starts[0])
    fw = ticks[i0 + np.arange(n_cyc)[:, None] * p + np.arange(p + 1)[None, :]]
    tau_f, period_f, drift_f = _average_cycle(fw)

    # generator: a run of whole generator cycles, centred on the flywheel window, within the
    # flywheel ticks' time range (to interpolate the flywheel angle at the pulses)
    numbers = _generator_numbers(pulses, index, g // 2)
    ok = np.flatnonzero(pulses >= ticks[0])
    ok_last = np.flatnonzero(pulses <= ticks[-1])
    if ok.size == 0 or ok_last.size == 0 or ok_last[-1] - ok[0] < n_cyc * g:
        raise ModelError(f"events.generator_s: fewer than {n_cyc * g + 1} generator pulses within the "
                         "flywheel ticks' time range; the window must cover whole cycles of both shafts")
    centre = 0.5 * (fw[0, 0] + fw[-1, -1])
    lo, hi = ok[0], ok_last[-1] - n_cyc * g
    mid = pulses[np.arange(lo, hi + 1) + n_cyc * g // 2]
    j0 = lo + int(np.argmin(np.abs(mid - centre)))
    gen = pulses[j0 + np.arange(n_cyc)[:, None] * g + np.arange(g + 1)[None, :]]
    tau_g, period_g, _ = _average_cycle(gen)

    # mean twist over the generator run, with the flywheel angle interpolated at the pulses
    phi_f_rel = (np.arange(ticks.size) - i0) * encoder.dphi_f
    run = j0 + np.arange(n_cyc * g)
    phi_g_rel = numbers[run] * encoder.dphi_g
    twist_rel = float(np.mean(CubicSpline(ticks, phi_f_rel)(pulses[run]) - phi_g_rel))
    twist = twist_rel - 2.0 * np.pi * np.round(twist_rel / (2.0 * np.pi))
    if twist <= -np.pi:
        twist += 2.0 * np.pi
    omega = 4.0 * np.pi / period_f
    return CycleSpeeds(
        flywheel_orders=_speed_orders(tau_f, period_f, max_harmonic),
        generator_orders=_speed_orders(tau_g, period_g, max_harmonic,
                                       phase_rad=twist_rel + numbers[j0] * encoder.dphi_g),
        mean_speed_rad_s=omega,
        mean_twist_rad=twist,
        mean_acceleration_rad_s2=-4.0 * np.pi * drift_f / period_f ** 3,
        cycles=n_cyc,
        t_start_s=float(fw[0, 0]),
        t_end_s=float(fw[-1, -1]),
    )
