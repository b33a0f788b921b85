"""Shaft matrices and modal analysis against analytic results and the engine-data targets."""

import math

import numpy as np
import pytest

from models.engine_data import load_engine
from models.shaft import (
    campbell_table,
    first_crankshaft_mode_Hz,
    modes,
    natural_frequencies,
    shaft_matrices,
)


def test_two_mass_natural_frequency():
    J1, J2, k = 1100.0, 2000.0, 262.5e3
    K = np.array([[k, -k], [-k, k]])
    f, shapes = natural_frequencies([J1, J2], K)
    assert f[0] == pytest.approx(0.0, abs=1e-6)
    assert f[1] == pytest.approx(math.sqrt(k * (J1 + J2) / (J1 * J2)) / (2 * math.pi), rel=1e-12)
    # nodes: the masses swing against each other with amplitudes in the ratio J2 / J1
    assert shapes[0, 1] / shapes[1, 1] == pytest.approx(-J2 / J1, rel=1e-10)


def test_matrices_annihilate_rigid_rotation_without_grid():
    e = load_engine("w7l32")
    m = shaft_matrices(e, grid=False)
    ones = np.ones(e.n_mass)
    assert np.allclose(m.K @ ones, 0.0)
    # only the absolute crank damping resists a uniform speed deviation
    expect = np.zeros(e.n_mass)
    expect[list(e.crank_index)] = e.crank_absolute_damping_Nms_rad
    assert np.allclose(m.C @ ones, expect)
    assert modes(e, grid=False).frequency_Hz[0] == pytest.approx(0.0, abs=1e-5)


@pytest.mark.parametrize("name", ["w7l32", "w6l32"])
def test_low_modes_match_reduced_models(name):
    """Grid and coupling modes ~ the rigid-engine two-mass model on the grid; both below order 0.5."""
    e = load_engine(name)
    md = modes(e)
    J = e.mean_inertia_kg_m2
    j1, j2 = J[:-1].sum(), J[-1]
    k, kg = e.coupling_stiffness_Nm_rad, e.grid_stiffness_Nm_rad
    # det(K - w^2 J) = 0 for J = diag(j1, j2), K = [[k, -k], [-k, k + kg]]
    a, b, c = j1 * j2, -(k * j2 + (k + kg) * j1), k * kg
    w2 = np.array(
        [
            (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a),
            (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a),
        ]
    )
    assert md.frequency_Hz[:2] == pytest.approx(np.sqrt(w2) / (2 * math.pi), rel=0.01)
    assert md.frequency_Hz[1] < 0.5 * e.speed_rpm / 60
    assert np.all(md.damping_ratio > 0)


def test_default_first_crankshaft_mode_and_campbell_table():
    e = load_engine("w7l32")
    f1 = first_crankshaft_mode_Hz(e)
    assert f1 >= 55.0  # engine-data.md requirement
    table = campbell_table(e)
    assert table.orders[0] == 0.5 and table.orders[-1] == 12.0 and len(table.orders) == 24
    assert np.allclose(table.order_frequency_Hz, table.orders * 12.5)
    assert table.natural_frequency_Hz[2] == pytest.approx(f1)
    text = table.format()
    assert "59.1" in text and len(text.splitlines()) == 2 + e.n_mass
    # a stiffer crankshaft moves the crankshaft modes up by sqrt(factor)
    assert first_crankshaft_mode_Hz(e.with_rigid_crankshaft(100.0)) == pytest.approx(
        10 * f1, rel=0.01
    )
