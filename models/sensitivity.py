"""The sensitivity matrix A = dE/du of eq. (15), by perturbation experiments and its structure.

A[m, n] is the change of the work estimate E_m (cylinder m's interval, eq. (4)) per unit
change of cylinder n's injection duration u_n [J/s]. With the seven-cylinder firing
interval of 102.9 deg the work phases overlap, so that (section 5.1, firing order numbering)
E_n(k+1) = E_n(k) + A_nn du_n + A_n,n-1 du_n-1 with A_nn > A_n,n-1 > 0.

The injection duration acts on the injected fuel and so on the combustion part of the
cylinder pressure only; the motored (compression) part does not move, which is the
perturbation the engine-data notes ask for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from models.errors import ModelError


@dataclass(frozen=True, eq=False)
class Sensitivity:
    """A sensitivity identification.

    A_J_per_s : (N, N) dE/du of the work estimated at the flywheel [J/s].
    S_orders : (K + 1, N) complex dM_hat(k)/du_n of the reconstructed torque orders [N m/s].
    A_true_J_per_s : (N, N) d(true indicated work)/du [J/s], or None.
    u0_s : (N,) operating point [s]; du_s : (N,) perturbation sizes used [s].
    """

    A_J_per_s: np.ndarray
    S_orders: np.ndarray
    A_true_J_per_s: np.ndarray | None
    u0_s: np.ndarray
    du_s: np.ndarray


@dataclass(frozen=True)
class SensitivityStructure:
    """Structure of A in firing-order terms [J/s].

    diagonal : A_nn per cylinder number - 1.
    overlap : A_n,p(n), p(n) the cylinder firing just before n, per cylinder number - 1.
    rest_max_abs : largest |A_mn| outside the diagonal and the overlap term.
    rest_rms : RMS of those entries.
    dominance : min over rows of |A_nn| / sum_{m != n} |A_nm| (> 1: diagonally dominant).
    """

    diagonal: np.ndarray
    overlap: np.ndarray
    rest_max_abs: float
    rest_rms: float
    dominance: float

    def summary(self, scale: float = 1.0, unit: str = "J/s") -> str:
        d, o = self.diagonal * scale, self.overlap * scale
        return (
            f"diagonal A_nn {d.mean():.4g} (min {d.min():.4g}, max {d.max():.4g}) {unit}; "
            f"overlap A_n,n-1 {o.mean():.4g} (min {o.min():.4g}, max {o.max():.4g}); "
            f"rest max |.| {self.rest_max_abs * scale:.3g}, rms {self.rest_rms * scale:.3g}; "
            f"row dominance {self.dominance:.2f}"
        )


def previous_in_firing_order(firing_order) -> np.ndarray:
    """For each cylinder number - 1, the index (number - 1) of the cylinder firing before it."""
    fo = [int(c) - 1 for c in firing_order]
    n = len(fo)
    if sorted(fo) != list(range(n)):
        raise ModelError(
            f"firing_order: must be a permutation of 1..{n}, got {tuple(firing_order)}"
        )
    prev = np.empty(n, dtype=int)
    for i, c in enumerate(fo):
        prev[c] = fo[i - 1]
    return prev


def sensitivity_structure(A, firing_order) -> SensitivityStructure:
    """Split A into its diagonal, the overlap term A_n,n-1 (firing order) and the rest."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n) or len(firing_order) != n:
        raise ModelError(
            f"A: has shape {A.shape}; expected ({len(firing_order)}, {len(firing_order)})"
        )
    prev = previous_in_firing_order(firing_order)
    rows = np.arange(n)
    mask = np.ones((n, n), dtype=bool)
    mask[rows, rows] = False
    if n > 1:
        mask[rows, prev] = False
    rest = A[mask]
    off = np.abs(A).sum(axis=1) - np.abs(np.diag(A))
    with np.errstate(divide="ignore"):
        dom = float(np.min(np.abs(np.diag(A)) / off)) if np.all(off > 0) else np.inf
    return SensitivityStructure(
        diagonal=np.diag(A).copy(),
        overlap=A[rows, prev].copy() if n > 1 else np.zeros(1),
        rest_max_abs=float(np.max(np.abs(rest))) if rest.size else 0.0,
        rest_rms=float(np.sqrt(np.mean(rest**2))) if rest.size else 0.0,
        dominance=dom,
    )


def identify_by_perturbation(
    measure: Callable, u0_s, rel_step: float = 0.05, central: bool = True
) -> Sensitivity:
    """A, the order sensitivity and the true-work sensitivity by perturbing one cylinder at a time.

    Parameters
    ----------
    measure : callable(u_s) -> (E_J (N,), torque_orders (K+1,) complex, E_true_J (N,) or None):
        one steady-state measurement at injections u_s (settled, cycle averaged).
    u0_s : (N,) operating point [s].
    rel_step : perturbation as a fraction of u0_n (a few per cent: large enough to stand out
        of the noise, small enough to stay linear).
    central : central differences (2 N measurements) or forward differences (N + 1).
    """
    u0 = np.asarray(u0_s, dtype=float)
    n = u0.shape[0]
    if not (0.0 < rel_step < 0.5):
        raise ModelError(f"rel_step: must lie in (0, 0.5), got {rel_step}")
    du = rel_step * u0
    if np.any(du <= 0):
        raise ModelError(f"u0_s: must be positive to scale the perturbation, got {u0}")
    if not central:
        E0, M0, T0 = measure(u0)
    cols_E, cols_M, cols_T = [], [], []
    for j in range(n):
        e = np.zeros(n)
        e[j] = du[j]
        Ep, Mp, Tp = measure(u0 + e)
        if central:
            Em, Mm, Tm = measure(u0 - e)
            d = 2.0 * du[j]
        else:
            Em, Mm, Tm, d = E0, M0, T0, du[j]
        cols_E.append((np.asarray(Ep) - np.asarray(Em)) / d)
        cols_M.append((np.asarray(Mp) - np.asarray(Mm)) / d)
        cols_T.append(None if Tp is None else (np.asarray(Tp) - np.asarray(Tm)) / d)
    A_true = None if cols_T[0] is None else np.column_stack(cols_T)
    return Sensitivity(np.column_stack(cols_E), np.column_stack(cols_M), A_true, u0.copy(), du)


