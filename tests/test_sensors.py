"""Measurement chain on analytic shaft trajectories."""

import numpy as np
import pytest
from scipy.optimize import brentq

from models.errors import ModelError, SimulationError
from models.sensors import (
    Encoder,
    EncoderConfig,
    Events,
    encode_trajectory,
    random_mark_errors,
)

OMEGA = 750 * 2 * np.pi / 60  # [rad/s]
TWIST = 0.09  # [rad], more than one generator pulse (3 deg = 0.052 rad)


def stream(config, t, phi_f, w_f, phi_g, w_g):
    enc = Encoder(config, t[0], phi_f[0], w_f[0], phi_g[0], w_g[0])
    return Events.concatenate(
        enc.update(*s) for s in zip(t[1:], phi_f[1:], w_f[1:], phi_g[1:], w_g[1:])
    )


def constant_speed(t, phi0=0.3):
    phi_f = phi0 + OMEGA * t
    w = np.full_like(t, OMEGA)
    return phi_f, w, phi_f - TWIST, w


def rippled(t, a=2e-3, nu=3.5 * OMEGA, alpha=0.4):
    phi_f = 0.3 + OMEGA * t + a * np.sin(nu * t + alpha)
    w_f = OMEGA + a * nu * np.cos(nu * t + alpha)
    return phi_f, w_f, phi_f - TWIST, w_f


def test_constant_speed_tick_times_are_exact():
    t = np.arange(0, 0.5 + 1e-12, 2e-3)
    ev = stream(EncoderConfig(ideal=True), t, *constant_speed(t))
    cfg = EncoderConfig()
    j = np.arange(1, 1000)
    expected_f = (j * cfg.dphi_f - 0.3) / OMEGA
    expected_f = expected_f[(expected_f > 0) & (expected_f <= 0.5)]
    np.testing.assert_allclose(ev.flywheel_s, expected_f, rtol=0, atol=1e-13)
    i = np.arange(-5, 5000)
    expected_g = (i * cfg.dphi_g - 0.3 + TWIST) / OMEGA
    np.testing.assert_allclose(
        ev.generator_s, expected_g[(expected_g > 0) & (expected_g <= 0.5)], rtol=0, atol=1e-13
    )
    m = np.arange(1, 10)
    cam = (4 * np.pi * m - cfg.dphi_f / 2 - 0.3) / OMEGA
    np.testing.assert_allclose(ev.cam_s, cam[cam <= 0.5], rtol=0, atol=1e-13)
    index = (2 * np.pi * m - cfg.dphi_g / 2 - 0.3 + TWIST) / OMEGA
    np.testing.assert_allclose(ev.generator_index_s, index[index <= 0.5], rtol=0, atol=1e-13)
    # the first tick after a cam event is cylinder 1's TDC (phi_f = 4 pi m)
    first = ev.flywheel_s[np.searchsorted(ev.flywheel_s, ev.cam_s[0])]
    assert abs(OMEGA * first + 0.3 - 4 * np.pi) < 1e-10


def test_quantised_times_are_floored_to_the_timer():
    t = np.arange(0, 0.3 + 1e-12, 2e-3)
    traj = constant_speed(t)
    exact = stream(EncoderConfig(ideal=True), t, *traj)
    quant = stream(EncoderConfig(timer_hz=167e3, timer_error_ppm=0.0), t, *traj)
    for c in ("flywheel_s", "generator_s", "cam_s", "generator_index_s"):
        e, q = getattr(exact, c), getattr(quant, c)
        assert e.size == q.size > 0
        d = e - q
        assert np.all(d >= -1e-12) and np.all(d < 1 / 167e3)
        counts = q * 167e3
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    # a timer running 30 ppm fast counts floor(t f (1 + 30e-6)), read back at the nominal f
    fast = stream(EncoderConfig(timer_hz=167e3, timer_error_ppm=30.0), t, *traj)
    np.testing.assert_allclose(
        fast.flywheel_s * 167e3, np.floor(exact.flywheel_s * 167e3 * (1 + 30e-6)), rtol=0, atol=1e-6
    )
    # the counter's phase at t = 0 shifts where the counts roll over
    late = stream(EncoderConfig(timer_hz=167e3, timer_error_ppm=30.0, timer_phase=0.7), t, *traj)
    np.testing.assert_allclose(
        late.flywheel_s * 167e3,
        np.floor(exact.flywheel_s * 167e3 * (1 + 30e-6) + 0.7),
        rtol=0,
        atol=1e-6,
    )
    assert np.any(late.flywheel_s != fast.flywheel_s)


