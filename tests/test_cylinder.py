"""Cylinder model: kinematics, Wiebe heat release, pressure trace, work, injector."""

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, solve_ivp

from models.cylinder import (
    cylinder_tables,
    delivered_fuel_kg,
    injection_for_fuel_s,
    piston_lever,
    piston_lever_derivative,
    piston_position,
    volume,
    volume_derivative,
    wiebe,
)
from models.engine_data import load_engine
from models.errors import ModelError

E = load_engine("w7l32")


@pytest.fixture(scope="module")
def half_load():
    return cylinder_tables(E, 0.5)


def test_crank_slider_kinematics():
    r, lam = E.crank_radius_m, E.lambda_rod
    th = np.linspace(-3, 9, 2001)
    assert piston_position(0.0, r, lam) == pytest.approx(0.0, abs=1e-15)
    assert piston_position(math.pi, r, lam) == pytest.approx(2 * r)
    h = 1e-6
    fd = (piston_position(th + h, r, lam) - piston_position(th - h, r, lam)) / (2 * h)
    assert np.allclose(piston_lever(th, r, lam), fd, atol=1e-8)
    fd2 = (piston_lever(th + h, r, lam) - piston_lever(th - h, r, lam)) / (2 * h)
    assert np.allclose(piston_lever_derivative(th, r, lam), fd2, atol=1e-7)
    beta = np.arcsin(lam * np.sin(th))  # engine-data.md: r sin(theta + beta) / cos(beta)
    assert np.allclose(piston_lever(th, r, lam), r * np.sin(th + beta) / np.cos(beta), atol=1e-14)
    assert volume(math.pi, E) - volume(0.0, E) == pytest.approx(E.displacement_m3)
    assert volume(math.pi, E) / volume(0.0, E) == pytest.approx(E.compression_ratio)
    assert np.allclose(volume_derivative(th, E), E.piston_area_m2 * piston_lever(th, r, lam))


def test_mean_oscillating_inertia_formula(half_load):
    """Cycle mean of m (ds/dtheta)^2 is close to m r^2 (1/2 + lambda^2 / 8) (engine-data.md)."""
    mean = np.mean(half_load.j_osc_kg_m2[:-1])
    r, lam = E.crank_radius_m, E.lambda_rod
    assert mean == pytest.approx(E.oscillating_mass_kg * r * r * (0.5 + lam * lam / 8), rel=2e-3)


def test_wiebe_double():
    soc = E.soc_rad
    end = soc + max(d + w for d, w in zip(E.wiebe_delay_rad, E.wiebe_duration_rad))
    th = np.linspace(soc - 0.2, end + 0.2, 40001)
    x, dx = wiebe(th, E)
    assert x[0] == 0 and x[-1] == pytest.approx(1.0, abs=1e-14)
    assert np.all(np.diff(x) >= -1e-15)
    assert np.trapezoid(dx, th) == pytest.approx(1.0, abs=1e-5)
    assert np.allclose(cumulative_trapezoid(dx, th, initial=0.0), x, atol=1e-5)
    # at the end of the premixed part its share has burned, the diffusion part barely
    x_pre, _ = wiebe(soc + E.wiebe_duration_rad[0], E)
    assert E.wiebe_fraction[0] < x_pre < E.wiebe_fraction[0] + 0.2


