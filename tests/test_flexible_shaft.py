"""The shaft-corrected work estimate (models.shaft_correction) and the engine-fitted settings
(models.engine_settings): unbiased on flexible shafts, zero on a rigid one, and the paper's
(1 - mu)^k convergence on the corrected estimate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from models.balancer import Balancer, BalancerConfig
from models.closed_loop import default_encoder, run_closed_loop
from models.engine_data import load_engine
from models.engine_settings import (
    default_cutoff_order,
    estimator_for_engine,
    settings_problems,
)
from models.errors import ModelError
from models.estimator import EstimatorConfig, estimate_work
from models.plant import Plant, nominal_injection_and_gain
from models.plant_measurement import measure_plant
from models.sensors import EncoderConfig
from models.shaft_correction import load_for_injection, shaft_correction

LOAD = 0.5
IDEAL = EncoderConfig(ideal=True)


def _estimate(engine, cfg, gain=None, cycles=3):
    """Flywheel estimate eq. (4) and true work of a stationary run with ideal sensors."""
    plant = Plant(engine, LOAD, injector_gain=gain)
    run = measure_plant(plant, plant.u_nominal_s, (cycles + 1.3) * engine.cycle_s, 4e-3, IDEAL)
    return estimate_work(run.window(0, cycles), engine, cfg).E_J, run.indicated_work_J


@pytest.mark.parametrize("name", ["w7l32", "w6l32", "w9l32"])
def test_identical_injectors_corrected_within_0p3_percent_of_the_true_work(name):
    e = load_engine(name)
    cfg = estimator_for_engine(e, IDEAL)
    corr = shaft_correction(e, LOAD, cfg)
    # independent run: identical injectors, longer window than the correction's reference
    E, W = _estimate(e, cfg, cycles=4)
    E_bar = W.mean()
    assert np.max(np.abs(E / E.mean() * E_bar - W)) > 0.015 * E_bar  # the bias is there
    np.testing.assert_allclose(corr.corrected_work(E), W, rtol=0, atol=0.003 * E_bar)


def test_unequal_injectors_corrected_within_0p3_percent_of_the_true_work():
    """The affine map holds near balance: +-5 % injectors on the seven-cylinder engine."""
    e = load_engine("w7l32")
    cfg = estimator_for_engine(e, IDEAL)
    corr = shaft_correction(e, LOAD, cfg)
    gain = np.array([1.05, 0.96, 1.04, 0.97, 0.94, 1.04, 1.0])
    E, W = _estimate(e, cfg, gain)
    np.testing.assert_allclose(corr.corrected_work(E), W, rtol=0, atol=0.003 * W.mean())


def test_rigid_shaft_identical_cylinders_correction_is_zero():
    rigid = load_engine("w7l32").with_rigid_crankshaft(100.0)
    cfg = estimator_for_engine(rigid, IDEAL)
    corr = shaft_correction(rigid, LOAD, cfg)
    E, W = _estimate(rigid, cfg)
    # the flywheel estimate itself is then equal for all cylinders (section 4) ...
    assert np.ptp(corr.E0_J) < 1e-3 * corr.E0_J.mean()
    # ... and the correction changes the unbalance by nothing: W_est - mean = E - mean
    W_est = corr.corrected_work(E)
    np.testing.assert_allclose(W_est - W_est.mean(), E - E.mean(), rtol=0, atol=1e-3 * W.mean())
    np.testing.assert_allclose(W_est, W, rtol=0, atol=1e-3 * W.mean())


@pytest.mark.slow
def test_load_is_recovered_from_the_initial_injections():
    e = load_engine("w7l32")
    for load in (0.5, 0.8):
        assert load_for_injection(e, Plant(e, load).u_nominal_s) == pytest.approx(load, abs=1e-7)
    with pytest.raises(ModelError, match="u0: mean injection"):
        load_for_injection(e, np.zeros(7))


def test_default_cutoff_follows_ignition_and_first_mode():
    assert default_cutoff_order(load_engine("w7l32")) == 3.0
    assert default_cutoff_order(load_engine("w6l32")) == 2.5  # 3.0 is the ignition order
    assert default_cutoff_order(load_engine("w9l32")) == 3.0  # mode at order 3.94
    for name in ("w7l32", "w6l32", "w9l32"):
        e = load_engine(name)
        assert settings_problems(e, estimator_config=estimator_for_engine(e)) == []


def test_settings_problems_name_the_setting_value_and_allowed():
    e = load_engine("w9l32")
    problems = settings_problems(e, estimator_config=EstimatorConfig(cutoff_order=4.0))
    assert [p.setting for p in problems] == ["cutoff_order"]
    assert "below the first crankshaft mode at order 3.94" in str(problems[0])
    assert "4.0" in str(problems[0])
    low = settings_problems(e, estimator_config=EstimatorConfig(cutoff_order=1.5))
    assert low and ">= 2 for 9 cylinders" in low[0].allowed
    cfg = BalancerConfig(
        law="orders",
        estimate="flywheel",
        A=np.eye(9),
        S_orders=np.ones((2, 9)),
        orders=(0.5, 5.0),
        estimator=EstimatorConfig(),
    )
    assert [(p.setting, p.value) for p in settings_problems(e, cfg)] == [("orders", 5.0)]


@pytest.mark.slow
def test_nine_cylinders_with_defaults_run_through_and_balance_the_cylinders():
    """Issue 13: the defaults used to fail after the run (orders below ignition up to k = 8)."""
    e = load_engine("w9l32")
    plant = Plant(e, LOAD, injector_gain=1 + 0.04 * np.sin(np.arange(9)))
    a = nominal_injection_and_gain(e, plant.tables)[1]
    cfg = BalancerConfig(a_J_per_s=a, n_iterations=2, average_cycles=20)
    r = run_closed_loop(plant, default_encoder(ideal=True), cfg, reference=False)
    assert r.orders.tolist() == [0.5 * k for k in range(1, 9)]
    assert r.estimate == "corrected"
    assert r.std_true_J[-1] < 0.1 * r.std_true_J[0]
    assert np.all(np.abs(r.total_true_J / r.total_true_J[0] - 1) < 0.005)


def test_convergence_one_minus_mu_to_the_k_on_the_corrected_estimate():
    """Where the model is exact (a linear plant: no oscillating mass), the corrected
    estimate's unbalance falls as (1 - mu)^k, section 3."""
    e = dataclasses.replace(load_engine("w7l32"), oscillating_mass_kg=1e-6)
    mu = 0.5
    plant = Plant(e, LOAD, injector_gain=[1.02, 0.99, 1.01, 0.985, 1.0, 1.01, 0.985])
    cfg = BalancerConfig(law="full", mu=mu, n_iterations=3, settle_cycles=6, average_cycles=1)
    r = run_closed_loop(plant, default_encoder(ideal=True), cfg, reference=False)
    np.testing.assert_allclose(r.reduction, (1 - mu) ** np.arange(4), rtol=0, atol=0.01)
    np.testing.assert_allclose(r.std_true_J / r.std_true_J[0], r.reduction, rtol=0, atol=0.01)


def test_balancer_computes_the_correction_from_the_engine_and_keeps_the_flywheel_estimate():
    e = load_engine("w7l32")
    u0 = Plant(e, LOAD).u_nominal_s
    b = Balancer(e, BalancerConfig(estimator=estimator_for_engine(e, IDEAL)), u0)
    assert b.correction is not None and b.correction.load == pytest.approx(LOAD, abs=1e-7)
    E = b.correction.E0_J * 1.01
    np.testing.assert_allclose(b.balanced_estimate(E), b.correction.corrected_work(E))
    paper = Balancer(e, BalancerConfig(estimate="flywheel", a_J_per_s=1e7), u0)
    assert paper.correction is None and np.array_equal(paper.balanced_estimate(E), E)
    with pytest.raises(ModelError, match="estimate: must be one of"):
        BalancerConfig(estimate="raw")
