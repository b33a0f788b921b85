"""Run a plant at fixed injections and record what the sensors see and what is true.

Used to check the estimator against the plant (tests) and to choose its defaults (studies):
the encoder events of the run, and, at every communication step, the flywheel angle and the
true torque that eq. (2) reconstructs, i.e. the shaft torque from the gear into the flywheel.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from models.errors import ModelError
from models.orders import fourier_orders
from models.sensors import EncoderConfig, Events, encode_trajectory


@dataclass(frozen=True)
class PlantMeasurement:
    """Samples of one run (one row per communication step, t[0] the start).

    flywheel_angle_rad, flywheel_speed_rad_s, generator_angle_rad, generator_speed_rad_s :
        the plant outputs the encoder sees.
    flywheel_torque_Nm : the true torque into the flywheel (what eq. (2) reconstructs).
    indicated_work_J : (n_cyl,) the plant's true indicated work at the end of the run.
    events : encoder events over (t[0], t[-1]].
    """

    t_s: np.ndarray
    flywheel_angle_rad: np.ndarray
    flywheel_speed_rad_s: np.ndarray
    generator_angle_rad: np.ndarray
    generator_speed_rad_s: np.ndarray
    flywheel_torque_Nm: np.ndarray
    indicated_work_J: np.ndarray
    events: Events

    def with_encoder(self, encoder: EncoderConfig) -> PlantMeasurement:
        """The same run seen through other sensors."""
        events = encode_trajectory(
            encoder,
            self.t_s,
            self.flywheel_angle_rad,
            self.flywheel_speed_rad_s,
            self.generator_angle_rad,
            self.generator_speed_rad_s,
        )
        return dataclasses.replace(self, events=events)

    def window(self, first_cycle: int, n_cycles: int, margin: float = 0.25) -> Events:
        """Events from the cam event of `first_cycle` (0 = the first in the run) over
        `n_cycles` whole cycles plus `margin` of a cycle."""
        cams = self.events.cam_s
        if first_cycle + n_cycles >= cams.size:
            raise ModelError(
                f"first_cycle, n_cycles: {first_cycle} + {n_cycles} whole cycles need "
                f"{first_cycle + n_cycles + 1} cam events; the run has {cams.size}"
            )
        period = (cams[-1] - cams[0]) / (cams.size - 1)
        return self.events.between(
            cams[first_cycle], cams[first_cycle + n_cycles] + margin * period
        )

    def true_torque_orders(
        self, t_start_s: float, n_cycles: int, max_harmonic: int, points_per_cycle: int = 2048
    ) -> np.ndarray:
        """M_hat(k) of the true flywheel torque over the cycles starting at the TDC tick at
        t_start_s (resampled on a uniform angle grid by a cubic spline in angle)."""
        phi0 = (
            4.0
            * np.pi
            * np.round(np.interp(t_start_s, self.t_s, self.flywheel_angle_rad) / (4.0 * np.pi))
        )
        phi = phi0 + 4.0 * np.pi * np.arange(n_cycles * points_per_cycle) / points_per_cycle
        m = CubicSpline(self.flywheel_angle_rad, self.flywheel_torque_Nm)(phi)
        return fourier_orders(m.reshape(n_cycles, points_per_cycle).mean(axis=0), max_harmonic)


def measure_plant(
    plant, u_s, duration_s: float, step_s: float = 2e-3, encoder: EncoderConfig | None = None
) -> PlantMeasurement:
    """Advance `plant` by `duration_s` in steps of `step_s` with injections `u_s` and encode it."""
    engine = plant.engine
    n = int(np.ceil(duration_s / step_s - 1e-9))
    rows = np.empty((n + 1, 6))
    k_fw = engine.flywheel_index - 1  # segment gear -> flywheel

    def sample(i):
        rows[i] = (
            plant.t,
            plant.flywheel_angle,
            plant.flywheel_speed,
            plant.generator_angle,
            plant.generator_speed,
            plant.shaft_torque_Nm[k_fw],
        )

    sample(0)
    for i in range(n):
        plant.advance(step_s, u_s)
        sample(i + 1)
    t, pf, wf, pg, wg, m = rows.T
    events = encode_trajectory(EncoderConfig() if encoder is None else encoder, t, pf, wf, pg, wg)
    return PlantMeasurement(
        t, pf, wf, pg, wg, m, np.array(plant.indicated_work_J, dtype=float), events
    )