def test_fired_trace_is_the_single_zone_solution(half_load):
    """At the reference fuel, motored + m_f * combustion part solves dp/dth = [(k-1) dQ - k p dV] / V."""
    tab, q = half_load, half_load.fuel_ref_kg
    p_int = E.charge_pressure_Pa(0.5)

    def rhs(th, p):
        xb, dxb = wiebe(th, E)
        k = E.n_compression + (E.n_expansion - E.n_compression) * xb
        return [
            (
                (k - 1) * E.combustion_efficiency * E.lhv_J_kg * q * dxb
                - k * p[0] * volume_derivative(th, E)
            )
            / volume(th, E)
        ]

    th = np.linspace(E.ivc_rad, E.evo_rad, 300)
    sol = solve_ivp(rhs, (th[0], th[-1]), [p_int], t_eval=th, rtol=1e-10, atol=1e-4, method="LSODA")
    assert np.allclose(tab.pressure_Pa(th, q), sol.y[0], rtol=2e-5)
    # motored: polytropic compression p V^n = const
    assert np.allclose(
        tab.pressure_Pa(th, 0.0) * volume(th, E) ** E.n_compression,
        p_int * volume(E.ivc_rad, E) ** E.n_compression,
        rtol=1e-5,
    )
    # the combustion part vanishes outside the closed part (fuel is latched there)
    outside = (tab.theta > E.evo_rad + E.blowdown_rad) | (tab.theta < E.soc_rad)
    assert np.all(tab.p_comb_Pa_per_kg[outside] == 0)


@pytest.mark.parametrize("load", [0.5, 1.0])
def test_indicated_work_is_closed_integral_of_p_dV(load):
    tab = cylinder_tables(E, load)
    q = tab.fuel_ref_kg
    work = tab.work_motored_J + q * tab.work_comb_J_per_kg
    # closed integral of p dV from the pressure trace on a finer, shifted grid (the work above
    # comes from the spline of the gas torque)
    th = np.linspace(-math.pi, 3 * math.pi, 100_003) + 1e-4
    closed = np.trapezoid(tab.pressure_Pa(th, q) * volume_derivative(th, E), th)
    assert work == pytest.approx(closed, rel=1e-3)
    # and it is the brake work asked for plus friction (engine-data.md: 40 kJ at 50 %)
    brake = work - E.friction_torque_Nm * 4 * math.pi
    assert brake == pytest.approx(load * 80e3, rel=0.01)


def test_full_load_peak_pressure_plausible():
    tab = cylinder_tables(E, 1.0)
    p = tab.p_motored_Pa + tab.fuel_ref_kg * tab.p_comb_Pa_per_kg
    assert 150e5 <= p.max() <= 220e5
    assert 0 < tab.theta[np.argmax(p)] < math.radians(20)  # peak shortly after TDC


def test_pressure_linear_in_fuel_and_torque_definition(half_load):
    tab = half_load
    th = np.linspace(-3, 9, 777)
    p1, p2 = tab.pressure_Pa(th, 1e-3), tab.pressure_Pa(th, 3e-3)
    assert np.allclose(tab.pressure_Pa(th, 2e-3), 0.5 * (p1 + p2), rtol=1e-12)
    tv = tab.evaluate(tab.theta)
    lever = piston_lever(tab.theta, E.crank_radius_m, E.lambda_rod)
    assert np.allclose(
        tv[:, 0],
        (tab.p_motored_Pa - E.crankcase_pressure_Pa) * E.piston_area_m2 * lever,
        atol=1e-6 * np.abs(tv[:, 0]).max(),
    )


def test_injector_model():
    u = np.array([0.0, E.injector_dead_time_s, 5e-3, 10e-3])
    m = delivered_fuel_kg(u, E)
    assert np.allclose(
        m,
        [
            0,
            0,
            E.injector_rate_kg_s * (5e-3 - E.injector_dead_time_s),
            E.injector_rate_kg_s * (10e-3 - E.injector_dead_time_s),
        ],
    )
    assert delivered_fuel_kg(5e-3, E, gain=1.1, offset_kg=1e-5) == pytest.approx(1.1 * m[2] + 1e-5)
    assert delivered_fuel_kg(0.0, E, offset_kg=-1e-4) == 0.0  # never negative
    assert injection_for_fuel_s(m[3], E) == pytest.approx(10e-3)


def test_bad_load():
    for load in (0.0, -0.5, 1.2, float("nan")):
        with pytest.raises(ModelError, match="load"):
            cylinder_tables(E, load)
