"""The monolithic closed loop: plant, sensors, estimator and balancer in one process.

This is the reference that the co-simulation must reproduce, so it is written as the
communication step of docs/architecture.md, repeated:

    plant.advance(h, u) -> encoder.update(t + h, plant outputs) -> balancer.update(t + h, events) -> u

with h the communication step [s]. Time is kept as an integer step count (t = t0 + i h).
The default case is section 5.1 of the paper: engine "w7l32" at 50 % load, injector
errors drawn with a fixed seed, four iterations of the balancing algorithm, timer-tick
sensors.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from models.balancer import Balancer, BalancerConfig
from models.balancing import unbalance_std
from models.errors import ModelError, SimulationError
from models.measurement_window import window_end_s

#: Default communication step [s] (architecture contract; chosen from benchmarks/bench_master.py:
#: E per iteration within 0.06 % of E_bar of the 2 ms run, twice the speed).
DEFAULT_STEP_S = 4e-3
#: Injector errors of the default case: zero-mean gains with this standard deviation, seed.
DEFAULT_GAIN_STD = 0.05
DEFAULT_SEED = 7
#: Discarded windows (bad data, not steady) the default time budget allows per measurement.
MAX_RETRIES_PER_MEASUREMENT = 3


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """Per iteration k = 0..n (k = 0 the initial measurement, before any update).

    E_J : (n+1, N) the estimate the balancer equalised [J]: the shaft-corrected cylinder work
        (estimate "corrected", models.shaft_correction) or the flywheel work of eq. (4).
    E_flywheel_J : (n+1, N) the flywheel work of eq. (4) as estimated [J].
    E_true_J : (n+1, N) true indicated work per cylinder, averaged over the same window [J].
    u_s : (n+1, N) injections in force during measurement k [s].
    std_J, std_true_J : (n+1,) standard deviation of E_n - E_bar (estimate, truth) [J].
    total_J, total_true_J : (n+1,) total work per cycle, 1^T E [J].
    orders : (N-1,) engine orders below ignition (0.5 .. N/2 - 0.5).
    order_amplitude_Nm : (n+1, N-1) their amplitudes 2 |M_hat(k)| in the reconstructed torque [N m].
    torque_orders : (n+1, K+1) complex M_hat(k) of the reconstructed torque, eq. (18) [N m].
    bound : (n+1, N) bool, cylinders held at an injection limit by update k.
    step_scale : (n+1,) step scale applied by the limits (1 when they did not bind).
    window_s : (n+1, 2) start and end of each measurement window [s].
    law, mu, estimate : the controller used. sim_time_s: simulated time [s].
    E_ref_J, order_amplitude_ref_Nm : the same from ideal sensors over the same windows
        (None without the reference run).
    discarded : (k, start [s], end [s], reason) of each measurement window the balancer
        discarded (bad data, not steady; with a quality configuration) and measured again.
    saturated : (n+1, N) bool, cylinders held as saturated by update k (no response to their
        injection, or held at a limit; with a quality configuration), or None.
    """

    E_J: np.ndarray
    E_true_J: np.ndarray
    u_s: np.ndarray
    std_J: np.ndarray
    std_true_J: np.ndarray
    total_J: np.ndarray
    total_true_J: np.ndarray
    orders: np.ndarray
    order_amplitude_Nm: np.ndarray
    torque_orders: np.ndarray
    bound: np.ndarray
    step_scale: np.ndarray
    window_s: np.ndarray
    law: str
    mu: float
    sim_time_s: float
    estimate: str = "flywheel"
    E_flywheel_J: np.ndarray | None = None
    E_ref_J: np.ndarray | None = None
    order_amplitude_ref_Nm: np.ndarray | None = None
    discarded: tuple = ()
    saturated: np.ndarray | None = None

    @property
    def std_ref_J(self) -> np.ndarray | None:
        """std(E_n - E_bar) of the ideal-sensor estimate over the same windows [J]."""
        return None if self.E_ref_J is None else np.array([unbalance_std(e) for e in self.E_ref_J])

    def convergence_note(self) -> str:
        """How the unbalance fell per iteration, against |1 - mu| of the full-A law."""
        k = len(self.std_J) - 1
        if k < 1:
            return "no iteration"
        per_iter = float(self.reduction[-1] ** (1.0 / k))
        note = f"unbalance x{per_iter:.2f} per iteration"
        if self.law == "full":
            note += f" (linear prediction |1 - mu| = {abs(1 - self.mu):.2f})"
        note += f", {1 - self.reduction[-1]:.0%} reduction after {k} iterations"
        if abs(1.0 - self.mu) > 0.7:
            note += (
                f"; mu = {self.mu:g} is near the stability limit 0 or 2: slow"
                + (" and oscillating" if self.mu > 1 else "")
                + " convergence"
            )
        return note

    @property
    def reduction(self) -> np.ndarray:
        """std(E_n - E_bar)(k) / std(k = 0): the normalised unbalance (Fig. 5)."""
        return self.std_J / self.std_J[0]

    @property
    def limits_bound(self) -> bool:
        """True if the injection limits held back any update."""
        return bool(np.any(self.bound) or np.any(self.step_scale < 1.0))


def injector_errors(n_cyl: int, seed: int, gain_std: float) -> np.ndarray:
    """Per-cylinder injector gains 1 + e_n, e_n normal with std ``gain_std``, fixed seed.

    The errors are made zero-mean, so that the engine's total fuel (and E_tot) at the
    nominal injections is that of ideal injectors and the unbalance is all in P_ub.
    """
    if not (0.0 <= gain_std < 0.5):
        raise ModelError(f"gain_std: must lie in [0, 0.5), got {gain_std}")
    e = np.random.default_rng(seed).standard_normal(n_cyl)
    e -= e.mean()
    e *= gain_std / max(np.std(e), 1e-300)
    return 1.0 + e


def run_closed_loop(
    plant,
    encoder_config,
    balancer_config: BalancerConfig,
    h_s: float = DEFAULT_STEP_S,
    u0_s=None,
    reference: bool = True,
    max_time_s: float | None = None,
    quality=None,
    sensor_faults=(),
    balancer_engine=None,
) -> ClosedLoopResult:
    """Run the communication step until the balancer is done; return the per-iteration record.

    Parameters
    ----------
    plant : models.plant.Plant (stepping interface of docs/architecture.md); it is advanced
        in place from its current state.
    encoder_config : models.sensors.EncoderConfig; the encoder starts at the plant's state.
    balancer_config : BalancerConfig (law, mu, iterations, settle and average cycles,
        limits, estimator configuration).
    h_s : communication step h [s].
    u0_s : (N,) initial injections [s]; default plant.u_nominal_s.
    reference : also run ideal sensors beside the real ones and estimate E and the orders
        from them over the same windows (the measurement error of each iteration).
    max_time_s : SimulationError if the balancer is not done by then (default: twice the
        time its cycle counts need, plus one settle-and-measure time per discarded window,
        for at most MAX_RETRIES_PER_MEASUREMENT discards per measurement on average).
    quality : models.data_quality.QualityConfig or None: the balancer discards windows of
        bad data or non-steady operation and measures again (models.balancer).
    sensor_faults : models.faults.SensorFault sequence applied to the encoder's events.
    balancer_engine : the balancer's model of the engine (EngineData) for eq. (2) and the
        shaft correction; default the plant's own (an exact model).
    """
    from models.sensors import Encoder

    if not (0.0 < h_s < 0.05):
        raise ModelError(f"h_s: communication step must lie in (0, 0.05) s, got {h_s}")
    model = plant.engine if balancer_engine is None else balancer_engine
    cfg = _with_estimator(balancer_config, encoder_config, model)
    u0 = np.asarray(plant.u_nominal_s if u0_s is None else u0_s, dtype=float)
    balancer = Balancer(model, cfg, u0, quality=quality)
    encoder = Encoder(
        encoder_config,
        plant.t,
        plant.flywheel_angle,
        plant.flywheel_speed,
        plant.generator_angle,
        plant.generator_speed,
    )
    if sensor_faults:
        from models.faults import FaultyEncoder

        encoder = FaultyEncoder(encoder, sensor_faults)
    n_rec = cfg.n_iterations + 1
    n = balancer.n_cyl
    cycle_s = 4.0 * np.pi / float(plant.flywheel_speed)
    if max_time_s is None:
        max_time_s = 2.0 * n_rec * (cfg.settle_cycles + cfg.average_cycles + 2) * cycle_s
    n_steps_max = int(np.ceil(max_time_s / h_s))
    n_steps_retry = int(np.ceil((cfg.settle_cycles + cfg.average_cycles + 2) * cycle_s / h_s))
    t0 = float(plant.t)
    true_sum = np.zeros((n_rec, n))
    true_cnt = np.zeros(n_rec)
    ref = _Reference(plant, encoder_config, cfg, n_rec) if reference else None
    u = balancer.u.copy()
    i = n_discarded = 0
    while balancer.state != "done":
        if i >= n_steps_max:
            last = (
                f"; {n_discarded} windows discarded, the last: {balancer.discarded[-1][3]}"
                if n_discarded
                else ""
            )
            raise SimulationError(
                f"t = {t0 + i * h_s:.3f} s: balancer not done after {i * h_s:.3f} s "
                f"(state {balancer.state!r}, iteration {balancer.iteration}{last})"
            )
        plant.advance(h_s, u)
        i += 1
        t = t0 + i * h_s
        events = encoder.update(
            t,
            plant.flywheel_angle,
            plant.flywheel_speed,
            plant.generator_angle,
            plant.generator_speed,
        )
        k = balancer.iteration
        measuring = balancer.state == "measuring"
        u = balancer.update(t, events)
        if measuring:
            true_sum[k] += plant.indicated_work_J
            true_cnt[k] += 1
        if len(balancer.discarded) > n_discarded:  # measurement k starts again
            n_discarded = len(balancer.discarded)
            if n_discarded <= MAX_RETRIES_PER_MEASUREMENT * n_rec:
                n_steps_max += n_steps_retry
            true_sum[k], true_cnt[k] = 0.0, 0
            if ref is not None:
                ref.parts = []
        if ref is not None:
            ref.step(t, plant, events, measuring or balancer.state == "measuring", balancer, k)
    E = balancer.E_history_J.copy()
    E_true = true_sum / np.maximum(true_cnt, 1)[:, None]
    orders, amps = _order_table(balancer.torque_orders, n)
    return ClosedLoopResult(
        E_J=E,
        E_true_J=E_true,
        u_s=balancer.u_history_s.copy(),
        std_J=np.array([unbalance_std(e) for e in E]),
        std_true_J=np.array([unbalance_std(e) for e in E_true]),
        total_J=E.sum(axis=1),
        total_true_J=E_true.sum(axis=1),
        orders=orders,
        order_amplitude_Nm=amps,
        torque_orders=balancer.torque_orders.copy(),
        bound=balancer.bound_history.copy(),
        step_scale=balancer.step_scale.copy(),
        window_s=balancer.window_s.copy(),
        law=cfg.law,
        mu=cfg.mu,
        sim_time_s=i * h_s,
        estimate=cfg.estimate,
        E_flywheel_J=balancer.E_flywheel_history_J.copy(),
        E_ref_J=None if ref is None else ref.E_J,
        order_amplitude_ref_Nm=None if ref is None else ref.amplitudes(n),
        discarded=tuple(balancer.discarded),
        saturated=None if quality is None else balancer.saturated_history.copy(),
    )


class _Reference:
    """Ideal sensors beside the real ones: estimates over the balancer's windows.

    A window is the balancer's cam to cam: both encoders report the same cam crossings in
    the same steps, so the ideal window runs from the ideal cam event of the same crossing
    as the balancer's opening cam (its timer-quantised time lies after the ideal one) to
    close_margin of a cycle past the average_cycles-th ideal cam event after it.
    """

    def __init__(self, plant, encoder_config, balancer_config, n_rec):
        from models.sensors import Encoder

        ideal = dataclasses.replace(encoder_config, ideal=True, jitter_s=0.0, slots=None)
        self.encoder = Encoder(
            ideal,
            plant.t,
            plant.flywheel_angle,
            plant.flywheel_speed,
            plant.generator_angle,
            plant.generator_speed,
        )
        self.estimator = dataclasses.replace(balancer_config.estimator, encoder=ideal)
        self.average_cycles = balancer_config.average_cycles
        self.close_margin = balancer_config.close_margin
        self.parts = []  # (ideal events, the real cam events) of the window's steps
        self.E_J = np.full((n_rec, plant.engine.n_cyl), np.nan)
        self.orders = [None] * n_rec

    def step(self, t, plant, events, in_window, balancer, k):
        from models.estimator import estimate_work
        from models.sensors import Events

        ev = self.encoder.update(
            t,
            plant.flywheel_angle,
            plant.flywheel_speed,
            plant.generator_angle,
            plant.generator_speed,
        )
        if in_window:
            self.parts.append((ev, np.sort(np.asarray(events.cam_s, dtype=float))))
        if np.isfinite(balancer.E_history_J[k, 0]) and self.orders[k] is None:
            lo, hi = self._window(balancer.window_s[k][0])
            window = Events.concatenate(p[0] for p in self.parts).between(lo, hi)
            est = estimate_work(window, balancer.engine, self.estimator)
            self.E_J[k] = balancer.balanced_estimate(est.E_J)
            self.orders[k] = np.asarray(est.torque_orders)
            self.parts = []

    def _window(self, start_s):
        """(start, end) [s] of the ideal window whose opening cam is the real one at start_s."""
        ideal = np.concatenate(
            [np.empty(0)] + [np.asarray(p[0].cam_s, dtype=float) for p in self.parts]
        )
        real = np.concatenate([np.empty(0)] + [p[1] for p in self.parts])
        m = int(np.searchsorted(real, start_s))
        c = self.average_cycles
        if ideal.size != real.size or m + c >= ideal.size or real[m] != start_s:
            raise SimulationError(
                f"t = {start_s:.6f} s: the ideal-sensor reference holds {ideal.size} cam events "
                f"against the sensors' {real.size}; cannot match the balancer's window"
            )
        return ideal[m], window_end_s(ideal[m + c], ideal[m + c - 1], self.close_margin)

    def amplitudes(self, n_cyl):
        from models.orders import orders_below_ignition

        return np.array([orders_below_ignition(o, n_cyl)[1] for o in self.orders])


def measure_steady(
    plant,
    u_s,
    encoder_config,
    estimator_config,
    settle_cycles: int,
    average_cycles: int,
    h_s: float = DEFAULT_STEP_S,
):
    """One steady-state measurement at injections u_s: (E_J, torque_orders, E_true_J).

    Runs the loop with zero balancing iterations (settle, then measure once).
    """
    cfg = BalancerConfig(
        law="diagonal",
        estimate="flywheel",
        a_J_per_s=1.0,
        n_iterations=0,
        settle_cycles=settle_cycles,
        average_cycles=average_cycles,
        estimator=estimator_config,
    )
    r = run_closed_loop(plant, encoder_config, cfg, h_s=h_s, u0_s=u_s, reference=False)
    return r.E_J[0], r.torque_orders[0], r.E_true_J[0]


def _with_estimator(cfg: BalancerConfig, encoder_config, engine) -> BalancerConfig:
    """The balancer configuration with an estimator that reads these sensors (the cut-off
    derived from the engine when none is given: models.engine_settings)."""
    from models.engine_settings import estimator_for_engine

    if cfg.estimator is None:
        return dataclasses.replace(cfg, estimator=estimator_for_engine(engine, encoder_config))
    enc = cfg.estimator.encoder
    for f in ("holes", "every", "generator_pulses", "downsample"):
        if getattr(enc, f) != getattr(encoder_config, f):
            raise ModelError(
                f"estimator.encoder.{f}: {getattr(enc, f)} differs from the sensors' "
                f"{f} = {getattr(encoder_config, f)}; the estimator must read these sensors"
            )
    return cfg


def _order_table(torque_orders, n_cyl):
    from models.orders import orders_below_ignition

    rows = [orders_below_ignition(m, n_cyl) for m in torque_orders]
    return rows[0][0], np.array([r[1] for r in rows])


#: Nominal capture timer of the default case [Hz] (section 5.2). The timer's frequency
#: error is models.sensors.EncoderConfig.timer_error_ppm (30 ppm): a timer exactly
#: commensurate with the grid-locked cycle (167 kHz x 0.16 s = 26720 counts) freezes the
#: quantisation error, which then repeats every cycle as a bias of up to 1.6 kJ per
#: cylinder that no averaging removes (52 % reduction instead of 96 % after four
#: iterations, studies/balancer_defaults.py compares 0, 13.7, 23.1 and 30 ppm).
DEFAULT_TIMER_HZ = 167e3


def default_encoder(ideal: bool = False, **options):
    """Sensors of section 5.2: 40 flywheel ticks, 120 generator pulses per revolution,
    167 kHz timer ticks with the sensors' default frequency error (or ideal event times)."""
    from models.sensors import EncoderConfig

    options.setdefault("timer_hz", DEFAULT_TIMER_HZ)
    return EncoderConfig(ideal=ideal, **options)


def default_plant(
    engine="w7l32",
    load: float = 0.5,
    seed: int = DEFAULT_SEED,
    gain_std: float = DEFAULT_GAIN_STD,
    **plant_options,
):
    """The plant of section 5.1: ``engine`` at ``load`` with seeded injector gain errors."""
    from models.engine_data import load_engine
    from models.plant import Plant

    e = load_engine(engine) if isinstance(engine, str) else engine
    return Plant(e, load, injector_gain=injector_errors(e.n_cyl, seed, gain_std), **plant_options)