def identify_on_plant(
    plant,
    encoder_config,
    estimator_config=None,
    rel_step: float = 0.05,
    settle_cycles: int = 12,
    average_cycles: int = 2,
    central: bool = False,
    h_s: float | None = None,
) -> Sensitivity:
    """A by perturbation experiments on the plant, one cylinder at a time.

    Each experiment starts from the same settled plant state (get_state/set_state),
    changes u_n by ``rel_step`` u_n (the injected fuel, hence the combustion part of the
    pressure only), settles and measures through the sensors and the estimator exactly as
    the balancer does. The plant is restored to its state on entry.
    """
    from models.closed_loop import DEFAULT_STEP_S, measure_steady

    h = DEFAULT_STEP_S if h_s is None else h_s
    u0 = np.asarray(plant.u_nominal_s, dtype=float)
    entry = plant.get_state()

    def measure(u):
        plant.set_state(entry)
        return measure_steady(
            plant, u, encoder_config, estimator_config, settle_cycles, average_cycles, h
        )

    try:
        return identify_by_perturbation(measure, u0, rel_step, central)
    finally:
        plant.set_state(entry)


def model_sensitivity(
    engine,
    load: float,
    estimator_config=None,
    injector_gain=None,
    n_grid: int = 14401,
    tables=None,
) -> Sensitivity:
    """A and the order sensitivity from the model: gas-torque data and the linear shaft, eq. (1).

    The combustion torque per kg of fuel of one cylinder (models.cylinder tables, motored
    part excluded) is expanded in the orders of the 4 pi cycle and shifted to the
    cylinder's TDC; the linearised shaft (models.shaft, mean oscillating inertia) carries
    each order from the cylinder's crank to flywheel and generator, and eq. (2) turns the
    responses into the reconstructed torque. Its orders up to the estimator's cut-off are
    integrated over the TDC intervals, eq. (4). dm_f/du = gain k_inj (models.cylinder).
    `tables`: the cylinder tables of `engine` at `load` if already at hand (a plant's).
    """
    from models.cylinder import CYCLE, cylinder_tables
    from models.estimator import EstimatorConfig, tdc_intervals
    from models.orders import fourier_orders, interval_work
    from models.shaft import shaft_matrices

    cfg = EstimatorConfig() if estimator_config is None else estimator_config
    e = engine
    n = e.n_cyl
    gain = np.ones(n) if injector_gain is None else np.asarray(injector_gain, dtype=float)
    tab = cylinder_tables(e, load, n_grid) if tables is None else tables
    K_rep = max(cfg.report_harmonic, n - 1)  # as models.estimator.estimate_work
    P = 4 * (K_rep + 1) * 64
    theta = np.arange(P) * CYCLE / P
    # combustion torque per kg of fuel [N m/kg] at crank angle theta (periodic table)
    tau = np.interp(theta, tab.theta, tab.torque_comb_Nm_per_kg, period=CYCLE)
    tau_hat = fourier_orders(tau, K_rep)  # in the cylinder's own crank angle
    sm = shaft_matrices(e)
    J, Kmat, Cmat = np.diag(sm.J), sm.K, sm.C
    f, g = e.flywheel_index, e.generator_index
    k = np.arange(K_rep + 1)
    w = k * e.omega_rad_s / 2.0
    S = np.zeros((K_rep + 1, n), dtype=complex)  # dM_hat(k)/dm_f [N m/kg]
    for i, wk in enumerate(w):
        H = np.linalg.inv(Kmat - wk**2 * J + 1j * wk * Cmat)
        for c in range(n):
            x = H[:, e.crank_index[c]] * tau_hat[i] * np.exp(-0.5j * k[i] * e.tdc_rad[c])
            S[i, c] = -(wk**2) * e.flywheel_inertia_kg_m2 * x[f] + (
                1j * wk * e.coupling_damping_Nms_rad + e.coupling_stiffness_Nm_rad
            ) * (x[f] - x[g])
    dm_du = gain * e.injector_rate_kg_s
    S = S * dm_du
    start, stop = tdc_intervals(e)
    A = np.column_stack(
        [interval_work(S[: cfg.cutoff_harmonic + 1, c], start, stop) for c in range(n)]
    )
    A_true = np.diag(tab.work_comb_J_per_kg * dm_du)
    u0 = np.full(n, np.nan)
    return Sensitivity(A, S, A_true, u0, np.zeros(n))
