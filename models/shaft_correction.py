"""Unbiased cylinder work on a flexible crankshaft: the crank-to-flywheel transfer removed.

On a flexible crankshaft each cylinder's torque reaches the flywheel through a different
part of the shaft, so the flywheel work estimate E_n of eqs. (2) and (4) is biased per
cylinder: with identical cylinders the estimate spreads by 2 to 24 % (engine-data.md,
lessons), and balancing it, eq. (14), drives that bias into the cylinders. Near an
operating point the estimate is affine in the true indicated works W (the pressure is
linear in the fuel, models.cylinder, and the shaft, eq. (1), nearly linear):

    E = E0 + M (W - T0),    M = (dE/du) (dW/du)^-1,                               (C1)

with E0 the estimate and T0 the true work of identical cylinders at the operating point,
dE/du the sensitivity of the estimate (A of eq. (15), from the shaft model:
models.sensitivity.model_sensitivity) and dW/du that of the true work (diagonal, k W_comb).
Inverted, (C1) gives the corrected estimate

    W_est = T0 + M^-1 (E - E0),                                                   (C2)

which is what the balancer equalises (projections (12)-(13), laws (14) and (17)); its
sensitivity to u is dW/du, so the gains come from dW/du. The frequency-domain law gets the
same treatment: its targets are the torque orders M0(k) that identical cylinders produce
on this shaft, not zero. E0, T0 and M0 come from one short run of the plant model with
identical ideal injectors and ideal sensors through the same estimator (the model's own
periodic start, models.plant); M from the linear shaft. Everything is computed once from
the engine data (about half a second); applying (C2) is one small matrix-vector product
per measurement window.

Limits: (C1) is a linearisation about identical cylinders (far from balance, tens of per
cent, it degrades), and the correction is as good as the shaft model (crankshaft stiffness,
flywheel inertia, coupling; docs/flexible-shaft.md quantifies it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from models.errors import ModelError

#: Estimates the balancer can equalise: the shaft-corrected cylinder work (C2) or the
#: paper's flywheel estimate of eq. (4) as it is.
ESTIMATES = ("corrected", "flywheel")
#: Cycles of the identical-cylinder reference run (the plant starts on its periodic solution).
REFERENCE_CYCLES = 2


@dataclass(frozen=True, eq=False)
class ShaftCorrection:
    """The affine map (C1) of one engine at one operating point, and its inverse (C2).

    E0_J : (N,) flywheel estimate of eq. (4) with identical cylinders [J].
    T0_J : (N,) true indicated work of those cylinders [J] (all equal).
    M : (N, N) dE/dW = A_est A_true^-1 [-]; M_inv its inverse.
    A_est_J_per_s : (N, N) dE/du of the flywheel estimate (eq. (15)) [J/s].
    A_true_J_per_s : (N, N) dW/du of the true work [J/s]: the gain matrix of the corrected loop.
    torque_orders0_Nm : (K + 1,) complex M_hat(k) of eq. (18) with identical cylinders [N m]:
        the targets of the frequency-domain law.
    load : operating point (fraction of rated power).
    """

    E0_J: np.ndarray
    T0_J: np.ndarray
    M: np.ndarray
    M_inv: np.ndarray
    A_est_J_per_s: np.ndarray
    A_true_J_per_s: np.ndarray
    torque_orders0_Nm: np.ndarray
    load: float

    def corrected_work(self, E_J) -> np.ndarray:
        """W_est = T0 + M^-1 (E - E0), eq. (C2): the cylinders' work from the flywheel estimate [J]."""
        return self.T0_J + self.M_inv @ (np.asarray(E_J, dtype=float) - self.E0_J)

    def order_targets(self, harmonics) -> np.ndarray:
        """M0(k) [N m] at harmonic numbers k: the orders equal cylinders produce on this shaft."""
        k = np.asarray(harmonics, dtype=int)
        if np.any(k >= self.torque_orders0_Nm.size):
            raise ModelError(
                f"orders: harmonic {int(k.max())} lies above the reference's "
                f"{self.torque_orders0_Nm.size - 1}"
            )
        return self.torque_orders0_Nm[k]