def test_sinusoidal_ripple_recovered_in_amplitude_and_phase():
    a, nu, alpha = 2e-3, 3.5 * OMEGA, 0.4
    t = np.arange(0, 1.0 + 1e-12, 2e-3)
    ev = stream(EncoderConfig(ideal=True), t, *rippled(t, a, nu, alpha))
    tj = ev.flywheel_s
    phi = 0.3 + OMEGA * tj + a * np.sin(nu * tj + alpha)
    # each tick lies on a mark: the exact crossing, to well below a timer count
    j = np.round(phi / EncoderConfig().dphi_f)
    exact = np.array(
        [
            brentq(
                lambda s, jj=jj: (
                    0.3 + OMEGA * s + a * np.sin(nu * s + alpha) - jj * EncoderConfig().dphi_f
                ),
                x - 1e-3,
                x + 1e-3,
                xtol=1e-15,
            )
            for jj, x in zip(j, tj)
        ]
    )
    assert np.max(np.abs(tj - exact)) < 2e-9  # 0.3 % of one 167 kHz count
    # least-squares fit of angle = c0 + Omega t + c1 sin(nu t) + c2 cos(nu t) at the tick times
    angle = j * EncoderConfig().dphi_f
    basis = np.column_stack([np.ones_like(tj), tj, np.sin(nu * tj), np.cos(nu * tj)])
    c = np.linalg.lstsq(basis, angle, rcond=None)[0]
    amp, phase = np.hypot(c[2], c[3]), np.arctan2(c[3], c[2])
    assert abs(amp - a) < 1e-4 * a
    assert abs(phase - alpha) < 1e-4
    assert abs(c[1] - OMEGA) < 1e-9 * OMEGA


def test_mark_errors_shift_tick_angles_every_revolution():
    cfg = EncoderConfig(ideal=True, flywheel_mark_error_rad=random_mark_errors(40, 1e-3, seed=3))
    t = np.arange(0, 0.4 + 1e-12, 2e-3)
    ev = stream(cfg, t, *constant_speed(t))
    phi = 0.3 + OMEGA * ev.flywheel_s
    j = np.round(phi / cfg.dphi_f).astype(int)
    np.testing.assert_allclose(
        phi - j * cfg.dphi_f, cfg.flywheel_mark_error_rad[j % 40], atol=1e-11
    )
    assert np.std(cfg.flywheel_mark_error_rad) == pytest.approx(1e-3)
    with pytest.raises(ModelError, match="flywheel_mark_error_rad"):
        EncoderConfig(flywheel_mark_error_rad=np.zeros(39))


def test_jitter_spreads_times_and_stream_equals_batch():
    cfg = EncoderConfig(jitter_s=20e-6, seed=5, timer_error_ppm=0.0)
    t = np.arange(0, 2.0 + 1e-12, 2e-3)
    traj = rippled(t)
    streamed = stream(cfg, t, *traj)
    batch = encode_trajectory(cfg, t, *traj)
    for c in ("flywheel_s", "generator_s", "cam_s", "generator_index_s"):
        np.testing.assert_array_equal(getattr(streamed, c), getattr(batch, c))
    exact = encode_trajectory(EncoderConfig(ideal=True), t, *traj)
    d = streamed.flywheel_s - exact.flywheel_s
    expected_std = np.sqrt((20e-6) ** 2 + 1 / (12 * 167e3**2))
    assert np.std(d) == pytest.approx(expected_std, rel=0.05)
    assert np.mean(d) == pytest.approx(-0.5 / 167e3, abs=3 * expected_std / np.sqrt(d.size))


