"""Speed measurement chain of section 5.2: flywheel timer ticks, generator pulses, cam and index.

Event angles (docs/architecture.md): flywheel ticks at phi_f = j dphi_f (+ the mark's spacing
error), dphi_f = 2 pi every / holes; a cam event at phi_f = 4 pi m - dphi_f / 2, so the first
tick after it is cylinder 1's firing TDC; generator pulses at phi_g = i dphi_g (+ error),
dphi_g = 2 pi downsample / generator_pulses; a generator index event at phi_g = 2 pi m - dphi_g / 2.

The crossing times come from the continuous plant angle: between two plant samples the angle
is the cubic Hermite interpolant of (angle, speed) at both ends, and every target angle in
(phi(t_prev), phi(t)] is solved for exactly. An event is reported in the step in which its
angle is crossed; a step never drops one. Event times are then jittered (Gaussian) and
quantised down to the timer's count (floor), unless the sensors are ideal.

A shaft that stands or turns backwards gives no events: a sample interval with a zero or
negative speed at either end yields none on that shaft's channels (a plant at standstill,
or one that reports zero speed until its first step, docs/architecture.md). Samples with
positive speeds must describe a shaft turning forward, else the encoder raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from models.errors import ModelError, SimulationError

CHANNELS = ("flywheel_s", "generator_s", "cam_s", "generator_index_s")
_NEWTON_ITERATIONS = 6
_NEWTON_STEPS = range(_NEWTON_ITERATIONS)  # iterated per event on the streaming path


@dataclass(frozen=True)
class Events:
    """Event times [s] of the four channels, each sorted ascending."""

    flywheel_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    generator_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    cam_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    generator_index_s: np.ndarray = field(default_factory=lambda: np.empty(0))

    @classmethod
    def concatenate(cls, parts) -> Events:
        """Join the events of consecutive steps into one window."""
        parts = list(parts)
        return cls(
            *(
                np.concatenate([np.empty(0)] + [np.asarray(getattr(p, c), float) for p in parts])
                for c in CHANNELS
            )
        )

    def between(self, t_lo: float, t_hi: float) -> Events:
        """The events with t_lo <= t <= t_hi [s]."""
        return Events(*(x[(x >= t_lo) & (x <= t_hi)] for x in (getattr(self, c) for c in CHANNELS)))


def _check_int(name, value, lo):
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < lo:
        raise ModelError(f"{name}: must be an integer >= {lo}, got {value!r}")


def _check_errors(name, errors, n):
    if errors is None:
        return None
    e = np.asarray(errors, dtype=float)
    if e.shape != (n,) or not np.all(np.isfinite(e)):
        raise ModelError(
            f"{name}: must hold {n} finite angle errors [rad] (one per mark), got shape {e.shape}"
        )
    return e


@dataclass(frozen=True, eq=False)
class EncoderConfig:
    """Parameters of the measurement chain (defaults: the test engine of section 5.2).

    holes, every : flywheel holes per revolution and ticks every `every`-th hole (120, 3 -> 9 deg).
    timer_hz : nominal capture timer frequency [Hz] that quantises every event time (167 kHz);
        counts are converted to seconds with it.
    timer_error_ppm : the timer's actual frequency error [ppm] (a crystal's tolerance, 30 by
        default). With an exact timer and an exactly synchronous speed (750 rpm is 26720.000
        counts of 167 kHz per cycle) the quantisation repeats identically in every cycle and
        averaging cannot reduce it (a fixed 2.5 % of E_bar error in E_n); a real timer drifts
        against the grid by alpha = frac(counts per cycle) counts per cycle (0.80 at 30 ppm),
        and averaging C cycles is only as good as the phases n alpha mod 1 (n < C) fill the
        count: alpha near a fraction p / q with a small q leaves q clusters
        (studies/noise_floor.py).
    timer_phase : the counter's phase at t = 0 [counts, in [0, 1)]: events are counted as
        floor(t f (1 + timer_error_ppm 1e-6) + timer_phase) (one realisation of the timer).
    generator_pulses, downsample : generator encoder pulses per revolution and the
        down-sampling factor (7200 / 60 -> 120 pulses per revolution, 3 deg).
    flywheel_mark_error_rad : (holes // every,) angle error [rad] of each tick mark, repeated
        every revolution (tooth spacing errors); None = exact marks.
    generator_mark_error_rad : (generator_pulses // downsample,) likewise for the generator.
    jitter_s : RMS Gaussian timing jitter [s] added before quantisation.
    ideal : exact event times (no quantisation, no jitter); mark errors still apply.
    seed : seed of the jitter noise (one stream per channel).
    slots : most events per channel and step the streaming encoder may report (the FMU's
        fixed-size event slots); None = unlimited.
    min_counts_per_event : a timer must count at least this many periods between two
        consecutive events of a channel, else it is too slow for the speed.
    """

    holes: int = 120
    every: int = 3
    timer_hz: float = 167e3
    timer_error_ppm: float = 30.0
    timer_phase: float = 0.0
    generator_pulses: int = 7200
    downsample: int = 60
    flywheel_mark_error_rad: np.ndarray | None = None
    generator_mark_error_rad: np.ndarray | None = None
    jitter_s: float = 0.0
    ideal: bool = False
    seed: int = 0
    slots: int | None = 8
    min_counts_per_event: float = 10.0

    def __post_init__(self):
        _check_int("holes", self.holes, 1)
        _check_int("every", self.every, 1)
        _check_int("generator_pulses", self.generator_pulses, 1)
        _check_int("downsample", self.downsample, 1)
        if self.holes % self.every:
            raise ModelError(
                f"every: {self.every} must divide holes = {self.holes} (whole ticks per revolution)"
            )
        if self.generator_pulses % self.downsample:
            raise ModelError(
                f"downsample: {self.downsample} must divide generator_pulses = {self.generator_pulses}"
            )
        if not (np.isfinite(self.timer_hz) and self.timer_hz > 0):
            raise ModelError(f"timer_hz: must be a positive frequency [Hz], got {self.timer_hz!r}")
        if not (np.isfinite(self.timer_error_ppm) and abs(self.timer_error_ppm) < 1e4):
            raise ModelError(
                f"timer_error_ppm: must be finite and below 1e4 ppm in size, got {self.timer_error_ppm!r}"
            )
        if not (np.isfinite(self.timer_phase) and 0.0 <= self.timer_phase < 1.0):
            raise ModelError(f"timer_phase: must lie in [0, 1) counts, got {self.timer_phase!r}")
        if not (np.isfinite(self.jitter_s) and self.jitter_s >= 0):
            raise ModelError(f"jitter_s: must be >= 0 [s], got {self.jitter_s!r}")
        if self.ideal and self.jitter_s > 0:
            raise ModelError(
                f"jitter_s: ideal sensors have no jitter, got jitter_s = {self.jitter_s}"
            )
        if self.slots is not None:
            _check_int("slots", self.slots, 1)
        if not self.min_counts_per_event > 0:
            raise ModelError(
                f"min_counts_per_event: must be > 0, got {self.min_counts_per_event!r}"
            )
        object.__setattr__(
            self,
            "flywheel_mark_error_rad",
            _check_errors(
                "flywheel_mark_error_rad", self.flywheel_mark_error_rad, self.flywheel_ticks_per_rev
            ),
        )
        object.__setattr__(
            self,
            "generator_mark_error_rad",
            _check_errors(
                "generator_mark_error_rad",
                self.generator_mark_error_rad,
                self.generator_ticks_per_rev,
            ),
        )
        for name, e, pitch in (
            ("flywheel_mark_error_rad", self.flywheel_mark_error_rad, self.dphi_f),
            ("generator_mark_error_rad", self.generator_mark_error_rad, self.dphi_g),
        ):
            if e is not None and np.max(np.abs(e)) >= pitch / 4:
                raise ModelError(
                    f"{name}: errors up to {np.max(np.abs(e)):.3g} rad; must stay below a "
                    f"quarter of the mark pitch, {pitch / 4:.3g} rad"
                )

    @property
    def flywheel_ticks_per_rev(self) -> int:
        return self.holes // self.every

    @property
    def generator_ticks_per_rev(self) -> int:
        return self.generator_pulses // self.downsample

    @property
    def dphi_f(self) -> float:
        """Flywheel tick pitch [rad]."""
        return 2.0 * np.pi / self.flywheel_ticks_per_rev

    @property
    def dphi_g(self) -> float:
        """Generator pulse pitch [rad]."""
        return 2.0 * np.pi / self.generator_ticks_per_rev

    def channel_pitch_rad(self) -> dict[str, float]:
        """Angle between consecutive events of each channel [rad]."""
        return {
            "flywheel_s": self.dphi_f,
            "generator_s": self.dphi_g,
            "cam_s": 4.0 * np.pi,
            "generator_index_s": 2.0 * np.pi,
        }

    def max_events_per_step(self, step_s: float, speed_rad_s: float) -> dict[str, int]:
        """Most events per channel in one step of `step_s` [s] at shaft speeds up to `speed_rad_s`."""
        spread = {
            "flywheel_s": self.flywheel_mark_error_rad,
            "generator_s": self.generator_mark_error_rad,
        }
        out = {}
        for c, p in self.channel_pitch_rad().items():
            e = spread.get(c)
            span = speed_rad_s * step_s + (0.0 if e is None else 2.0 * float(np.max(np.abs(e))))
            out[c] = int(np.ceil(span / p * (1.0 - 1e-12)))
        return out

    def check_timer(self, speed_rad_s: float, t: float | None = None) -> None:
        """Raise if the timer counts fewer than `min_counts_per_event` between two events
        (nothing to count at zero or negative speed)."""
        if self.ideal or speed_rad_s <= 0:
            return
        interval = min(self.dphi_f, self.dphi_g) / speed_rad_s
        counts = interval * self.timer_hz
        if counts < self.min_counts_per_event:
            need = self.min_counts_per_event / interval
            where = "" if t is None else f" at t = {t:.6g} s"
            raise ModelError(
                f"timer_hz: {self.timer_hz:.6g} Hz is too slow for {speed_rad_s:.6g} rad/s{where}: "
                f"{counts:.3g} counts between events, at least {self.min_counts_per_event:g} required "
                f"(timer_hz >= {need:.6g} Hz, or ideal sensors)"
            )


def random_mark_errors(n_marks: int, rms_rad: float, seed: int = 0) -> np.ndarray:
    """Zero-mean random mark (tooth spacing) errors [rad] with the given RMS."""
    e = np.random.default_rng(seed).normal(size=n_marks)
    e -= e.mean()
    return e * (rms_rad / np.sqrt(np.mean(e**2))) if rms_rad > 0 else np.zeros(n_marks)


def _all(x) -> bool:
    """np.all without its overhead on a single bool (the streaming hot path)."""
    return bool(x) if isinstance(x, (bool, np.bool_)) else bool(np.all(x))


def _unit_hermite_inverse(alpha, beta, y):
    """s in [0, 1] with f(s) = y for the unit Hermite cubic f(s) = c3 s^3 + c2 s^2 + alpha s.

    f(0) = 0, f(1) = 1, f'(0) = alpha, f'(1) = beta (monotone, checked before). Newton from the
    linear guess, arithmetic only, so it runs on floats (streaming) and arrays (batch) alike;
    bisection if Newton has not converged.
    """
    c3, c2 = alpha + beta - 2.0, 3.0 - 2.0 * alpha - beta
    s = y
    for _ in range(_NEWTON_ITERATIONS):
        s = s - (((c3 * s + c2) * s + alpha) * s - y) / ((3.0 * c3 * s + 2.0 * c2) * s + alpha)
    if _all((abs(((c3 * s + c2) * s + alpha) * s - y) <= 1e-14) & (s >= 0.0) & (s <= 1.0)):
        return s
    lo, hi = np.zeros_like(np.atleast_1d(y)), np.ones_like(np.atleast_1d(y))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = ((c3 * mid + c2) * mid + alpha) * mid < y
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return 0.5 * (lo + hi) if np.ndim(y) else float(0.5 * (lo + hi)[0])


def _hermite_crossings(t0, t1, p0, p1, w0, w1, pitch, offset, errors, emax):
    """Times at which the Hermite-interpolated angle crosses offset + j pitch + errors[j mod M].

    Arrays over sample intervals (p1 > p0, w > 0, monotone interpolant); returns the times of
    the targets in (p0, p1], interval by interval, in increasing order.
    """
    j_lo = np.floor((p0 - offset - emax) / pitch).astype(np.int64)
    j_hi = np.floor((p1 - offset + emax) / pitch).astype(np.int64)
    counts = j_hi - j_lo + 1
    owner = np.repeat(np.arange(p0.size), counts)
    first = np.cumsum(counts) - counts
    j = j_lo[owner] + (np.arange(owner.size) - first[owner])
    target = offset + j * pitch
    if errors is not None:
        target = target + errors[np.mod(j, errors.size)]
    keep = (target > p0[owner]) & (target <= p1[owner])
    owner, target = owner[keep], target[keep]
    dp = (p1 - p0)[owner]
    h = (t1 - t0)[owner]
    s = _unit_hermite_inverse(w0[owner] * h / dp, w1[owner] * h / dp, (target - p0[owner]) / dp)
    return t0[owner] + s * h


def _hermite_crossings_step(t0, t1, p0, p1, w0, w1, targets, timer):
    """`_hermite_crossings` for one sample interval of Python floats (the streaming hot
    path): for each (pitch, offset, errors, emax) of ``targets`` (the channels of one shaft)
    a list of times, quantised as in `_Channels.encode` if ``timer`` = (true frequency [Hz],
    phase [counts], nominal frequency [Hz]) is given; None if the samples fail
    `_check_samples` (the caller raises its error).

    The same arithmetic as `_check_samples`, `_unit_hermite_inverse` and the quantisation,
    operation for operation, in floats: Newton stops early only at a fixed point (an
    iteration that leaves s unchanged leaves it unchanged for good) and reuses that
    iteration's residual, so the times are bit for bit those of the batch path; errors is
    a tuple of floats here.
    """
    if not (
        t1 > t0 and w0 > 0 and w1 > 0 and p1 > p0 and abs(p1) < math.inf and abs(w1) < math.inf
    ):
        return None
    dp, h = p1 - p0, t1 - t0
    alpha, beta = w0 * h / dp, w1 * h / dp
    c3, c2 = alpha + beta - 2.0, 3.0 - 2.0 * alpha - beta
    if c3 > 0 and c2 < 0 and -c2 < 3.0 * c3 and 3.0 * c3 * alpha - c2 * c2 <= 0:
        return None
    d3, d2 = 3.0 * c3, 2.0 * c2
    true_hz, phase, hz = timer or (None, None, None)
    out = []
    for pitch, offset, errors, emax in targets:
        times = []
        j, j_end = (
            math.floor((p0 - offset - emax) / pitch),
            math.floor((p1 - offset + emax) / pitch),
        )
        while j <= j_end:
            target = offset + j * pitch
            if errors is not None:
                target = target + errors[j % len(errors)]
            j += 1
            if not p0 < target <= p1:
                continue
            y = (target - p0) / dp
            s = y
            for _ in _NEWTON_STEPS:
                r = ((c3 * s + c2) * s + alpha) * s - y
                s_next = s - r / ((d3 * s + d2) * s + alpha)
                if s_next == s:
                    break
                s = s_next
            else:
                r = ((c3 * s + c2) * s + alpha) * s - y
            if not (abs(r) <= 1e-14 and 0.0 <= s <= 1.0):
                s = _unit_hermite_inverse(alpha, beta, y)
            if true_hz is None:
                times.append(t0 + s * h)
            else:
                times.append(math.floor((t0 + s * h) * true_hz + phase) / hz)
        out.append(times)
    return out


def _check_samples(t0, t1, p0, p1, w0, w1, name):
    """Positive speeds, increasing angle and a monotone Hermite interpolant, else an error.

    Arithmetic only: works on floats and on arrays over sample intervals.
    """
    ok = (t1 > t0) & (w0 > 0) & (w1 > 0) & (p1 > p0) & (np.abs(p1) < np.inf) & (np.abs(w1) < np.inf)
    if not _all(ok):
        i = int(np.flatnonzero(np.logical_not(np.atleast_1d(ok)))[0])
        a = [np.atleast_1d(x)[i] for x in (t0, t1, p0, p1, w0, w1)]
        raise SimulationError(
            f"{name}: at t = {a[1]:.9g} s the samples (angle {a[2]:.9g} -> {a[3]:.9g} rad, speed "
            f"{a[4]:.6g} -> {a[5]:.6g} rad/s, over {a[1] - a[0]:.3g} s) do not describe a shaft "
            "turning forward; the encoder needs increasing time, and increasing angle where the "
            "speeds are positive (a speed <= 0 gives no events)"
        )
    # f'(s) = 3 c3 s^2 + 2 c2 s + alpha > 0 on [0, 1]: f'(0) = alpha, f'(1) = beta are > 0, so
    # only a convex f' (c3 > 0) with its vertex -c2 / (3 c3) inside (0, 1) can dip below zero
    dp, h = p1 - p0, t1 - t0
    alpha, beta = w0 * h / dp, w1 * h / dp
    c3, c2 = alpha + beta - 2.0, 3.0 - 2.0 * alpha - beta
    bad = (c3 > 0) & (c2 < 0) & (-c2 < 3.0 * c3) & (3.0 * c3 * alpha - c2 * c2 <= 0)
    if not _all(np.logical_not(bad)):
        i = int(np.flatnonzero(np.atleast_1d(bad))[0])
        a = [np.atleast_1d(x)[i] for x in (t1, w0, w1, dp, h)]
        raise SimulationError(
            f"{name}: at t = {a[0]:.9g} s the speeds {a[1]:.6g}, {a[2]:.6g} rad/s do not fit the angle "
            f"advance {a[3]:.6g} rad over {a[4]:.3g} s: the interpolated angle would run backwards and "
            "crossings would be ambiguous; the sampling is too coarse for the speed ripple (use a "
            "smaller communication step)"
        )


def _shaft_step(t0, t1, p0, p1, w0, w1, targets, timer, name):
    """`_hermite_crossings_step` for one shaft, with no events where the shaft stands or
    turns backwards (a speed <= 0 at either end) and `_check_samples`' error where the
    samples are unusable."""
    if (w0 <= 0 or w1 <= 0) and t1 > t0:
        return [[] for _ in targets]
    times = _hermite_crossings_step(t0, t1, p0, p1, w0, w1, targets, timer)
    if times is None:
        _check_samples(t0, t1, p0, p1, w0, w1, name)
    return times


def _turning(t0, t1, p0, p1, w0, w1):
    """The sample intervals (arrays) without those with a zero or negative speed at either
    end, which give no events; NaN speeds and non-increasing times stay, for
    `_check_samples` to refuse."""
    keep = np.logical_not((w0 <= 0) | (w1 <= 0)) | np.logical_not(t1 > t0)
    return tuple(x[keep] for x in (t0, t1, p0, p1, w0, w1))


class _Channels:
    """Per-channel event generation shared by the streaming and the batch encoder."""

    def __init__(self, config: EncoderConfig):
        self.config = config
        seeds = np.random.SeedSequence(config.seed).spawn(len(CHANNELS))
        self.rng = {c: np.random.default_rng(s) for c, s in zip(CHANNELS, seeds)}
        pf, pg = config.dphi_f, config.dphi_g
        # channel -> (shaft, pitch, offset, mark errors, largest mark error)
        self.spec = {}
        for c, shaft, pitch, offset, errors in (
            ("flywheel_s", "f", pf, 0.0, config.flywheel_mark_error_rad),
            ("generator_s", "g", pg, 0.0, config.generator_mark_error_rad),
            ("cam_s", "f", 4.0 * np.pi, -0.5 * pf, None),
            ("generator_index_s", "g", 2.0 * np.pi, -0.5 * pg, None),
        ):
            emax = 0.0 if errors is None else float(np.max(np.abs(errors)))
            self.spec[c] = (shaft, pitch, offset, errors, emax)
        self._timer_true_hz = config.timer_hz * (1.0 + 1e-6 * config.timer_error_ppm)
        # for step_times: per shaft its channels' (pitch, offset, errors as floats, emax);
        # the timer quantises in the crossing loop unless jitter comes first
        fw, gen, cam, idx = (
            (pitch, offset, None if errors is None else tuple(errors.tolist()), emax)
            for _, pitch, offset, errors, emax in self.spec.values()
        )
        self._targets_f, self._targets_g = (fw, cam), (gen, idx)
        self._timer = (self._timer_true_hz, config.timer_phase, config.timer_hz)
        self._jitter = not config.ideal and config.jitter_s > 0
        self._step_timer = None if config.ideal or self._jitter else self._timer

    def encode(self, t0, t1, f0, f1, wf0, wf1, g0, g1, wg0, wg1) -> Events:
        """Events over sample intervals: arrays (batch) or floats (one streaming step)."""
        if not np.ndim(t0):
            return self.encode_step(t0, t1, f0, f1, wf0, wf1, g0, g1, wg0, wg1)
        shafts = {
            "f": _turning(t0, t1, f0, f1, wf0, wf1),
            "g": _turning(t0, t1, g0, g1, wg0, wg1),
        }
        _check_samples(*shafts["f"], "flywheel")
        _check_samples(*shafts["g"], "generator")
        out = []
        for c in CHANNELS:
            shaft, pitch, offset, errors, emax = self.spec[c]
            times = _hermite_crossings(*shafts[shaft], pitch, offset, errors, emax)
            if not self.config.ideal:
                if self.config.jitter_s > 0:
                    times = times + self.rng[c].normal(0.0, self.config.jitter_s, size=times.size)
                times = (
                    np.floor(times * self._timer_true_hz + self.config.timer_phase)
                    / self.config.timer_hz
                )
            out.append(times)
        return Events(*out)

    def encode_step(self, t0, t1, f0, f1, wf0, wf1, g0, g1, wg0, wg1) -> Events:
        """`encode` for one sample interval of floats (bit-identical to the batch path)."""
        return Events(
            *(np.array(x) for x in self.step_times(t0, t1, f0, f1, wf0, wf1, g0, g1, wg0, wg1))
        )

    def step_times(self, t0, t1, f0, f1, wf0, wf1, g0, g1, wg0, wg1) -> list:
        """The event times of one sample interval as four lists of floats (CHANNELS order):
        the arithmetic of `encode` in Python floats, numpy only for the jitter draws. A
        shaft with a zero or negative speed at either end gives no events."""
        timer = self._step_timer
        f = _shaft_step(t0, t1, f0, f1, wf0, wf1, self._targets_f, timer, "flywheel")
        g = _shaft_step(t0, t1, g0, g1, wg0, wg1, self._targets_g, timer, "generator")
        out = [f[0], g[0], f[1], g[1]]
        if self._jitter:
            true_hz, phase, hz = self._timer
            for i, c in enumerate(CHANNELS):
                x = (
                    np.array(out[i])
                    + self.rng[c].normal(0.0, self.config.jitter_s, size=len(out[i]))
                ).tolist()
                out[i] = [math.floor(v * true_hz + phase) / hz for v in x]
        return out

    def get_state(self):
        return {c: r.bit_generator.state for c, r in self.rng.items()}

    def set_state(self, s):
        for c, r in self.rng.items():
            r.bit_generator.state = s[c]


class Encoder:
    """Streaming encoder: plant samples one communication step apart in, events out.

    Lifecycle: construct with the initial sample, then call ``update`` once per step with
    strictly increasing t. A sample at zero or negative speed is accepted anywhere (the
    interval to or from it gives no events on that shaft), so an encoder may start from a
    plant that stands or reports zero speed before its first step. ``get_state`` / ``set_state`` save and restore everything
    (last sample and noise generators) for FMU rollback.
    """

    def __init__(
        self,
        config: EncoderConfig,
        t0: float,
        phi_f0: float,
        w_f0: float,
        phi_g0: float,
        w_g0: float,
    ):
        self.config = config
        config.check_timer(max(w_f0, w_g0), t0)
        self._channels = _Channels(config)
        # speeds below this pass check_timer with a margin of 1e-9 (inf for ideal sensors)
        self._timer_speed_ok = (
            math.inf
            if config.ideal
            else (1.0 - 1e-9)
            * min(config.dphi_f, config.dphi_g)
            * config.timer_hz
            / config.min_counts_per_event
        )
        self._last = (float(t0), float(phi_f0), float(w_f0), float(phi_g0), float(w_g0))

    def update(self, t: float, phi_f: float, w_f: float, phi_g: float, w_g: float) -> Events:
        """Events whose angles are crossed in (t_prev, t]; raises if a channel overflows its slots."""
        return Events(*(np.array(x) for x in self.update_times(t, phi_f, w_f, phi_g, w_g)))

    def update_times(self, t: float, phi_f: float, w_f: float, phi_g: float, w_g: float) -> list:
        """`update` without the Events: the four channels' times as lists of floats
        (CHANNELS order), for a caller that copies them on (the FMU's slots)."""
        t0, f0, wf0, g0, wg0 = self._last
        t, phi_f, w_f, phi_g, w_g = float(t), float(phi_f), float(w_f), float(phi_g), float(w_g)
        speed = max(w_f, w_g, wf0, wg0)
        if not speed < self._timer_speed_ok:  # near or past the limit: the exact check
            self.config.check_timer(speed, t)
        times = self._channels.step_times(t0, t, f0, phi_f, wf0, w_f, g0, phi_g, wg0, w_g)
        slots = self.config.slots
        if slots is not None and max(map(len, times)) > slots:
            c, n = next((c, len(x)) for c, x in zip(CHANNELS, times) if len(x) > slots)
            raise SimulationError(
                f"{c}: {n} events in the step ({t0:.9g}, {t:.9g}] s but only {slots} slots; "
                f"the step of {t - t0:.3g} s is too long for the speed (use a shorter step "
                f"or slots >= {n})"
            )
        self._last = (t, phi_f, w_f, phi_g, w_g)
        return times

    def get_state(self) -> dict:
        return {"last": tuple(self._last), "rng": self._channels.get_state()}

    def set_state(self, state: dict) -> None:
        self._last = tuple(float(x) for x in state["last"])
        self._channels.set_state(state["rng"])


def encode_trajectory(
    config: EncoderConfig, t_s, phi_f_rad, w_f_rad_s, phi_g_rad, w_g_rad_s
) -> Events:
    """Events of a whole sampled trajectory in (t[0], t[-1]] (no slot limit).

    Gives the same events as an ``Encoder`` fed the same samples one by one.
    """
    arrays = [np.asarray(x, dtype=float) for x in (t_s, phi_f_rad, w_f_rad_s, phi_g_rad, w_g_rad_s)]
    n = arrays[0].size
    if n < 2 or any(x.shape != (n,) for x in arrays):
        raise ModelError(
            f"t_s, phi_f_rad, ...: need five 1-D arrays of the same length >= 2, "
            f"got shapes {[x.shape for x in arrays]}"
        )
    config.check_timer(float(max(np.max(arrays[2]), np.max(arrays[4]))))
    t, f, wf, g, wg = arrays
    return _Channels(config).encode(
        t[:-1], t[1:], f[:-1], f[1:], wf[:-1], wf[1:], g[:-1], g[1:], wg[:-1], wg[1:]
    )
