"""Monolithic closed loop on the plant: short versions of the paper's section 5 cases."""

import dataclasses

import numpy as np
import pytest

from models.balancer import BalancerConfig
from models.closed_loop import (
    default_encoder,
    default_plant,
    injector_errors,
    run_closed_loop,
)
from models.engine_data import load_engine
from models.errors import ModelError
from models.sensitivity import identify_on_plant, model_sensitivity

LOW_ORDERS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)


@pytest.fixture(scope="module")
def engine():
    return load_engine("w7l32")


@pytest.fixture(scope="module")
def sens(engine):
    return model_sensitivity(engine, 0.5)


@pytest.fixture(scope="module")
def default_run(engine, sens):
    cfg = BalancerConfig(
        estimate="flywheel",
        law="diagonal",
        mu=1.0,
        A=sens.A_J_per_s,
        n_iterations=2,
        settle_cycles=3,
        average_cycles=30,
    )
    return run_closed_loop(default_plant(engine), default_encoder(), cfg)


def test_injector_errors_fixed_seed_zero_mean():
    g = injector_errors(7, 3, 0.04)
    np.testing.assert_array_equal(g, injector_errors(7, 3, 0.04))
    assert g.mean() == pytest.approx(1.0) and np.std(g) == pytest.approx(0.04)
    with pytest.raises(ModelError, match="gain_std"):
        injector_errors(7, 3, 0.7)


def test_default_case_initial_unbalance_and_reduction(default_run):
    r = default_run
    E_bar = r.E_J.mean(axis=1)
    assert 0.03 <= r.std_J[0] / E_bar[0] <= 0.06  # section 5.1 initial unbalance
    assert r.reduction[-1] < 0.3  # two iterations, short windows
    # decoupling: the total work moves by less than 0.5 % of E_tot
    assert np.all(np.abs(r.total_J / r.total_J[0] - 1) < 0.005)
    assert np.all(np.abs(r.total_true_J / r.total_true_J[0] - 1) < 0.005)
    # the per-iteration record is complete
    assert r.E_J.shape == r.E_true_J.shape == r.u_s.shape == (3, 7)
    assert np.all(np.isfinite(r.E_true_J)) and np.all(np.isfinite(r.E_ref_J))
    np.testing.assert_allclose(r.orders, LOW_ORDERS)
    assert r.order_amplitude_Nm.shape == (3, 6)
    assert not r.limits_bound


def test_flexible_shaft_orders_fall_much_less_than_unbalance(default_run):
    """Fig. 3: on the flexible shaft, balanced work does not remove the low orders."""
    r = default_run
    order_ratio = r.order_amplitude_ref_Nm[-1] / r.order_amplitude_ref_Nm[0]
    assert r.reduction[-1] < 0.3
    assert np.max(order_ratio) > 2 * r.reduction[-1]
    # and the cylinders are not balanced: true spread stays well above the estimated one
    assert r.std_true_J[-1] > 2 * r.std_J[-1]


@pytest.mark.slow
def test_full_law_on_linear_plant_follows_one_minus_mu(engine):
    """Oscillating mass removed (J constant) and ideal sensors: E is affine in u.

    A is identified by perturbation on that plant (forward differences)."""
    lin = dataclasses.replace(engine, oscillating_mass_kg=1e-6)
    plant = default_plant(lin)
    A = identify_on_plant(
        plant, default_encoder(ideal=True), settle_cycles=6, average_cycles=1
    ).A_J_per_s
    mu = 0.5
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        mu=mu,
        A=A,
        n_iterations=3,
        settle_cycles=6,
        average_cycles=1,
    )
    r = run_closed_loop(plant, default_encoder(ideal=True), cfg, reference=False)
    k = np.arange(4)
    np.testing.assert_allclose(r.reduction, (1 - mu) ** k, rtol=0.02)


def test_rigid_shaft_identical_cylinders_orders_vanish(engine):
    """Section 4: rigid crankshaft, identical cylinders: balanced work -> low orders vanish."""
    rigid = engine.with_rigid_crankshaft(100.0)
    A = model_sensitivity(rigid, 0.5).A_J_per_s
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        mu=1.0,
        A=A,
        n_iterations=2,
        settle_cycles=5,
        average_cycles=1,
    )
    r = run_closed_loop(default_plant(rigid), default_encoder(ideal=True), cfg, reference=False)
    amp = r.order_amplitude_Nm
    assert r.reduction[-1] < 0.05
    assert np.all(amp[-1] < 0.1 * amp[0])
    # and the flywheel estimate now tells the cylinders' truth
    assert r.std_true_J[-1] < 0.1 * r.std_true_J[0]