def test_no_event_lost_with_irregular_steps_and_events_on_sample_instants():
    rng = np.random.default_rng(0)
    cfg = EncoderConfig(ideal=True, slots=None)
    # steps from 0.01 ms to 4 ms, and sample instants placed exactly on tick angles
    t = np.cumsum(np.concatenate([[0.0], rng.uniform(1e-5, 4e-3, size=600)]))
    on_tick = (np.arange(10, 40) * cfg.dphi_f - 0.3) / OMEGA
    t = np.unique(np.concatenate([t, on_tick]))
    ev = stream(cfg, t, *constant_speed(t))
    phi_end = 0.3 + OMEGA * t[-1]
    expected = int(np.floor(phi_end / cfg.dphi_f)) - int(np.floor(0.3 / cfg.dphi_f))
    assert ev.flywheel_s.size == expected
    assert np.all(np.diff(ev.flywheel_s) > 0.5 * cfg.dphi_f / OMEGA)
    g_expected = int(np.floor((phi_end - TWIST) / cfg.dphi_g)) - int(
        np.floor((0.3 - TWIST) / cfg.dphi_g)
    )
    assert ev.generator_s.size == g_expected


def test_step_too_long_for_the_slots_is_an_error():
    cfg = EncoderConfig(slots=8)
    assert cfg.max_events_per_step(20e-3, OMEGA)["flywheel_s"] == 10
    enc = Encoder(cfg, 0.0, 0.0, OMEGA, -TWIST, OMEGA)
    with pytest.raises(SimulationError, match="flywheel_s: 10 events.*8 slots"):
        enc.update(20e-3, OMEGA * 20e-3, OMEGA, OMEGA * 20e-3 - TWIST, OMEGA)


def test_timer_too_slow_is_an_error():
    with pytest.raises(ModelError, match="timer_hz"):
        Encoder(EncoderConfig(timer_hz=10e3), 0.0, 0.0, OMEGA, 0.0, OMEGA)
    Encoder(EncoderConfig(timer_hz=10e3, ideal=True), 0.0, 0.0, OMEGA, 0.0, OMEGA)
    enc = Encoder(EncoderConfig(timer_hz=30e3), 0.0, 0.0, OMEGA, 0.0, OMEGA)
    with pytest.raises(ModelError, match="timer_hz.*t = 0.002"):
        enc.update(2e-3, 3 * OMEGA * 2e-3, 3 * OMEGA, 3 * OMEGA * 2e-3, 3 * OMEGA)


def test_samples_that_do_not_describe_a_forward_turning_shaft_are_errors():
    enc = Encoder(EncoderConfig(), 0.0, 0.0, OMEGA, 0.0, OMEGA)
    with pytest.raises(SimulationError, match="too coarse"):
        # speed at the end of the step ten times the mean speed of the step
        enc.update(2e-3, OMEGA * 2e-3, 10 * OMEGA, OMEGA * 2e-3, OMEGA)
    with pytest.raises(SimulationError, match="turning forward"):
        enc.update(2e-3, -1e-3, OMEGA, OMEGA * 2e-3, OMEGA)


