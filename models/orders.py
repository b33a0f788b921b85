"""Order analysis of the 4 pi periodic torque and of the work sequence (section 4 of the paper).

Conventions: the torque of a four-stroke engine is 4 pi periodic in the flywheel angle phi,
M(phi) = sum_{k=-K..K} M_hat(k) exp(j k phi / 2), eq. (18); harmonic index k is engine order
k / 2. A real torque has M_hat(-k) = conj(M_hat(k)), so arrays here hold k = 0..K only.
The work sequence E_n, n = 1..N in firing order, is written E_n = sum_l E_hat_l
exp(j 2 pi l (n - 1) / N), eq. (19); arrays hold the DFT bins l = 0..N-1 (bin l and l - N are
the same term, so for even N the paper's l = +N/2 and -N/2 are one bin here).
"""

from __future__ import annotations

import numpy as np

from models.errors import ModelError


def _harmonics(torque_orders: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m_hat = np.asarray(torque_orders, dtype=complex)
    if m_hat.ndim != 1 or m_hat.size < 1:
        raise ModelError(
            f"torque_orders: must be a 1-D array of M_hat(k), k = 0..K; got shape {m_hat.shape}"
        )
    return m_hat, np.arange(m_hat.size)


def _check_n_cyl(n_cyl: int) -> int:
    if int(n_cyl) != n_cyl or n_cyl < 1:
        raise ModelError(f"n_cyl: must be a positive integer, got {n_cyl!r}")
    return int(n_cyl)


def fourier_orders(torque_Nm: np.ndarray, max_harmonic: int) -> np.ndarray:
    """Fourier coefficients M_hat(k), k = 0..K, of eq. (18) from one cycle of samples.

    Parameters
    ----------
    torque_Nm : array (P,)
        Torque [N m] at phi_i = i 4 pi / P, i = 0..P-1 (one whole cycle, phi = 0 first).
    max_harmonic : int
        K, the highest harmonic (order K / 2); must be below the Nyquist harmonic P / 2.
    """
    m = np.asarray(torque_Nm, dtype=float)
    if m.ndim != 1:
        raise ModelError(f"torque_Nm: must be 1-D samples over one cycle, got shape {m.shape}")
    if not 0 <= max_harmonic < m.size / 2:
        raise ModelError(
            f"max_harmonic: {max_harmonic} must be in [0, {m.size / 2}) for {m.size} samples per cycle"
        )
    return np.fft.rfft(m)[: max_harmonic + 1] / m.size


def torque_from_orders(torque_orders: np.ndarray, phi_rad: np.ndarray) -> np.ndarray:
    """Evaluate the truncated series of eq. (18) at flywheel angles phi [rad]; result [N m]."""
    m_hat, k = _harmonics(torque_orders)
    phase = np.exp(0.5j * np.multiply.outer(np.asarray(phi_rad, dtype=float), k[1:]))
    return m_hat[0].real + 2.0 * (phase @ m_hat[1:]).real


def interval_work(
    torque_orders: np.ndarray, start_rad: np.ndarray, stop_rad: np.ndarray
) -> np.ndarray:
    """Exact integral of the series (18) over [start, stop] for each pair of angles [J].

    This is eq. (4) for a band-limited torque, integrated term by term as in the proof of
    eqs. (20)-(21): int exp(j k phi / 2) dphi = (exp(j k b / 2) - exp(j k a / 2)) / (j k / 2).
    """
    m_hat, k = _harmonics(torque_orders)
    a = np.asarray(start_rad, dtype=float)
    b = np.asarray(stop_rad, dtype=float)
    ka = np.multiply.outer(a, k[1:] / 2.0)
    kb = np.multiply.outer(b, k[1:] / 2.0)
    integrals = (np.exp(1j * kb) - np.exp(1j * ka)) / (1j * k[1:] / 2.0)
    return m_hat[0].real * (b - a) + 2.0 * (integrals @ m_hat[1:]).real


def work_dft(work_firing_order_J: np.ndarray) -> np.ndarray:
    """E_hat_l, l = 0..N-1, of eq. (19) from the work sequence E_n taken in firing order [J]."""
    e = np.asarray(work_firing_order_J, dtype=float)
    if e.ndim != 1 or e.size < 1:
        raise ModelError(
            f"work_firing_order_J: must be a 1-D array of N work values, got shape {e.shape}"
        )
    return np.fft.fft(e) / e.size


def work_orders_from_torque(torque_orders: np.ndarray, n_cyl: int) -> np.ndarray:
    """E_hat_l, l = 0..N-1, from the torque orders by eqs. (20) and (21) [J].

    Every harmonic 0 < |k| <= K is booked to the bin l = k mod N (its alias class); the
    firing TDCs are taken equidistant, TDC_n = 4 pi (n - 1) / N in firing order.
    """
    n = _check_n_cyl(n_cyl)
    m_hat, k = _harmonics(torque_orders)
    e_hat = np.zeros(n, dtype=complex)
    e_hat[0] = m_hat[0] * 4.0 * np.pi / n  # eq. (20)
    kk = np.concatenate([k[1:], -k[1:]])
    mm = np.concatenate([m_hat[1:], np.conj(m_hat[1:])])
    bins = np.mod(kk, n)
    terms = mm * (np.exp(2j * np.pi * bins / n) - 1.0) / (1j * kk / 2.0)  # eq. (21)
    np.add.at(e_hat, bins, terms)
    return e_hat


def orders_below_ignition(torque_orders: np.ndarray, n_cyl: int) -> tuple[np.ndarray, np.ndarray]:
    """Orders 0.5 .. N/2 - 0.5 (below the ignition frequency) and their amplitudes [N m].

    The amplitude of order k/2 is 2 |M_hat(k)|, the peak of the real torque component
    (the quantity of Fig. 3, before normalisation).
    """
    n = _check_n_cyl(n_cyl)
    m_hat, _ = _harmonics(torque_orders)
    if m_hat.size < n:
        raise ModelError(
            f"torque_orders: holds harmonics up to {m_hat.size - 1}; orders below ignition of "
            f"{n} cylinders need up to k = {n - 1} (order {(n - 1) / 2})"
        )
    k = np.arange(1, n)
    return k / 2.0, 2.0 * np.abs(m_hat[k])