def reference_encoder(encoder):
    """The sensors' tick geometry with exact event times (no timer, jitter or mark errors)."""
    return dataclasses.replace(
        encoder,
        ideal=True,
        jitter_s=0.0,
        slots=None,
        flywheel_mark_error_rad=None,
        generator_mark_error_rad=None,
    )


def load_for_injection(engine, u_s) -> float:
    """The load (fraction of rated power) at which ideal injectors need the mean of u_s [s].

    The balancer knows its initial injections, not the load: this inverts
    models.plant.nominal_injection_and_gain (the cylinder model at that load).
    """
    from models.cylinder import cylinder_tables, injection_for_fuel_s

    u = float(np.mean(np.asarray(u_s, dtype=float)))

    def excess(load):
        tables = cylinder_tables(engine, load)  # the plant's grid: exact at its own load
        return float(injection_for_fuel_s(tables.fuel_ref_kg, engine)) - u

    # u is nearly linear in the load: secant steps from the usual operating point, 50 %
    lo, hi = 0.02, 1.1
    x1, f1 = 0.5, excess(0.5)
    x0, f0 = 0.6, excess(0.6) if abs(f1) > 1e-12 else f1
    for _ in range(8):
        if abs(f1) <= 1e-12 or f1 == f0:  # 1 ps of injection
            break
        x0, f0, x1 = x1, f1, x1 - f1 * (x1 - x0) / (f1 - f0)
        if not lo <= x1 <= hi:
            raise ModelError(
                f"u0: mean injection {u * 1e3:.4g} ms lies outside what loads {lo} to {hi} "
                "need; cannot place the shaft correction's operating point"
            )
        f1 = excess(x1)
    return float(x1)


def shaft_correction(engine, load: float, estimator_config=None, step_s: float = 4e-3):
    """The correction (C1)-(C2) of `engine` at `load` from its data (models only).

    Parameters
    ----------
    engine : EngineData: the balancer's model of the engine (it may differ from the plant's).
    load : fraction of rated power in (0, 1.1].
    estimator_config : models.estimator.EstimatorConfig of the balancer (cut-off, tick
        geometry); its sensors are taken ideal for the reference run.
    step_s : communication step of the reference run [s].
    """
    from models.estimator import EstimatorConfig, estimate_work
    from models.plant import Plant
    from models.plant_measurement import measure_plant
    from models.sensitivity import model_sensitivity

    cfg = EstimatorConfig() if estimator_config is None else estimator_config
    cfg = dataclasses.replace(cfg, encoder=reference_encoder(cfg.encoder), cycles=None)
    plant = Plant(engine, load)
    n = REFERENCE_CYCLES
    run = measure_plant(plant, plant.u_nominal_s, (n + 1.3) * engine.cycle_s, step_s, cfg.encoder)
    est = estimate_work(run.window(0, n), engine, cfg)
    sens = model_sensitivity(engine, load, cfg, tables=plant.tables)
    A_est, A_true = sens.A_J_per_s, sens.A_true_J_per_s
    M = A_est @ np.linalg.inv(A_true)
    cond = np.linalg.cond(M)
    if not np.isfinite(cond) or cond > 1e6:
        raise ModelError(
            f"cutoff_order: {cfg.cutoff_order} leaves the flywheel estimate of {engine.name} "
            f"blind to some cylinders (condition number of dE/dW {cond:.3g}); allowed: a cut-off "
            f"of at least {np.floor(engine.n_cyl / 2) / 2:g} orders below the first crankshaft mode"
        )
    return ShaftCorrection(
        E0_J=np.asarray(est.E_J, dtype=float),
        T0_J=np.asarray(run.indicated_work_J, dtype=float),
        M=M,
        M_inv=np.linalg.inv(M),
        A_est_J_per_s=A_est,
        A_true_J_per_s=A_true,
        torque_orders0_Nm=np.asarray(est.torque_orders, dtype=complex),
        load=float(load),
    )
