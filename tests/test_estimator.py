"""Torque reconstruction eq. (2) and work eq. (4): analytic shaft motions, then the plant."""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from models.engine_data import load_engine
from models.errors import ModelError, SimulationError
from models.estimator import EstimatorConfig, estimate_work, tdc_intervals
from models.sensors import EncoderConfig, Events, encode_trajectory


class Motion:
    """Flywheel and generator angles: uniform rotation plus harmonics of the cycle (analytic)."""

    def __init__(self, engine, twist, seed=0, accel=0.0, n_harm=8, ripple=3e-4):
        rng = np.random.default_rng(seed)
        self.w = engine.omega_rad_s
        self.k = np.arange(1, n_harm + 1)
        self.a = ripple * rng.uniform(0.2, 1.0, n_harm) / self.k
        self.al = rng.uniform(0, 2 * np.pi, n_harm)
        self.b = 0.3 * self.a
        self.be = self.al + 0.5
        self.twist = twist
        self.accel = accel
        self.J = engine.flywheel_inertia_kg_m2
        self.K = engine.coupling_stiffness_Nm_rad
        self.C = engine.coupling_damping_Nms_rad

    def __call__(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        nu = self.k * self.w / 2
        x = np.outer(t, nu)
        ramp = 0.5 * self.accel * t**2
        pf = self.w * t + ramp + (self.a * np.sin(x + self.al)).sum(1)
        wf = self.w + self.accel * t + (self.a * nu * np.cos(x + self.al)).sum(1)
        af = self.accel - (self.a * nu**2 * np.sin(x + self.al)).sum(1)
        pg = self.w * t + ramp - self.twist + (self.b * np.sin(x + self.be)).sum(1)
        wg = self.w + self.accel * t + (self.b * nu * np.cos(x + self.be)).sum(1)
        return pf, wf, pg, wg, af

    def torque(self, t):
        """Eq. (2) evaluated exactly [N m]."""
        pf, wf, pg, wg, af = self(t)
        return self.J * af + self.C * (wf - wg) + self.K * (pf - pg)

    def work(self, phi_a, phi_b):
        """int M dphi_f from phi_a to phi_b [J], by quadrature in time."""

        def t_of(phi):
            return brentq(
                lambda s: self(s)[0][0] - phi, phi / self.w - 0.01, phi / self.w + 0.01, xtol=1e-15
            )

        return quad(
            lambda s: (self.torque(s) * self(s)[1])[0],
            t_of(phi_a),
            t_of(phi_b),
            epsabs=1e-9,
            limit=200,
        )[0]


def events_of(motion, n_cycles, encoder, h=2e-3, before=0.3):
    period = 4 * np.pi / motion.w
    t = np.arange(-before, (n_cycles + 0.6) * period, h)
    pf, wf, pg, wg, _ = motion(t)
    return encode_trajectory(encoder, t, pf, wf, pg, wg), period


def true_work(motion, engine, cycle):
    start, stop = tdc_intervals(engine)
    base = 4 * np.pi * cycle
    return np.array([motion.work(base + a, base + b) for a, b in zip(start, stop)])


@pytest.mark.parametrize("name, twist", [("w7l32", 0.08), ("w7l32", -0.11), ("w6l32", 0.2)])
def test_work_of_an_analytic_motion_with_ideal_sensors(name, twist):
    engine = load_engine(name)
    motion = Motion(engine, twist, seed=len(name))
    ev, period = events_of(motion, 6, EncoderConfig(ideal=True))
    window = ev.between(ev.cam_s[1], ev.cam_s[1] + 4.25 * period)  # cycles 1..4
    est = estimate_work(window, engine, EstimatorConfig(cutoff_order=4.5))
    assert est.cycles == 4
    assert est.speeds.mean_twist_rad == pytest.approx(twist, abs=1e-7)
    assert est.speeds.mean_speed_rad_s == pytest.approx(motion.w, rel=1e-12)
    # the motion is periodic: the work of any one cycle is the truth
    e_true = true_work(motion, engine, 2)
    np.testing.assert_allclose(est.E_J, e_true, rtol=0, atol=2e-5 * np.mean(np.abs(e_true)))
    # flywheel speed orders, eq. (18) form: V_k = a_k nu_k exp(j alpha_k) / 2 (to first order
    # in the ripple: the error is the ripple squared over the speed)
    nu = motion.k * motion.w / 2
    vf = motion.a * nu * np.exp(1j * motion.al) / 2
    np.testing.assert_allclose(
        est.speeds.flywheel_speed_orders(8)[1:], vf, rtol=0, atol=1e-3 * np.max(np.abs(vf))
    )
    # twist orders: (a_k exp(j alpha_k) - b_k exp(j beta_k)) / (2 j), to first order
    tw = (motion.a * np.exp(1j * motion.al) - motion.b * np.exp(1j * motion.be)) / 2j
    np.testing.assert_allclose(
        est.speeds.twist_orders_rad[1:9], tw, rtol=0, atol=1e-3 * np.max(np.abs(tw))
    )
    # the estimate is per cylinder number: cylinder n's interval starts at its TDC
    start, stop = tdc_intervals(engine)
    np.testing.assert_allclose(np.sort(stop - start), 4 * np.pi / engine.n_cyl, rtol=1e-12)


def test_low_pass_drops_the_orders_above_the_cutoff():
    engine = load_engine("w7l32")
    motion = Motion(engine, 0.08, seed=3)
    ev, period = events_of(motion, 3, EncoderConfig(ideal=True))
    window = ev.between(ev.cam_s[0], ev.cam_s[0] + 2.25 * period)
    full = estimate_work(window, engine, EstimatorConfig(cutoff_order=4.5))
    low = estimate_work(window, engine, EstimatorConfig(cutoff_order=1.5, report_order=4.5))
    np.testing.assert_allclose(low.torque_orders, full.torque_orders, rtol=1e-12)
    phi = np.linspace(0, 4 * np.pi, 7, endpoint=False)
    m_low = full.torque_orders[:4]
    expected = m_low[0].real + 2 * (np.exp(0.5j * np.outer(phi, np.arange(1, 4))) @ m_low[1:]).real
    np.testing.assert_allclose(low.torque_Nm(phi), expected, rtol=1e-12)
    assert not np.allclose(low.E_J, full.E_J, rtol=1e-3)
    assert low.E_J.sum() == pytest.approx(full.E_J.sum(), rel=1e-12)  # total work = 4 pi M_hat(0)


def test_speed_drift_books_the_flywheel_acceleration_into_the_mean_torque():
    engine = load_engine("w7l32")
    motion = Motion(engine, 0.08, seed=4, accel=0.05)
    ev, period = events_of(motion, 5, EncoderConfig(ideal=True), before=0.02)
    window = ev.between(ev.cam_s[0], ev.cam_s[0] + 4.25 * period)
    est = estimate_work(window, engine, EstimatorConfig(cutoff_order=4.5))
    assert est.speeds.mean_acceleration_rad_s2 == pytest.approx(0.05, rel=1e-3)
    m0 = engine.coupling_stiffness_Nm_rad * 0.08 + engine.flywheel_inertia_kg_m2 * 0.05
    assert est.torque_orders[0].real == pytest.approx(m0, rel=1e-5)


def test_estimator_keeps_the_last_cycles_and_counts_them():
    engine = load_engine("w7l32")
    motion = Motion(engine, 0.08, seed=5)
    ev, period = events_of(motion, 6, EncoderConfig())
    window = ev.between(ev.cam_s[0], ev.cam_s[0] + 5.25 * period)
    est = estimate_work(window, engine, EstimatorConfig(cycles=2))
    assert est.cycles == 2
    tdc_ticks = window.flywheel_s[np.searchsorted(window.flywheel_s, window.cam_s, side="right")]
    assert est.speeds.t_start_s == tdc_ticks[3] and est.speeds.t_end_s == tdc_ticks[5]
    with pytest.raises(ModelError, match="holds 5 whole cycles.*6 needed"):
        estimate_work(window, engine, EstimatorConfig(cycles=6))


def test_bad_parameters_and_windows_are_clear_errors():
    engine = load_engine("w7l32")
    with pytest.raises(ModelError, match="cutoff_order.*Nyquist"):
        EstimatorConfig(cutoff_order=20.0)
    with pytest.raises(ModelError, match="cutoff_order.*Nyquist"):
        EstimatorConfig(cutoff_order=3.0, encoder=EncoderConfig(holes=12, every=2))
    with pytest.raises(ModelError, match="cutoff_order.*Nyquist order of 6 ticks"):
        EstimatorConfig(cutoff_order=3.0, encoder=EncoderConfig(generator_pulses=12, downsample=2))
    with pytest.raises(ModelError, match="cycles"):
        EstimatorConfig(cycles=0)
    with pytest.raises(ModelError, match="report_order"):
        EstimatorConfig(cutoff_order=3.0, report_order=2.0)
    motion = Motion(engine, 0.08, seed=6)
    ev, period = events_of(motion, 3, EncoderConfig())
    short = ev.between(ev.cam_s[0], ev.cam_s[0] + 0.9 * period)
    with pytest.raises(ModelError, match="holds 0 whole cycles"):
        estimate_work(short, engine)
    window = ev.between(ev.cam_s[0], ev.cam_s[0] + 2.25 * period)
    lost = Events(
        np.delete(window.flywheel_s, 30), window.generator_s, window.cam_s, window.generator_index_s
    )
    with pytest.raises(SimulationError, match="79 ticks between the cam events"):
        estimate_work(lost, engine)
    lost_g = Events(
        window.flywheel_s,
        np.delete(window.generator_s, 200),
        window.cam_s,
        window.generator_index_s,
    )
    with pytest.raises(SimulationError, match="119 pulses between the index events"):
        estimate_work(lost_g, engine)


# ---------------------------------------------------------------- against the plant
from models.cylinder import delivered_fuel_kg, injection_for_fuel_s  # noqa: E402
from models.orders import interval_work  # noqa: E402
from models.plant import Plant  # noqa: E402
from models.plant_measurement import measure_plant  # noqa: E402


@pytest.mark.parametrize("name", ["w7l32", "w6l32"])
def test_torque_reconstruction_matches_the_plant_flywheel_torque(name):
    engine = load_engine(name)
    plant = Plant(engine, 0.5)
    run = measure_plant(
        plant, plant.u_nominal_s, 4.3 * engine.cycle_s, 1e-3, EncoderConfig(ideal=True)
    )
    est = estimate_work(run.window(0, 3), engine, EstimatorConfig(report_order=6.0))
    true = run.true_torque_orders(est.speeds.t_start_s, 3, 12)
    # every order up to 6 (the firing order and the crankshaft modes included)
    np.testing.assert_allclose(
        est.torque_orders, true, rtol=0, atol=5e-4 * np.max(np.abs(true[1:]))
    )
    assert est.torque_orders[0].real == pytest.approx(true[0].real, rel=1e-5)
    e_true = interval_work(true[:7], *tdc_intervals(engine))
    np.testing.assert_allclose(est.E_J, e_true, rtol=0, atol=1e-5 * np.mean(e_true))
    # equal cylinders, flexible crankshaft: the flywheel work still differs between cylinders
    assert 0.02 < np.ptp(est.E_J) / np.mean(est.E_J) < 0.15


@pytest.mark.parametrize("name, stepped", [("w7l32", 5), ("w6l32", 2)])
@pytest.mark.slow
def test_a_5_percent_fuel_step_raises_that_cylinder_most(name, stepped):
    engine = load_engine(name)
    plant = Plant(engine, 0.5)
    u = plant.u_nominal_s.copy()
    sensors = EncoderConfig()  # quantised ticks (167 kHz)
    before = measure_plant(plant, u, 11.3 * engine.cycle_s, encoder=sensors)
    w0 = plant.indicated_work_J.copy()
    u[stepped - 1] = injection_for_fuel_s(1.05 * delivered_fuel_kg(u[stepped - 1], engine), engine)
    measure_plant(plant, u, 5 * engine.cycle_s, encoder=sensors)  # settle
    after = measure_plant(plant, u, 11.3 * engine.cycle_s, encoder=sensors)
    d_true = plant.indicated_work_J - w0
    assert np.argmax(d_true) == stepped - 1 and np.sum(np.abs(d_true)) == pytest.approx(
        d_true[stepped - 1]
    )
    d_est = (
        estimate_work(after.window(0, 10), engine).E_J
        - estimate_work(before.window(0, 10), engine).E_J
    )
    others = np.delete(d_est, stepped - 1)
    assert np.argmax(d_est) == stepped - 1
    assert d_est[stepped - 1] > 3.0 * np.max(np.abs(others))
    assert 0.5 < d_est[stepped - 1] / d_true[stepped - 1] < 0.9


def test_mark_errors_touch_only_the_integer_orders():
    from models.sensors import random_mark_errors

    engine = load_engine("w7l32")
    motion = Motion(engine, 0.08, seed=7)
    exact, period = events_of(motion, 3, EncoderConfig(ideal=True))
    marked, _ = events_of(
        motion,
        3,
        EncoderConfig(ideal=True, flywheel_mark_error_rad=random_mark_errors(40, 2e-4, seed=1)),
    )
    config = EstimatorConfig(cutoff_order=6.0)
    a = estimate_work(exact.between(exact.cam_s[0], exact.cam_s[0] + 2.25 * period), engine, config)
    b = estimate_work(
        marked.between(marked.cam_s[0], marked.cam_s[0] + 2.25 * period), engine, config
    )
    d = np.abs(b.torque_orders - a.torque_orders)
    assert np.max(d[1::2]) < 1e-3 * np.max(d[2::2])  # half orders (odd k) stay clean
    assert np.max(d[2::2]) > 10.0  # [N m]


# ---------------------------------------------------------------- quantisation noise floor
@pytest.fixture(scope="module")
def stationary_run():
    """Default case plant (seed 7 injector errors) at fixed injections, 121 cycles, ideal events."""
    from models.closed_loop import default_plant

    plant = default_plant("w7l32")
    return measure_plant(
        plant, plant.u_nominal_s, 121.3 * plant.engine.cycle_s, 2e-3, EncoderConfig(ideal=True)
    )


def _unbalance_noise(run, encoder, n_cycles):
    """std of the P_ub part of E_n(quantised) - E_n(ideal) over the first n_cycles, / E_bar."""
    engine = load_engine("w7l32")
    ideal = estimate_work(run.window(0, n_cycles), engine).E_J
    d = estimate_work(run.with_encoder(encoder).window(0, n_cycles), engine).E_J - ideal
    return np.std(d - d.mean()) / np.mean(ideal)


def test_quantisation_noise_of_the_work_estimate_default_sensors(stationary_run):
    """167 kHz ticks, 30 ppm: the timer drifts 0.80 counts per cycle (near 4/5), so 40
    cycles sample about five quantisation phases per tick; 120 cycles fill the count
    (studies/noise_floor.py: 0.28 % and 0.03 % of E_bar)."""
    assert _unbalance_noise(stationary_run, EncoderConfig(), 40) < 0.0032
    assert _unbalance_noise(stationary_run, EncoderConfig(), 120) < 0.0005


def test_commensurate_timer_freezes_the_quantisation_error(stationary_run):
    """An exact 167 kHz timer counts 26720 per cycle: the same error every cycle, whatever
    the averaging; a timer drifting by 0.617 counts per cycle (23.1 ppm, near the golden
    ratio) spreads the phases evenly and averages well."""
    exact = [
        _unbalance_noise(stationary_run, EncoderConfig(timer_error_ppm=0.0), c) for c in (10, 40)
    ]
    assert exact[0] > 0.01 and exact[1] == pytest.approx(exact[0], rel=0.02)
    assert _unbalance_noise(stationary_run, EncoderConfig(timer_error_ppm=23.1), 40) < 0.001
