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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models.errors import ModelError, SimulationError

CHANNELS = ("flywheel_s", "generator_s", "cam_s", "generator_index_s")
_NEWTON_ITERATIONS = 60


@dataclass(frozen=True)
class Events:
    """Event times [s] of the four channels, each sorted ascending."""

    flywheel_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    generator_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    cam_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    generator_index_s: np.ndarray = field(default_factory=lambda: np.empty(0))

    @classmethod
    def concatenate(cls, parts) -> "Events":
        """Join the events of consecutive steps into one window."""
        parts = list(parts)
        return cls(*(np.concatenate([np.empty(0)] + [np.asarray(getattr(p, c), float) for p in parts])
                     for c in CHANNELS))

    def between(self, t_lo: float, t_hi: float) -> "Events":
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
        raise ModelError(f"{name}: must hold {n} finite angle errors [rad] (one per mark), got shape {e.shape}")
    return e


@dataclass(frozen=True, eq=False)
class EncoderConfig:
    """Parameters of the measurement chain (defaults: the test engine of section 5.2).

    holes, every : flywheel holes per revolution and ticks every `every`-th hole (120, 3 -> 9 deg).
    timer_hz : capture timer frequency [Hz] that quantises every event time (167 kHz).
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
            raise ModelError(f"every: {self.every} must divide holes = {self.holes} (whole ticks per revolution)")
        if self.generator_pulses % self.downsample:
            raise ModelError(
                f"downsample: {self.downsample} must divide generator_pulses = {self.generator_pulses}"
            )
        if not (np.isfinite(self.timer_hz) and self.timer_hz > 0):
            raise ModelError(f"timer_hz: must be a positive frequency [Hz], got {self.timer_hz!r}")
        if not (np.isfinite(self.jitter_s) and self.jitter_s >= 0):
            raise ModelError(f"jitter_s: must be >= 0 [s], got {self.jitter_s!r}")
        if self.ideal and self.jitter_s > 0:
            raise ModelError(f"jitter_s: ideal sensors have no jitter, got jitter_s = {self.jitter_s}")
        if self.slots is not None:
            _check_int("slots", self.slots, 1)
        if not self.min_counts_per_event > 0:
            raise ModelError(f"min_counts_per_event: must be > 0, got {self.min_counts_per_event!r}")
        object.__setattr__(self, "flywheel_mark_error_rad",
                           _check_errors("flywheel_mark_error_rad", self.flywheel_mark_error_rad,
                                         self.flywheel_ticks_per_rev))
        object.__setattr__(self, "generator_mark_error_rad",
                           _check_errors("generator_mark_error_rad", self.generator_mark_error_rad,
                                         self.generator_ticks_per_rev))
        for name, e, pitch in (("flywheel_mark_error_rad", self.flywheel_mark_error_rad, self.dphi_f),
                               ("generator_mark_error_rad", self.generator_mark_error_rad, self.dphi_g)):
            if e is not None and np.max(np.abs(e)) >= pitch / 4:
                raise ModelError(f"{name}: errors up to {np.max(np.abs(e)):.3g} rad; must stay below a "
                                 f"quarter of the mark pitch, {pitch / 4:.3g} rad")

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
        return {"flywheel_s": self.dphi_f, "generator_s": self.dphi_g,
                "cam_s": 4.0 * np.pi, "generator_index_s": 2.0 * np.pi}

    def max_events_per_step(self, step_s: float, speed_rad_s: float) -> dict[str, int]:
        """Most events per channel in one step of `step_s` [s] at shaft speeds up to `speed_rad_s`."""
        spread = {"flywheel_s": self.flywheel_mark_error_rad, "generator_s": self.generator_mark_error_rad}
        out = {}
        for c, p in self.channel_pitch_rad().items():
            e = spread.get(c)
            span = speed_rad_s * step_s + (0.0 if e is None else 2.0 * float(np.max(np.abs(e))))
            out[c] = int(np.ceil(span / p * (1.0 - 1e-12)))
        return out

    def check_timer(self, speed_rad_s: float, t: float | None = None) -> None:
        """Raise if the timer counts fewer than `min_counts_per_event` between two events."""
        if self.ideal:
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
    return e * (rms_rad / np.sqrt(np.mean(e ** 2))) if rms_rad > 0 else np.zeros(n_marks)


def _hermite_crossings(t0, t1, p0, p1, w0, w1, pitch, offset, errors):
    """Times at which the Hermite-interpolated angle crosses offset + j pitch + errors[j mod M].

    All arguments but pitch/offset/errors are arrays over sample intervals (p1 > p0, w > 0,
    monotone interpolant). Returns (times, interval index) of the targets in (p0, p1].
    """
    emax = 0.0 if errors is None else float(np.max(np.abs(errors)))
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
    alpha = w0[owner] * h / dp
    beta = w1[owner] * h / dp
    y = (target - p0[owner]) / dp
    c3, c2 = alpha + beta - 2.0, 3.0 - 2.0 * alpha - beta
    s, lo, hi = y.copy(), np.zeros_like(y), np.ones_like(y)
    for _ in range(_NEWTON_ITERATIONS):
        f = ((c3 * s + c2) * s + alpha) * s - y
        lo = np.where(f < 0, s, lo)
        hi = np.where(f >= 0, s, hi)
        d = (3.0 * c3 * s + 2.0 * c2) * s + alpha
        s_new = s - f / d
        s_new = np.where((s_new > lo) & (s_new < hi), s_new, 0.5 * (lo + hi))
        done = np.max(np.abs(s_new - s), initial=0.0) < 1e-15
        s = s_new
        if done:
            break
    s = np.where(y == 1.0, 1.0, s)
    return t0[owner] + s * h, owner


def _check_samples(t0, t1, p0, p1, w0, w1, name):
    """Positive speeds, increasing angle and a monotone Hermite interpolant, else an error."""
    bad = ~((t1 > t0) & (w0 > 0) & (w1 > 0) & (p1 > p0) & np.isfinite(p1) & np.isfinite(w1))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise SimulationError(
            f"{name}: at t = {t1[i]:.9g} s the samples (angle {p0[i]:.9g} -> {p1[i]:.9g} rad, speed "
            f"{w0[i]:.6g} -> {w1[i]:.6g} rad/s, over {t1[i] - t0[i]:.3g} s) do not describe a shaft "
            "turning forward; the encoder needs increasing time and angle and positive speed"
        )
    # f'(s) = 3 c3 s^2 + 2 c2 s + alpha >= 0 on [0, 1] (alpha, beta > 0 checked above)
    dp, h = p1 - p0, t1 - t0
    alpha, beta = w0 * h / dp, w1 * h / dp
    c3, c2 = alpha + beta - 2.0, 3.0 - 2.0 * alpha - beta
    with np.errstate(divide="ignore", invalid="ignore"):
        s_v = np.where(c3 != 0, -c2 / (3.0 * c3), -1.0)
    inside = (s_v > 0) & (s_v < 1)
    d_min = np.where(inside, (3.0 * c3 * s_v + 2.0 * c2) * s_v + alpha, 1.0)
    bad = d_min <= 0
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise SimulationError(
            f"{name}: at t = {t1[i]:.9g} s the speeds {w0[i]:.6g}, {w1[i]:.6g} rad/s do not fit the angle "
            f"advance {dp[i]:.6g} rad over {h[i]:.3g} s: the interpolated angle would run backwards and "
            "crossings would be ambiguous; the sampling is too coarse for the speed ripple (use a "
            "smaller communication step)"
        )


class _Channels:
    """Per-channel event generation shared by the streaming and the batch encoder."""

    def __init__(self, config: EncoderConfig):
        self.config = config
        seeds = np.random.SeedSequence(config.seed).spawn(len(CHANNELS))
        self.rng = {c: np.random.default_rng(s) for c, s in zip(CHANNELS, seeds)}
        pf, pg = config.dphi_f, config.dphi_g
        # channel -> (shaft, pitch, offset, mark errors)
        self.spec = {
            "flywheel_s": ("f", pf, 0.0, config.flywheel_mark_error_rad),
            "generator_s": ("g", pg, 0.0, config.generator_mark_error_rad),
            "cam_s": ("f", 4.0 * np.pi, -0.5 * pf, None),
            "generator_index_s": ("g", 2.0 * np.pi, -0.5 * pg, None),
        }

    def encode(self, t0, t1, f0, f1, wf0, wf1, g0, g1, wg0, wg1):
        """Event times and owning sample interval of each channel over the given intervals."""
        _check_samples(t0, t1, f0, f1, wf0, wf1, "flywheel")
        _check_samples(t0, t1, g0, g1, wg0, wg1, "generator")
        out = {}
        for c, (shaft, pitch, offset, errors) in self.spec.items():
            args = (t0, t1, f0, f1, wf0, wf1) if shaft == "f" else (t0, t1, g0, g1, wg0, wg1)
            times, owner = _hermite_crossings(*args, pitch, offset, errors)
            if not self.config.ideal:
                if self.config.jitter_s > 0:
                    times = times + self.rng[c].normal(0.0, self.config.jitter_s, size=times.size)
                times = np.floor(times * self.config.timer_hz) / self.config.timer_hz
            out[c] = (times, owner)
        return out

    def get_state(self):
        return {c: r.bit_generator.state for c, r in self.rng.items()}

    def set_state(self, s):
        for c, r in self.rng.items():
            r.bit_generator.state = s[c]


class Encoder:
    """Streaming encoder: plant samples one communication step apart in, events out.

    Lifecycle: construct with the initial sample, then call ``update`` once per step with
    strictly increasing t. ``get_state`` / ``set_state`` save and restore everything
    (last sample and noise generators) for FMU rollback.
    """

    def __init__(self, config: EncoderConfig, t0: float, phi_f0: float, w_f0: float,
                 phi_g0: float, w_g0: float):
        self.config = config
        config.check_timer(max(w_f0, w_g0), t0)
        self._channels = _Channels(config)
        self._last = np.array([t0, phi_f0, w_f0, phi_g0, w_g0], dtype=float)

    def update(self, t: float, phi_f: float, w_f: float, phi_g: float, w_g: float) -> Events:
        """Events whose angles are crossed in (t_prev, t]; raises if a channel overflows its slots."""
        new = np.array([t, phi_f, w_f, phi_g, w_g], dtype=float)
        self.config.check_timer(max(w_f, w_g, self._last[2], self._last[4]), t)
        a = self._last[:, None]
        b = new[:, None]
        out = self._channels.encode(a[0], b[0], a[1], b[1], a[2], b[2], a[3], b[3], a[4], b[4])
        slots = self.config.slots
        if slots is not None:
            for c, (times, _) in out.items():
                if times.size > slots:
                    raise SimulationError(
                        f"{c}: {times.size} events in the step ({self._last[0]:.9g}, {t:.9g}] s but only "
                        f"{slots} slots; the step of {t - self._last[0]:.3g} s is too long for "
                        f"the speed (use a shorter step or slots >= {times.size})"
                    )
        self._last = new
        return Events(*(out[c][0] for c in CHANNELS))

    def get_state(self) -> dict:
        return {"last": self._last.copy(), "rng": self._channels.get_state()}

    def set_state(self, state: dict) -> None:
        self._last = np.array(state["last"], dtype=float)
        self._channels.set_state(state["rng"])


def encode_trajectory(config: EncoderConfig, t_s, phi_f_rad, w_f_rad_s, phi_g_rad, w_g_rad_s) -> Events:
    """Events of a whole sampled trajectory in (t[0], t[-1]] (no slot limit).

    Gives the same events as an ``Encoder`` fed the same samples one by one.
    """
    arrays = [np.asarray(x, dtype=float) for x in (t_s, phi_f_rad, w_f_rad_s, phi_g_rad, w_g_rad_s)]
    n = arrays[0].size
    if n < 2 or any(x.shape != (n,) for x in arrays):
        raise ModelError(f"t_s, phi_f_rad, ...: need five 1-D arrays of the same length >= 2, "
                         f"got shapes {[x.shape for x in arrays]}")
    config.check_timer(float(max(np.max(arrays[2]), np.max(arrays[4]))))
    t, f, wf, g, wg = arrays
    out = _Channels(config).encode(t[:-1], t[1:], f[:-1], f[1:], wf[:-1], wf[1:],
                                   g[:-1], g[1:], wg[:-1], wg[1:])
    return Events(*(out[c][0] for c in CHANNELS))
