"""Stages 2 to 4 of the algorithm: low-pass (in engine orders), torque eq. (2), work eq. (4).

The torque is reconstructed in the crank-angle domain from the cycle-averaged flywheel
motion t(phi) and twist theta(phi) (models.cycle_average), both as Fourier series, so the
derivatives of eq. (2) are taken analytically rather than by differencing quantised times.
To first order in the speed ripple this is eq. (2) order by order,
M_hat(k) = j W_k J_1 V_f,k + (C + K / (j W_k)) (V_f,k - V_g,k), W_k = k Omega / 2; the
angle-domain evaluation also keeps the products of the large firing-order ripple with the
others (a few per cent of the low orders otherwise). Stage 2 is the truncation of the torque
series at the cut-off order (in the linear limit the same as low-passing the speeds); eq. (4)
is then integrated exactly between the firing TDCs (as in the proof of eq. (21)), and E_n is
reported per cylinder number.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models.cycle_average import CycleSpeeds, cycle_speeds
from models.errors import ModelError
from models.orders import interval_work, torque_from_orders
from models.sensors import EncoderConfig


@dataclass(frozen=True, eq=False)
class EstimatorConfig:
    """Parameters of the torque and work estimate.

    cutoff_order : highest engine order kept by the stage-2 low-pass (truncation of the
        Fourier series), in engine orders (multiples of 0.5); must be below the Nyquist order
        of the ticks (holes / every / 2 per revolution, order 20 by default, or the generator's
        pulses per revolution / 2 if coarser). The default 3.0 keeps every order below the
        ignition order of the seven- and the six-cylinder engine (the ignition order N/2 and
        its multiples add nothing to E_n, eq. (21)) and cuts the crankshaft modes; measured in
        studies/estimator_defaults.py.
    cycles : whole cycles averaged (the last ones of the window), >= 1; None = every whole
        cycle the window holds.
    report_order : highest order of WorkEstimate.torque_orders (>= cutoff_order, default
        the cut-off); orders above the cut-off are reported unfiltered but not integrated.
        The orders below ignition, 0.5 .. (N - 1)/2, are always reported (Fig. 3).
    models.engine_settings derives the cut-off from the engine (default_cutoff_order,
    estimator_for_engine) and checks a configuration against it (settings_problems).
    encoder : the sensor configuration the events come from.
    """

    cutoff_order: float = 3.0
    cycles: int | None = None
    report_order: float | None = None
    encoder: EncoderConfig = field(default_factory=EncoderConfig)

    def __post_init__(self):
        ticks = min(self.encoder.flywheel_ticks_per_rev, self.encoder.generator_ticks_per_rev)
        nyquist = ticks / 2.0
        if not (np.isfinite(self.cutoff_order) and 0.5 <= self.cutoff_order < nyquist):
            raise ModelError(
                f"cutoff_order: {self.cutoff_order!r} must lie in [0.5, {nyquist:g}), below the Nyquist "
                f"order of {ticks} ticks per revolution (the coarser of flywheel and generator)"
            )
        if self.cycles is not None and (
            not isinstance(self.cycles, (int, np.integer))
            or isinstance(self.cycles, bool)
            or self.cycles < 1
        ):
            raise ModelError(
                f"cycles: must be a whole number of cycles >= 1 (or None = all), got {self.cycles!r}"
            )
        if self.report_order is not None and not (self.cutoff_order <= self.report_order < nyquist):
            raise ModelError(
                f"report_order: {self.report_order!r} must lie in [cutoff_order = "
                f"{self.cutoff_order}, {nyquist:g})"
            )

    @property
    def cutoff_harmonic(self) -> int:
        """Highest harmonic index k (order k / 2) kept by the low-pass."""
        return int(np.floor(2.0 * self.cutoff_order + 1e-9))

    @property
    def report_harmonic(self) -> int:
        order = self.cutoff_order if self.report_order is None else self.report_order
        return int(np.floor(2.0 * order + 1e-9))


@dataclass(frozen=True, eq=False)
class WorkEstimate:
    """Result of one estimate.

    E_J : (n_cyl,) work of eq. (4) per cylinder number (index n - 1) [J].
    torque_orders : (K+1,) complex M_hat(k), k = 0..K, of eq. (18) [N m]; orders = k / 2.
    cutoff_harmonic : harmonics up to this index are integrated into E_J.
    speeds : the cycle-averaged flywheel motion and twist the torque came from.
    """

    E_J: np.ndarray
    torque_orders: np.ndarray
    orders: np.ndarray
    cutoff_harmonic: int
    cycles: int
    speeds: CycleSpeeds

    def torque_Nm(self, phi_rad) -> np.ndarray:
        """The low-pass filtered torque estimate M(phi) [N m] at flywheel angles phi (0 = TDC 1)."""
        return torque_from_orders(self.torque_orders[: self.cutoff_harmonic + 1], phi_rad)


def torque_orders_eq2(
    speeds: CycleSpeeds,
    inertia_kg_m2: float,
    stiffness_Nm_rad: float,
    damping_Nms_rad: float,
    max_harmonic: int,
) -> np.ndarray:
    """Eq. (2) in the flywheel angle domain: M_hat(k) [N m], k = 0..K, from the cycle motion.

    M(phi) = J_1 phi_f'' + C (w_f - w_g) + K (phi_f - phi_g) with, from t(phi) and theta(phi),
    w_f = 1 / t', phi_f'' = -t'' / t'^3 (+ the mean drift) and w_f - w_g = theta' w_f, evaluated
    on a fine angle grid and Fourier analysed (exact for the band-limited motion; the orders
    are not truncated here).
    """
    tau, theta = speeds.time_orders_s[:-1], speeds.twist_orders_rad[:-1]  # drop the Nyquist bin
    n_grid = 16 * tau.size
    half_k = 0.5 * np.arange(tau.size)

    def on_grid(orders):
        padded = np.zeros(n_grid // 2 + 1, dtype=complex)
        padded[: orders.size] = orders
        return np.fft.irfft(padded, n_grid) * n_grid

    dt_dphi = 1.0 / speeds.mean_speed_rad_s + on_grid(1j * half_k * tau)
    w_f = 1.0 / dt_dphi
    accel = -on_grid(-(half_k**2) * tau) * w_f**3 + speeds.mean_acceleration_rad_s2
    torque = (
        inertia_kg_m2 * accel
        + damping_Nms_rad * on_grid(1j * half_k * theta) * w_f
        + stiffness_Nm_rad * on_grid(theta)
    )
    return np.fft.rfft(torque)[: max_harmonic + 1] / n_grid


def tdc_intervals(engine) -> tuple[np.ndarray, np.ndarray]:
    """[TDC_n, TDC_next) of eq. (4) for each cylinder number (index n - 1), next in firing order [rad]."""
    tdc = np.asarray(engine.tdc_rad, dtype=float)
    order = [c - 1 for c in engine.firing_order]
    stop = np.empty_like(tdc)
    for pos, cyl in enumerate(order):
        nxt = tdc[order[(pos + 1) % len(order)]]
        stop[cyl] = nxt if nxt > tdc[cyl] else nxt + 4.0 * np.pi
    return tdc, stop


def estimate_work(events, engine, config: EstimatorConfig | None = None) -> WorkEstimate:
    """Work per cylinder, eq. (4), from a window of encoder events (stages 1 to 4).

    Parameters
    ----------
    events : models.sensors.Events (or any object with its four fields) covering whole
        cycles, from a cam event to past the flywheel tick that follows the last cam event.
    engine : EngineData; uses flywheel_inertia_kg_m2 (J_1), coupling_stiffness_Nm_rad (K),
        coupling_damping_Nms_rad (C), tdc_rad and firing_order.
    config : EstimatorConfig (default: EstimatorConfig()).

    The torque orders are reported up to the report order and at least up to the highest
    order below ignition, (N - 1)/2 (harmonic N - 1).
    """
    config = EstimatorConfig() if config is None else config
    speeds = cycle_speeds(events, config.encoder, config.cycles)
    m_hat = torque_orders_eq2(
        speeds,
        engine.flywheel_inertia_kg_m2,
        engine.coupling_stiffness_Nm_rad,
        engine.coupling_damping_Nms_rad,
        max(config.report_harmonic, engine.n_cyl - 1),
    )
    start, stop = tdc_intervals(engine)
    return WorkEstimate(
        E_J=interval_work(m_hat[: config.cutoff_harmonic + 1], start, stop),
        torque_orders=m_hat,
        orders=np.arange(m_hat.size) / 2.0,
        cutoff_harmonic=config.cutoff_harmonic,
        cycles=speeds.cycles,
        speeds=speeds,
    )
