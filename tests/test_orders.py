"""Order analysis, eqs. (18)-(21), against direct numerical integration."""

import numpy as np
import pytest
from scipy.integrate import quad

from models.errors import ModelError
from models.orders import (
    fourier_orders,
    interval_work,
    orders_below_ignition,
    torque_from_orders,
    work_dft,
    work_orders_from_torque,
)


def random_orders(rng, max_harmonic):
    m_hat = rng.normal(size=max_harmonic + 1) + 1j * rng.normal(size=max_harmonic + 1)
    m_hat[0] = m_hat[0].real + 3.0
    return m_hat


def direct_work(m_hat, edges):
    def m(phi):
        return torque_from_orders(m_hat, np.array([phi]))[0]

    return np.array(
        [
            quad(m, a, b, epsabs=0.0, epsrel=1e-12, limit=400)[0]
            for a, b in zip(edges[:-1], edges[1:])
        ]
    )


@pytest.mark.parametrize("n_cyl", [4, 5, 6, 7, 8, 9])
def test_eqs_20_21_equal_dft_of_directly_integrated_work(n_cyl):
    rng = np.random.default_rng(n_cyl)
    m_hat = random_orders(rng, 3 * n_cyl + 2)
    edges = 4.0 * np.pi * np.arange(n_cyl + 1) / n_cyl
    e_direct = direct_work(m_hat, edges)
    e_hat_direct = work_dft(e_direct)  # eq. (19)
    e_hat_eq21 = work_orders_from_torque(m_hat, n_cyl)  # eqs. (20), (21)
    scale = np.max(np.abs(e_hat_direct))
    np.testing.assert_allclose(e_hat_eq21, e_hat_direct, rtol=0, atol=1e-9 * scale)
    assert abs(e_hat_eq21[0] - m_hat[0].real * 4 * np.pi / n_cyl) < 1e-12 * scale
    # the inverse of eq. (19) gives back the work sequence
    e_back = (np.fft.ifft(e_hat_eq21) * n_cyl).real
    np.testing.assert_allclose(e_back, e_direct, rtol=0, atol=1e-9 * np.max(np.abs(e_direct)))


def test_orders_multiple_of_n_over_2_do_not_change_the_unbalance():
    n_cyl = 7
    m_hat = np.zeros(2 * n_cyl + 1, dtype=complex)
    m_hat[0] = 5.0
    m_hat[n_cyl] = 2.0 - 1.0j
    m_hat[2 * n_cyl] = 0.7j
    e_hat = work_orders_from_torque(m_hat, n_cyl)
    np.testing.assert_allclose(e_hat[1:], 0.0, atol=1e-12)


def test_interval_work_on_unequal_intervals_matches_quadrature():
    rng = np.random.default_rng(1)
    m_hat = random_orders(rng, 15)
    edges = np.sort(rng.uniform(-3.0, 20.0, size=6))
    np.testing.assert_allclose(
        interval_work(m_hat, edges[:-1], edges[1:]),
        direct_work(m_hat, edges),
        rtol=1e-10,
        atol=1e-10,
    )


def test_fourier_orders_inverts_the_series():
    rng = np.random.default_rng(2)
    m_hat = random_orders(rng, 9)
    phi = 4 * np.pi * np.arange(64) / 64
    np.testing.assert_allclose(fourier_orders(torque_from_orders(m_hat, phi), 9), m_hat, atol=1e-12)
    with pytest.raises(ModelError, match="max_harmonic"):
        fourier_orders(np.zeros(64), 32)


def test_orders_below_ignition():
    m_hat = np.arange(10) * (1 + 1j)
    orders, amp = orders_below_ignition(m_hat, 7)
    np.testing.assert_allclose(orders, [0.5, 1, 1.5, 2, 2.5, 3])
    np.testing.assert_allclose(amp, 2 * np.sqrt(2) * np.arange(1, 7))
    with pytest.raises(ModelError, match="torque_orders"):
        orders_below_ignition(m_hat[:5], 7)
    with pytest.raises(ModelError, match="n_cyl"):
        orders_below_ignition(m_hat, 0)