def test_frequency_domain_law_drives_chosen_orders_down(engine, sens):
    orders = (0.5, 1.0, 1.5)
    k = [1, 2, 3]
    cfg = BalancerConfig(
        estimate="flywheel",
        law="orders",
        mu=1.0,
        A=sens.A_J_per_s,
        S_orders=sens.S_orders[k],
        orders=orders,
        n_iterations=2,
        settle_cycles=5,
        average_cycles=1,
    )
    r = run_closed_loop(default_plant(engine), default_encoder(ideal=True), cfg, reference=False)
    amp = r.order_amplitude_Nm[:, :3]
    assert np.all(amp[-1] < 0.1 * amp[0])
    assert np.all(np.abs(r.total_J / r.total_J[0] - 1) < 0.005)


def test_limits_bind_in_closed_loop_and_keep_decoupling(engine, sens):
    plant = default_plant(engine)
    u_max = plant.u_nominal_s[0] * 1.01
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        mu=1.0,
        A=sens.A_J_per_s,
        n_iterations=1,
        settle_cycles=3,
        average_cycles=1,
        u_min_s=engine.u_min_s,
        u_max_s=u_max,
    )
    r = run_closed_loop(plant, default_encoder(ideal=True), cfg, reference=False)
    assert r.limits_bound and np.any(r.bound[1])
    assert np.all(r.u_s[1] <= u_max * (1 + 1e-12))
    assert abs(r.total_J[1] / r.total_J[0] - 1) < 0.005
    assert r.reduction[1] < 1.0


def test_bad_step_refused(engine, sens):
    cfg = BalancerConfig(estimate="flywheel", law="diagonal", A=sens.A_J_per_s, n_iterations=0)
    with pytest.raises(ModelError, match="h_s"):
        run_closed_loop(default_plant(engine, gain_std=0.0), default_encoder(), cfg, h_s=0.0)


@pytest.mark.slow
def test_communication_step_does_not_change_the_result(engine, sens):
    """The loop is one communication step repeated: h = 1 ms and 2 ms give the same run."""
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        A=sens.A_J_per_s,
        n_iterations=1,
        settle_cycles=2,
        average_cycles=2,
    )
    runs = [
        run_closed_loop(
            default_plant(engine), default_encoder(ideal=True), cfg, h_s=h, reference=False
        )
        for h in (1e-3, 2e-3)
    ]
    np.testing.assert_allclose(runs[0].E_J, runs[1].E_J, rtol=0, atol=0.05)
    np.testing.assert_allclose(runs[0].u_s, runs[1].u_s, rtol=1e-7)


@pytest.mark.slow
def test_default_case_full_law_reaches_95_percent_with_the_default_window(engine, sens):
    """Issue 4's full-A criterion on the default case (quantised 30 ppm ticks), with the
    default settle and average cycles: >= 95 % after four iterations, the last estimate
    well below the 0.3 % of E_bar noise floor of 40-cycle windows (studies/noise_floor.py)."""
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        mu=1.0,
        A=sens.A_J_per_s,
        u_min_s=engine.u_min_s,
        u_max_s=engine.u_max_s,
    )
    assert cfg.n_iterations == 4 and cfg.average_cycles >= 120
    r = run_closed_loop(default_plant(engine), default_encoder(), cfg, reference=False)
    assert 0.03 <= r.std_J[0] / r.E_J[0].mean() <= 0.06
    assert r.reduction[-1] <= 0.05
    assert r.std_J[-1] / r.E_J[-1].mean() < 0.001
    assert np.all(np.abs(r.total_J / r.total_J[0] - 1) < 0.005)


@pytest.mark.parametrize("average_cycles", [1, 2])
def test_reference_window_is_the_balancers_cam_to_cam_window(engine, sens, average_cycles):
    # the ideal-sensor reference of a timer-quantised run averages the same cycles as the
    # balancer: at k = 0 (same u0, same cams) it equals E(0) of a run with ideal sensors
    cfg = BalancerConfig(
        estimate="flywheel",
        law="diagonal",
        mu=1.0,
        A=sens.A_J_per_s,
        n_iterations=1,
        settle_cycles=1,
        average_cycles=average_cycles,
    )
    real = run_closed_loop(default_plant(engine), default_encoder(), cfg)
    ideal = run_closed_loop(default_plant(engine), default_encoder(ideal=True), cfg)
    np.testing.assert_allclose(real.E_ref_J[0], ideal.E_J[0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(ideal.E_ref_J, ideal.E_J, rtol=1e-12, atol=0)
    assert np.all(np.isfinite(real.E_ref_J))
    assert not np.allclose(real.E_J[0], ideal.E_J[0], rtol=1e-9)  # the sensors do differ
