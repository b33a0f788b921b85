"""Stages 2 to 4 of the algorithm: low-pass (in engine orders), torque eq. (2), work eq. (4).

The torque is reconstructed order by order from the cycle-averaged speed orders of flywheel
and generator (models.cycle_average): eq. (2) applied to a Fourier series gives, for the
harmonic k (order k / 2, frequency W_k = k Omega / 2),

    M_hat(k) = j W_k J_1 V_f,k + (C + K / (j W_k)) (V_f,k - V_g,k),   M_hat(0) = K theta_bar + J_1 dOmega/dt,

which avoids differentiating quantised speeds twice. Stage 2 is the truncation of the series
at the cut-off order; eq. (4) is then integrated exactly between the firing TDCs (as in the
proof of eq. (21)), and E_n is reported per cylinder number.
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
        of the flywheel ticks (holes / every / 2 per revolution, order 20 by default).
    cycles : whole cycles averaged (the last ones of the window), >= 1; None = every whole
        cycle the window holds.
    report_order : highest order of WorkEstimate.torque_orders (>= cutoff_order, default
        the cut-off); orders above the cut-off are reported unfiltered but not integrated.
    encoder : the sensor configuration the events come from.
    """

    cutoff_order: float = 3.0
    cycles: int | None = None
    report_order: float | None = None
    encoder: EncoderConfig = field(default_factory=EncoderConfig)

    def __post_init__(self):
        nyquist = self.encoder.flywheel_ticks_per_rev / 2.0
        if not (np.isfinite(self.cutoff_order) and 0.5 <= self.cutoff_order < nyquist):
            raise ModelError(
                f"cutoff_order: {self.cutoff_order!r} must lie in [0.5, {nyquist:g}), below the Nyquist "
                f"order of {self.encoder.flywheel_ticks_per_rev} flywheel ticks per revolution"
            )
        if self.cycles is not None and (
            not isinstance(self.cycles, (int, np.integer)) or isinstance(self.cycles, bool) or self.cycles < 1
        ):
            raise ModelError(f"cycles: must be a whole number of cycles >= 1 (or None = all), got {self.cycles!r}")
        if self.report_order is not None and not (self.cutoff_order <= self.report_order < nyquist):
            raise ModelError(f"report_order: {self.report_order!r} must lie in [cutoff_order = "
                             f"{self.cutoff_order}, {nyquist:g})")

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
    speeds : the cycle-averaged speed orders the torque came from.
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


def torque_orders_eq2(speeds: CycleSpeeds, inertia_kg_m2: float, stiffness_Nm_rad: float,
                      damping_Nms_rad: float) -> np.ndarray:
    """Eq. (2) order by order: M_hat(k) [N m], k = 0..K, from the speed orders."""
    vf, vg = speeds.flywheel_orders, speeds.generator_orders
    k = np.arange(vf.size)
    m = np.empty(vf.size, dtype=complex)
    w = k[1:] * speeds.mean_speed_rad_s / 2.0
    m[1:] = (1j * w * inertia_kg_m2 * vf[1:]
             + (damping_Nms_rad + stiffness_Nm_rad / (1j * w)) * (vf[1:] - vg[1:]))
    m[0] = stiffness_Nm_rad * speeds.mean_twist_rad + inertia_kg_m2 * speeds.mean_acceleration_rad_s2
    return m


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
    """
    config = EstimatorConfig() if config is None else config
    speeds = cycle_speeds(events, config.encoder, config.cycles, config.report_harmonic)
    m_hat = torque_orders_eq2(speeds, engine.flywheel_inertia_kg_m2, engine.coupling_stiffness_Nm_rad,
                              engine.coupling_damping_Nms_rad)
    start, stop = tdc_intervals(engine)
    return WorkEstimate(
        E_J=interval_work(m_hat[: config.cutoff_harmonic + 1], start, stop),
        torque_orders=m_hat,
        orders=np.arange(m_hat.size) / 2.0,
        cutoff_harmonic=config.cutoff_harmonic,
        cycles=speeds.cycles,
        speeds=speeds,
    )