def test_a_shaft_at_zero_or_negative_speed_gives_no_events():
    """Standstill, reverse rotation and a plant that reports zero speed and angle until
    its first step: no events and no error; from the first sample with positive speeds on
    the encoder reports exactly what one started there reports."""
    t = np.arange(0, 0.2 + 1e-12, 2e-3)
    traj = constant_speed(t)
    zero = (0.0, 0.0, 0.0, 0.0)
    for first in (zero, (1.0, -OMEGA, 0.5, -OMEGA), (2.0, 0.0, 1.9, 0.0)):
        enc = Encoder(EncoderConfig(), t[0], *first)
        assert all(x.size == 0 for x in vars(enc.update(t[1], *(x[1] for x in traj))).values())
        late = Events.concatenate(enc.update(t[i], *(x[i] for x in traj)) for i in range(2, t.size))
        ref = stream(EncoderConfig(), t[1:], *(x[1:] for x in traj))
        for c in ("flywheel_s", "generator_s", "cam_s", "generator_index_s"):
            np.testing.assert_array_equal(getattr(late, c), getattr(ref, c))
        assert late.flywheel_s.size > 20
    enc = Encoder(EncoderConfig(), 0.0, *zero)
    for k in range(1, 5):  # standing still: every step empty
        ev = enc.update(k * 2e-3, *zero)
        assert ev.flywheel_s.size == ev.generator_s.size == 0
    with pytest.raises(SimulationError, match="turning forward"):
        enc.update(8e-3, *zero)  # time must still increase
    stopping = [x.copy() for x in traj]
    stopping[1][50:] = 0.0  # the flywheel stands from sample 50 (generator turns on)
    batch = encode_trajectory(EncoderConfig(), t, *stopping)
    assert batch.flywheel_s.max() < t[49] and batch.generator_s.max() > t[-2]
    ref = stream(EncoderConfig(), t, *stopping)
    np.testing.assert_array_equal(batch.flywheel_s, ref.flywheel_s)
    np.testing.assert_array_equal(batch.generator_s, ref.generator_s)


def test_bad_configuration_names_the_field():
    with pytest.raises(ModelError, match="every"):
        EncoderConfig(holes=120, every=7)
    with pytest.raises(ModelError, match="downsample"):
        EncoderConfig(downsample=7)
    with pytest.raises(ModelError, match="jitter_s"):
        EncoderConfig(ideal=True, jitter_s=1e-6)
    with pytest.raises(ModelError, match="slots"):
        EncoderConfig(slots=0)
    with pytest.raises(ModelError, match="timer_error_ppm"):
        EncoderConfig(timer_error_ppm=np.nan)
    with pytest.raises(ModelError, match=r"timer_phase: must lie in \[0, 1\) counts, got 1.0"):
        EncoderConfig(timer_phase=1.0)


def test_state_round_trip_reproduces_the_events():
    cfg = EncoderConfig(jitter_s=5e-6, seed=1)
    t = np.arange(0, 0.2 + 1e-12, 2e-3)
    traj = rippled(t)
    enc = Encoder(cfg, t[0], *(x[0] for x in traj))
    for k in range(1, 50):
        enc.update(t[k], *(x[k] for x in traj))
    saved = enc.get_state()
    first = [enc.update(t[k], *(x[k] for x in traj)) for k in range(50, 100)]
    enc.set_state(saved)
    again = [enc.update(t[k], *(x[k] for x in traj)) for k in range(50, 100)]
    a, b = Events.concatenate(first), Events.concatenate(again)
    np.testing.assert_array_equal(a.flywheel_s, b.flywheel_s)
    np.testing.assert_array_equal(a.generator_s, b.generator_s)


def test_stream_with_mark_errors_equals_batch_and_update_times_equals_update():
    """The streaming path (floats, Newton stopped at its fixed point) gives the batch
    path's crossing times bit for bit (ideal sensors: no timer count hides a last-bit
    difference); update_times gives update's times as lists."""
    cfg = EncoderConfig(
        flywheel_mark_error_rad=random_mark_errors(40, 2e-3, 1),
        generator_mark_error_rad=random_mark_errors(120, 5e-4, 2),
        ideal=True,
    )
    t = np.arange(0, 1.0 + 1e-12, 4e-3)
    traj = rippled(t, a=5e-3)
    batch = encode_trajectory(cfg, t, *traj)
    streamed = stream(cfg, t, *traj)
    enc = Encoder(cfg, t[0], *(x[0] for x in traj))
    lists = [enc.update_times(t[k], *(x[k] for x in traj)) for k in range(1, t.size)]
    for i, c in enumerate(("flywheel_s", "generator_s", "cam_s", "generator_index_s")):
        assert getattr(batch, c).size > 0
        np.testing.assert_array_equal(getattr(streamed, c), getattr(batch, c))
        assert [x for step in lists for x in step[i]] == getattr(batch, c).tolist()
