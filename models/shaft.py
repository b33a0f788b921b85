"""Linear shaft line of eq. (1): inertia, stiffness and damping matrices, modal analysis, Campbell table.

The matrices act on the deviation x = phi - (w_s t + phi_grid0) from rigid rotation with
the grid: springs and dampers between neighbours (the coupling last), absolute damping
at the cranks on the deviation from the mean speed (engine-data.md, lessons), and the
generator tied to the grid by the synchronising stiffness and damping. Crank inertias
include the cycle mean of the oscillating part.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg

from models.engine_data import EngineData


@dataclasses.dataclass(frozen=True)
class ShaftMatrices:
    """J [kg m^2] (diagonal, as a vector), K [N m/rad] and C [N m s/rad] of the linearised shaft."""

    J: np.ndarray
    K: np.ndarray
    C: np.ndarray


def _chain(values: np.ndarray) -> np.ndarray:
    """Matrix of springs (or dampers) `values` between neighbours of a chain."""
    n = values.size + 1
    m = np.zeros((n, n))
    i = np.arange(n - 1)
    m[i, i] += values
    m[i + 1, i + 1] += values
    m[i, i + 1] -= values
    m[i + 1, i] -= values
    return m


def shaft_matrices(e: EngineData, grid: bool = True) -> ShaftMatrices:
    """Assemble J, K, C; with `grid=False` the shaft is free-free (a rigid-body mode at 0 Hz)."""
    K = _chain(e.stiffness_Nm_rad)
    C = _chain(e.damping_Nms_rad)
    cranks = list(e.crank_index)
    C[cranks, cranks] += e.crank_absolute_damping_Nms_rad
    if grid:
        g = e.generator_index
        K[g, g] += e.grid_stiffness_Nm_rad
        C[g, g] += e.grid_damping_Nms_rad
    return ShaftMatrices(J=e.mean_inertia_kg_m2, K=K, C=C)


@dataclasses.dataclass(frozen=True)
class Modes:
    """Modes of the shaft, lowest first.

    frequency_Hz : undamped natural frequencies
    shapes : (n_mass, n_mode) mode shapes, each scaled to a largest entry of +1
    damping_ratio : modal damping ratio of the damped system, matched to the undamped modes
    damped_frequency_Hz : damped natural frequencies
    names : mass names (rows of `shapes`)
    """

    frequency_Hz: np.ndarray
    shapes: np.ndarray
    damping_ratio: np.ndarray
    damped_frequency_Hz: np.ndarray
    names: tuple[str, ...]


def natural_frequencies(J, K):
    """Undamped natural frequencies [Hz] and mode shapes (largest entry +1) of J x'' + K x = 0.

    J : (n,) inertias [kg m^2]; K : (n, n) stiffness matrix [N m/rad].
    """
    w2, phi = scipy.linalg.eigh(np.asarray(K, dtype=float), np.diag(np.asarray(J, dtype=float)))
    big = np.argmax(np.abs(phi), axis=0)
    return np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi), phi / phi[big, np.arange(phi.shape[1])]


def modes(e: EngineData, grid: bool = True) -> Modes:
    """Natural frequencies and mode shapes of the linearised shaft (mean oscillating inertia)."""
    m = shaft_matrices(e, grid)
    f, phi = natural_frequencies(m.J, m.K)
    w = 2 * np.pi * f
    # damped eigenvalues of the first-order system, each matched to the nearest undamped mode
    n = m.J.size
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-m.K / m.J[:, None], -m.C / m.J[:, None]]])
    lam = scipy.linalg.eigvals(a)
    lam = lam[lam.imag >= 0]
    zeta = np.empty(n)
    wd = np.empty(n)
    for k in range(n):
        j = np.argmin(np.abs(np.abs(lam) - w[k]))
        zeta[k] = -lam[j].real / max(abs(lam[j]), 1e-300) if w[k] > 0 else 0.0
        wd[k] = abs(lam[j].imag)
    return Modes(f, phi, zeta, wd / (2 * np.pi), e.mass_names)


@dataclasses.dataclass(frozen=True)
class CampbellTable:
    """Natural frequencies against engine orders at the running speed.

    orders : engine orders (per revolution), 0.5 to 12 by 0.5
    order_frequency_Hz : order * speed_rpm / 60
    natural_frequency_Hz : of the shaft modes
    nearest_order : for each mode, the order whose frequency is closest
    margin : for each mode, (f_mode - f_nearest_order) / f_nearest_order
    speed_rpm : the running speed
    """

    orders: np.ndarray
    order_frequency_Hz: np.ndarray
    natural_frequency_Hz: np.ndarray
    nearest_order: np.ndarray
    margin: np.ndarray
    speed_rpm: float

    def format(self) -> str:
        """Plain-text table: one row per mode with the orders just below and above it."""
        lines = [
            f"speed {self.speed_rpm:.0f} rpm, order o at o * {self.speed_rpm / 60:.3f} Hz",
            "mode  f [Hz]   order  nearest  margin",
        ]
        for k, f in enumerate(self.natural_frequency_Hz):
            lines.append(
                f"{k + 1:4d} {f:8.2f} {f / (self.speed_rpm / 60):7.2f} {self.nearest_order[k]:8.1f}"
                f" {100 * self.margin[k]:+6.1f} %"
            )
        return "\n".join(lines)


def campbell_table(
    e: EngineData, orders=None, speed_rpm: float | None = None, grid: bool = True
) -> CampbellTable:
    """Campbell-style table of the natural frequencies beside engine orders 0.5..12 (engine-data.md)."""
    orders = np.arange(0.5, 12.01, 0.5) if orders is None else np.asarray(orders, dtype=float)
    speed = e.speed_rpm if speed_rpm is None else float(speed_rpm)
    f_order = orders * speed / 60.0
    f = modes(e, grid).frequency_Hz
    k = np.argmin(np.abs(f[:, None] - f_order[None, :]), axis=1)
    return CampbellTable(orders, f_order, f, orders[k], (f - f_order[k]) / f_order[k], speed)


def first_crankshaft_mode_Hz(e: EngineData) -> float:
    """Lowest mode in which the cranks twist against each other and the flywheel (above coupling and grid modes)."""
    md = modes(e)
    cranks = list(e.crank_index)
    for k, f in enumerate(md.frequency_Hz):
        shape = md.shapes[:, k]
        if np.ptp(shape[cranks + [e.flywheel_index]]) > 0.5 * np.max(np.abs(shape)):
            return float(f)
    raise ValueError("no crankshaft mode found")
