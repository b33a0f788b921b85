"""Balancing laws against analytic results (section 3 of the paper)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.balancing import (
    DECOUPLING_TOLERANCE,
    P_bal,
    P_ub,
    check_mu,
    diagonal_convergence_factor,
    diagonal_mu_limit,
    gain_diagonal,
    gain_full,
    limit_step,
    order_step,
    total_work_change,
    unbalance_std,
    update_step,
)
from models.errors import ModelError


def overlap_A(n=7, a=58e3, b=4.5e3, rng=None, spread=0.0):
    """A = a I + b S (S: previous cylinder in firing order, cyclic) with optional scatter [J per unit u]."""
    A = a * np.eye(n) + b * np.roll(np.eye(n), -1, axis=1)
    if rng is not None:
        A = A * (1 + spread * rng.standard_normal((n, n))) * (A != 0)
    return A


@pytest.mark.parametrize("n", [1, 2, 6, 7, 9])
def test_projection_identities(n):
    Pu, Pb = P_ub(n), P_bal(n)
    one = np.ones(n)
    np.testing.assert_allclose(Pu @ Pu, Pu, atol=1e-14)
    np.testing.assert_allclose(Pb @ Pb, Pb, atol=1e-14)
    np.testing.assert_allclose(Pu + Pb, np.eye(n), atol=1e-14)
    np.testing.assert_allclose(Pu @ one, 0, atol=1e-14)
    np.testing.assert_allclose(Pb @ one, one, atol=1e-14)
    np.testing.assert_allclose(Pu, Pu.T)
    np.testing.assert_allclose(Pu @ Pb, 0, atol=1e-14)


@pytest.mark.parametrize("bad", [0, -1, 2, 2.0, 3.5, float("nan"), "x", None])
def test_mu_outside_open_interval_refused(bad):
    with pytest.raises(ModelError, match="mu"):
        check_mu(bad)
    with pytest.raises(ModelError, match="mu"):
        gain_full(np.eye(3), bad)
    with pytest.raises(ModelError, match="mu"):
        gain_diagonal(1.0, 3, bad)


@settings(max_examples=30, deadline=None)
@given(mu=st.floats(0.05, 1.95), seed=st.integers(0, 10_000))
def test_full_law_gives_exactly_one_minus_mu_power_k(mu, seed):
    rng = np.random.default_rng(seed)
    n = 7
    A = overlap_A(n, rng=rng, spread=0.1)
    K = gain_full(A, mu)
    E = 40e3 * (1 + 0.05 * rng.standard_normal(n))
    u = np.zeros(n)
    s0 = unbalance_std(E)
    for k in range(1, 6):
        du = update_step(E, K)
        u += du
        E_next = E + A @ du  # eq. (15)
        # decoupling: total work unchanged
        assert abs(E_next.sum() - E.sum()) < 1e-9 * E.sum()
        E = E_next
        np.testing.assert_allclose(unbalance_std(E), abs(1 - mu) ** k * s0, rtol=1e-9, atol=1e-9)


def test_diagonal_law_converges_for_diagonally_dominant_A_with_overlap():
    rng = np.random.default_rng(1)
    n = 7
    A = overlap_A(n, a=58e3, b=4.5e3, rng=rng, spread=0.05)
    a = float(np.mean(np.diag(A)))
    mu = 0.8
    rho = diagonal_convergence_factor(A, mu)
    assert rho < 1
    K = gain_diagonal(a, n, mu)
    E = 40e3 * (1 + 0.05 * rng.standard_normal(n))
    s0 = unbalance_std(E)
    E_tot = E.sum()
    for _ in range(4):
        du = update_step(E, K)
        assert abs(total_work_change(A, du)) < DECOUPLING_TOLERANCE * E_tot
        E = E + A @ du
    # four steps contract at least as fast as the spectral radius predicts (with margin for
    # non-normality)
    assert unbalance_std(E) < 0.5 * s0
    assert unbalance_std(E) < 3 * rho**4 * s0


def test_diagonal_law_on_circulant_A_is_exactly_decoupled():
    """With equal column sums (a + b), 1^T A P_ub = (a + b) 1^T P_ub = 0."""
    n = 7
    A = overlap_A(n)
    K = gain_diagonal(A[0, 0], n, 1.0)
    E = np.linspace(38e3, 42e3, n)
    du = update_step(E, K)
    assert abs(total_work_change(A, du)) < 1e-9 * E.sum()


def test_diagonal_law_diverges_for_too_large_mu_with_strong_overlap():
    """Overlap b comparable to a: no longer diagonally dominant, mu near 2 does not converge."""
    A = overlap_A(7, a=50e3, b=45e3)
    assert diagonal_convergence_factor(A, 1.9) > 1
    assert diagonal_convergence_factor(A, 0.3) < 1


def test_singular_A_refused():
    with pytest.raises(ModelError, match="singular"):
        gain_full(np.ones((3, 3)), 1.0)
    with pytest.raises(ModelError, match="shape"):
        gain_full(np.eye(3)[:2], 1.0)


def test_limits_hold_range_and_keep_decoupling():
    n = 7
    A = overlap_A(n)
    g = A.sum(axis=0)
    u0 = np.full(n, 1.0e-3)
    du = np.array([3e-4, -1e-4, -1e-4, 0.5e-4, -0.5e-4, -1e-4, -1e-4])
    du -= g * (g @ du) / (g @ g)  # make it decoupled
    res = limit_step(u0, du, 0.8e-3, 1.1e-3, g)
    new = u0 + res.du
    assert res.binds and res.bound[0]
    assert np.all(new <= 1.1e-3 + 1e-15) and np.all(new >= 0.8e-3 - 1e-15)
    assert abs(g @ res.du) < 1e-9 * abs(g) @ np.abs(du)
    np.testing.assert_allclose(new[0], 1.1e-3)


def test_limits_that_do_not_bind_leave_step_alone():
    g = np.ones(4)
    du = np.array([1e-5, -1e-5, 2e-5, -2e-5])
    res = limit_step(np.full(4, 1e-3), du, 0.5e-3, 2e-3, g)
    assert not res.binds and res.scale == 1.0
    np.testing.assert_array_equal(res.du, du)


def test_limits_scale_back_when_correction_cannot_fit():
    g = np.ones(3)
    u0 = np.array([1.0, 1.0, 1.0])
    du = np.array([0.5, -0.25, -0.25])
    res = limit_step(u0, du, 0.9, 1.2, g)  # everyone near their limits
    new = u0 + res.du
    assert res.binds
    assert np.all(new <= 1.2 + 1e-12) and np.all(new >= 0.9 - 1e-12)
    assert abs(g @ res.du) < 1e-12


def test_limits_bad_input():
    with pytest.raises(ModelError, match="u_min"):
        limit_step(np.ones(2), np.zeros(2), 2.0, 1.0, np.ones(2))
    with pytest.raises(ModelError, match="u_prev"):
        limit_step(np.array([5.0, 1.0]), np.zeros(2), 0.0, 2.0, np.ones(2))


def test_order_step_cancels_orders_on_linear_model_with_decoupling():
    rng = np.random.default_rng(3)
    n, n_o = 7, 6
    S = rng.standard_normal((n_o, n)) + 1j * rng.standard_normal((n_o, n))
    g = 58e3 + 1e3 * rng.standard_normal(n)
    du_true = rng.standard_normal(n)
    du_true -= g * (g @ du_true) / (g @ g)
    M0 = -S @ du_true  # orders reachable by a decoupled change
    du = order_step(M0, S, g, 1.0)
    assert abs(g @ du) < 1e-9 * np.abs(g) @ np.abs(du)
    np.testing.assert_allclose(M0 + S @ du, 0, atol=1e-9)
    # with mu the orders shrink by (1 - mu) per step on a linear model
    M = M0.copy()
    for _ in range(3):
        M = M + S @ order_step(M, S, g, 0.6)
    np.testing.assert_allclose(np.abs(M), 0.4**3 * np.abs(M0), rtol=1e-8, atol=1e-12)


def test_diagonal_mu_limit_matches_spectral_radius():
    rng = np.random.default_rng(7)
    A = overlap_A(7, a=58e3, b=20e3, rng=rng, spread=0.1)
    mu_max = diagonal_mu_limit(A)
    assert 0 < mu_max < 2.5
    assert diagonal_convergence_factor(A, min(0.98 * mu_max, 1.99)) < 1
    if mu_max < 1.98:
        assert diagonal_convergence_factor(A, 1.02 * mu_max) > 1
    # A = a I: the diagonal law is the full law, mu_max = 2
    assert diagonal_mu_limit(5.0 * np.eye(4)) == pytest.approx(2.0)
