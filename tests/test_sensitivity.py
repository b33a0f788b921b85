"""Sensitivity identification and structure on synthetic linear measurements."""

import numpy as np
import pytest

from models.errors import ModelError
from models.sensitivity import (
    identify_by_perturbation,
    previous_in_firing_order,
    sensitivity_structure,
)

FIRING = (1, 3, 5, 7, 6, 4, 2)


def firing_overlap_A(a=5.8e7, b=4.5e6, c=2e5):
    n = len(FIRING)
    prev = previous_in_firing_order(FIRING)
    A = np.full((n, n), c)
    A[np.arange(n), np.arange(n)] = a
    A[np.arange(n), prev] = b
    return A


def test_previous_in_firing_order():
    prev = previous_in_firing_order(FIRING) + 1
    # cylinder 3 fires after 1, 1 after 2, 2 after 4
    assert prev[3 - 1] == 1 and prev[1 - 1] == 2 and prev[2 - 1] == 4
    with pytest.raises(ModelError, match="firing_order"):
        previous_in_firing_order((1, 1, 2))


def test_structure_splits_diagonal_overlap_rest():
    A = firing_overlap_A()
    s = sensitivity_structure(A, FIRING)
    np.testing.assert_allclose(s.diagonal, 5.8e7)
    np.testing.assert_allclose(s.overlap, 4.5e6)
    assert s.rest_max_abs == pytest.approx(2e5) and s.rest_rms == pytest.approx(2e5)
    assert s.dominance == pytest.approx(5.8e7 / (4.5e6 + 5 * 2e5))
    assert "overlap" in s.summary(1e-3 * 1e-3, "kJ per ms")


@pytest.mark.parametrize("central", [True, False])
def test_perturbation_recovers_linear_model(central):
    A = firing_overlap_A()
    rng = np.random.default_rng(0)
    S = rng.standard_normal((8, 7)) + 1j * rng.standard_normal((8, 7))
    u0 = np.full(7, 1e-3)
    E0, M0 = np.full(7, 4e4), np.zeros(8, complex)
    calls = []

    def measure(u):
        calls.append(u.copy())
        return E0 + A @ (u - u0), M0 + S @ (u - u0), 0.9 * (E0 + A @ (u - u0))

    sens = identify_by_perturbation(measure, u0, rel_step=0.05, central=central)
    assert len(calls) == (14 if central else 8)
    np.testing.assert_allclose(sens.A_J_per_s, A, rtol=1e-8)
    np.testing.assert_allclose(sens.S_orders, S, rtol=1e-7, atol=1e-7 * np.abs(S).max())
    np.testing.assert_allclose(sens.A_true_J_per_s, 0.9 * A, rtol=1e-8)
    # one cylinder at a time
    for u in calls:
        assert np.count_nonzero(u - u0) <= 1
    with pytest.raises(ModelError, match="rel_step"):
        identify_by_perturbation(measure, u0, rel_step=0.0)


@pytest.mark.slow
def test_plant_perturbation_matches_model_and_has_paper_structure():
    """A identified on the plant (one cylinder at a time, ideal sensors) against the model."""
    from models.closed_loop import default_encoder, default_plant
    from models.engine_data import load_engine
    from models.sensitivity import identify_on_plant, model_sensitivity

    e = load_engine("w7l32")
    plant = default_plant(e, gain_std=0.0)
    state_t = plant.t
    ident = identify_on_plant(
        plant, default_encoder(ideal=True), settle_cycles=12, average_cycles=2
    )
    model = model_sensitivity(e, 0.5)
    A, Am = ident.A_J_per_s, model.A_J_per_s
    scale = np.mean(np.diag(A))
    assert np.max(np.abs(A - Am)) < 0.02 * scale
    # the plant is left as it was found
    assert plant.t == state_t
    # section 5.1: A_nn > A_n,n-1 > 0, diagonally dominant
    s = sensitivity_structure(A, e.firing_order)
    assert np.all(s.diagonal > s.overlap) and np.all(s.overlap > 0) and s.dominance > 1
    # the true indicated work responds to the own cylinder only
    At = ident.A_true_J_per_s
    assert np.max(np.abs(At - np.diag(np.diag(At)))) < 1e-6 * np.max(At)
    # each column's total equals the true work change: work is conserved through the shaft
    np.testing.assert_allclose(A.sum(axis=0), np.diag(At), rtol=0.02)
