"""Torsional plant: operating point, plausibility, energy balance, reference accuracy, events, errors."""

import math

import numpy as np
import pytest

from models.engine_data import load_engine
from models.errors import ModelError, SimulationError
from models.plant import Plant
from models.plant_reference import reference_speeds

RPM = 30 / math.pi
E = load_engine("w7l32")
H = 0.002  # communication step of the co-simulation [s]


@pytest.fixture(scope="module")
def stationary():
    """A half-load plant after one cycle (module scope: built once)."""
    p = Plant(E, 0.5)
    p.advance(E.cycle_s, p.u_nominal_s)
    return p


def test_start_at_operating_point_and_angle_convention():
    p = Plant(E, 0.5)
    assert p.t == 0.0 and abs(p.flywheel_angle) < 1e-6  # cylinder 1 firing TDC at t = 0
    f, g = E.flywheel_index, E.generator_index
    assert abs(p.flywheel_speed - E.omega_rad_s) * RPM < 5.0
    start = p.speeds.copy()
    u = p.u_nominal_s
    p.advance(E.cycle_s, u)
    # one cycle later: 4 pi further and the same speeds (stationary from the start)
    assert p.flywheel_angle == pytest.approx(4 * math.pi, abs=1e-3)
    assert np.max(np.abs(p.speeds - start)) * RPM < 2e-3
    # mean twist flywheel - generator carries the mean torque through the coupling (static twist)
    q = Plant(E, 0.5, periodic_start=False)
    torque = (
        E.n_cyl
        * (q.tables.work_motored_J + q.fuel_kg[0] * q.tables.work_comb_J_per_kg)
        / (4 * math.pi)
        - E.n_cyl * E.friction_torque_Nm
    )
    assert q.angles[f] - q.angles[g] == pytest.approx(
        torque / E.coupling_stiffness_Nm_rad, rel=1e-9
    )
    assert q.grid_torque_Nm == pytest.approx(torque, rel=1e-9)
    assert np.allclose(q.speeds, E.omega_rad_s, rtol=0, atol=1e-8)
    assert q.shaft_torque_Nm[-1] == pytest.approx(torque, rel=1e-9)


@pytest.mark.parametrize("name", ["w7l32", "w6l32"])
def test_half_load_mean_power(name):
    e = load_engine(name)
    p = Plant(e, 0.5)
    p.advance(2 * e.cycle_s, p.u_nominal_s)
    assert p.mean_power_W == pytest.approx(0.5 * e.rated_power_W, rel=0.02)
    assert np.allclose(p.indicated_work_J, p.indicated_work_J[0])


@pytest.mark.slow
def test_energy_balance_over_a_stationary_cycle(stationary):
    """Mean engine power = power into the grid + damping losses, within 0.5 %."""
    p = Plant(E, 0.5)
    p.set_state(stationary.get_state())
    cr = list(E.crank_index)
    n = int(round(E.cycle_s / 1e-4))
    engine, grid, loss = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    cyl = np.empty((n + 1, E.n_cyl))
    C = E.damping_Nms_rad
    for k in range(n + 1):
        w = p.speeds
        cyl[k] = p.cylinder_torque_Nm * w[cr]
        engine[k] = np.sum((p.cylinder_torque_Nm - E.friction_torque_Nm) * w[cr])
        grid[k] = p.grid_torque_Nm * w[E.generator_index]
        dv = w[:-1] - w[1:]
        loss[k] = np.sum(C * dv * dv) + E.crank_absolute_damping_Nms_rad * np.sum(
            (w[cr] - p.w_s) * w[cr]
        )
        if k < n:
            p.advance(1e-4, p.u_nominal_s)
    mean = lambda y: np.trapezoid(y, dx=1e-4) / (n * 1e-4)
    assert mean(engine) == pytest.approx(mean(grid) + mean(loss), rel=5e-3)
    assert mean(grid) == pytest.approx(1.75e6, rel=0.02)
    assert 0 < mean(loss) < 0.02 * mean(engine)
    # the gas torque integrated over a (stationary) cycle is each cylinder's true indicated work
    assert np.allclose(np.trapezoid(cyl, dx=1e-4, axis=0), p.indicated_work_J, rtol=2e-3)


@pytest.mark.slow
def test_matches_tight_reference_over_five_cycles(stationary):
    p = Plant(E, 0.5)
    p.set_state(stationary.get_state())
    n = int(round(5 * E.cycle_s / H))
    t = p.t + H * np.arange(1, n + 1)
    ref = reference_speeds(p, t, rtol=1e-10)
    out = np.empty((E.n_mass, n))
    for k in range(n):
        p.advance(H, p.u_nominal_s)
        out[:, k] = p.speeds
    err = np.abs(out - ref) * RPM
    assert err[E.flywheel_index].max() < 1e-3
    assert err[E.generator_index].max() < 1e-3
    # the speed ripple itself is much larger than the error
    assert np.ptp(out[E.flywheel_index]) * RPM > 1.0


def test_injection_latched_once_per_cycle_and_true_work():
    p = Plant(E, 0.5)
    u = p.u_nominal_s.copy()
    p.advance(0.05, u)
    w0, q0 = p.indicated_work_J.copy(), p.fuel_kg.copy()
    u[0] *= 1.1
    tab = p.tables
    theta1 = lambda: (
        p.crank_angles[0] - p.crank_angles[0] // (4 * math.pi) * 4 * math.pi
    )  # in [0, 4 pi)
    while p.fuel_kg[0] == q0[0]:
        before = theta1()
        p.advance(1e-3, u)
    # latched at BDC before compression (theta = 3 pi, i.e. -pi of the next cycle), others unchanged
    assert before < 3 * math.pi <= theta1() + 1e-2
    assert np.all(p.fuel_kg[1:] == q0[1:])
    dq = E.injector_rate_kg_s * 0.1 * u[0] / 1.1
    assert p.fuel_kg[0] == pytest.approx(q0[0] + dq, rel=1e-12)
    assert p.indicated_work_J[0] == w0[0]  # the new cycle has not burned yet
    p.advance(0.5 * E.cycle_s, u)  # past its expansion stroke
    assert p.indicated_work_J[0] == pytest.approx(w0[0] + dq * tab.work_comb_J_per_kg, rel=1e-12)
    assert np.allclose(p.indicated_work_J[1:], w0[1:])


def test_injector_errors_give_unequal_work():
    gain = np.ones(E.n_cyl)
    gain[2] = 1.05
    offset = np.zeros(E.n_cyl)
    offset[4] = -1e-4
    p = Plant(E, 0.5, injector_gain=gain, injector_offset_kg=offset)
    p.advance(E.cycle_s, p.u_nominal_s)
    ideal = p.tables.work_motored_J + p.tables.fuel_ref_kg * p.tables.work_comb_J_per_kg
    w = p.indicated_work_J
    assert w[2] == pytest.approx(
        ideal + 0.05 * p.tables.fuel_ref_kg * p.tables.work_comb_J_per_kg, rel=1e-9
    )
    assert w[4] == pytest.approx(ideal - 1e-4 * p.tables.work_comb_J_per_kg, rel=1e-9)
    assert np.allclose(np.delete(w, [2, 4]), ideal, rtol=1e-12)


def test_state_round_trip_is_exact(stationary):
    p = Plant(E, 0.5)
    p.set_state(stationary.get_state())
    s = p.get_state()
    u = p.u_nominal_s * np.linspace(0.95, 1.05, E.n_cyl)
    for _ in range(30):
        p.advance(H, u)
    a = (p.t, p.speeds.copy(), p.angles.copy(), p.indicated_work_J.copy(), p.mean_power_W)
    p.set_state(s)
    for _ in range(30):
        p.advance(H, u)
    b = (p.t, p.speeds, p.angles, p.indicated_work_J, p.mean_power_W)
    assert a[0] == b[0] and a[4] == b[4]
    for x, y in zip(a[1:4], b[1:4]):
        assert np.array_equal(x, y)


@pytest.mark.slow
def test_rigid_variant_and_long_steps_agree_with_reference():
    rigid = E.with_rigid_crankshaft(100.0)
    p = Plant(rigid, 0.5)
    p.advance(E.cycle_s, p.u_nominal_s)
    t = p.t + np.array([0.02, 0.05, 0.08])
    ref = reference_speeds(p, t)
    got = []
    for dt in (0.02, 0.03, 0.03):
        p.advance(dt, p.u_nominal_s)
        got.append(p.speeds)
    assert np.max(np.abs(np.array(got).T - ref)[[E.flywheel_index, E.generator_index]]) * RPM < 1e-3


def test_bad_inputs_and_loud_failures(stationary):
    p = Plant(E, 0.5)
    with pytest.raises(ModelError, match=r"u_s\[3\]"):
        p.advance(H, np.where(np.arange(E.n_cyl) == 2, np.nan, p.u_nominal_s))
    with pytest.raises(ModelError, match=r"u_s\[1\] = 0.5"):
        p.advance(H, np.where(np.arange(E.n_cyl) == 0, 0.5, p.u_nominal_s))
    with pytest.raises(ModelError, match="shape"):
        p.advance(H, p.u_nominal_s[:3])
    with pytest.raises(ModelError, match="h = "):
        p.advance(0.0, p.u_nominal_s)
    with pytest.raises(ModelError, match="injector_gain"):
        Plant(E, 0.5, injector_gain=np.zeros(E.n_cyl))
    s = stationary.get_state()
    del s["z"]
    s["v"] = s["v"].copy()
    s["v"][3] = np.nan
    p.set_state(s)
    with pytest.raises(SimulationError, match=r"t = \d+\.\d+ s: .*(state|speed)"):
        p.advance(H, p.u_nominal_s)
    s["v"][3] = 1e3
    p.set_state(s)
    with pytest.raises(SimulationError, match=r"t = "):
        p.advance(H, p.u_nominal_s)


def test_hold_weights_are_exact_integrals():
    """b_s = int_0^1 exp(x (1 - s)) L_s(s) ds for the cubic through nodes -1, 0, 1, 2."""
    from scipy.integrate import quad

    from models.plant import _hold_weights

    x = np.array([-0.3 + 2.0j, -1e-4 + 1e-3j, -4.0 + 0.5j])
    nodes = (-1.0, 0.0, 1.0, 2.0)
    b = _hold_weights(x, nodes)
    for s, ns in enumerate(nodes):
        basis = lambda q: np.prod([(q - nr) / (ns - nr) for nr in nodes if nr != ns])
        for j, xj in enumerate(x):
            re = quad(lambda q: (np.exp(xj * (1 - q)) * basis(q)).real, 0, 1)[0]
            im = quad(lambda q: (np.exp(xj * (1 - q)) * basis(q)).imag, 0, 1)[0]
            assert b[s, j] == pytest.approx(re + 1j * im, abs=1e-13)


@pytest.mark.slow
def test_results_do_not_depend_on_the_call_pattern(stationary):
    """2 and 4 ms calls served from 20 to 40 ms look-ahead blocks and 2 ms blocks agree to the discretisation
    error (the cubic hold is one-sided at block ends), also when the command changes mid-block
    (the block is solved again from the present); events are identical."""
    s = stationary.get_state()
    u1 = stationary.u_nominal_s * np.linspace(0.97, 1.03, E.n_cyl)
    runs = []
    for block_s, h in ((0.04, E.cycle_s), (0.04, H), (H, H), (0.03, 2 * H), (0.02, H)):
        p = Plant(E, 0.5, block_s=block_s)
        p.set_state(s)
        for k in range(int(round(E.cycle_s / h))):
            p.advance(h, u1 if p.t >= 0.5 * E.cycle_s + s["t_ns"] * 1e-9 else p.u_nominal_s)
        runs.append((p.speeds.copy(), p.fuel_kg.copy(), p.indicated_work_J.copy()))
    # the long call applies u1 to all latches in it; the short ones only after half a cycle
    for speeds, fuel, work in runs[2:]:
        assert np.max(np.abs(speeds - runs[1][0])) * RPM < 2e-4
        assert np.array_equal(fuel, runs[1][1]) and np.array_equal(work, runs[1][2])
    assert not np.array_equal(runs[0][1], runs[1][1])


def test_blocks_cut_each_cycle_at_the_same_points(stationary):
    """Blocks start at multiples of block_s from the start of each cycle, also when block_s does not
    divide the cycle (30 ms: the last block of a cycle is 10 ms) and after a command change
    mid-block, so that the cycle memory is cut where the present cycle is: stationary blocks
    converge in one sweep (with the cuts drifting from cycle to cycle they needed about three)."""
    p = Plant(E, 0.5, block_s=0.03)
    p.set_state(stationary.get_state())
    u = p.u_nominal_s
    u1 = u * np.linspace(0.99, 1.01, E.n_cyl)
    cycle_ns = round(E.cycle_s * 1e9)
    allowed = {round(k * 0.03e9) for k in range(6)}
    starts, sweeps = [], []
    # private on purpose (p._blk): where blocks are cut sets the sweeps per block, a speed
    # property of the solver that the outputs do not show (they agree to 1e-9 either way)
    for k in range(int(round(4 * E.cycle_s / 4e-3))):
        before = p._blk
        p.advance(4e-3, u1 if k == 50 else u)  # one step with another command
        if p._blk is not before:
            starts.append((p._blk.t0_ns - stationary.get_state()["t_ns"]) % cycle_ns)
            sweeps.append((p.t, p.last_sweeps))
    # re-solved from the present when the command changes (t = 40 ms in the cycle) and back (44 ms)
    assert set(starts) == allowed | {40_000_000, 44_000_000}
    late = [n for t, n in sweeps if t > stationary.t + 3 * E.cycle_s]
    assert late and max(late) == 1


def test_shaft_outputs_are_the_state_of_flywheel_and_generator(stationary):
    """The four ports read every step equal `angles` / `speeds` at those masses, served from a block
    and rebuilt from the modal state alone."""
    p = Plant(E, 0.5)
    p.set_state(stationary.get_state())
    f, g = E.flywheel_index, E.generator_index
    for h in (4e-3, 4e-3, 1e-4):
        p.advance(h, p.u_nominal_s)
        got = [p.flywheel_angle, p.flywheel_speed, p.generator_angle, p.generator_speed]
        assert got == pytest.approx(
            [p.angles[f], p.speeds[f], p.angles[g], p.speeds[g]], rel=0, abs=1e-9
        )
    s = p.get_state()
    del s["z"]  # no block: from x, v
    q = Plant(E, 0.5)
    q.set_state(s)
    assert [
        q.flywheel_angle,
        q.flywheel_speed,
        q.generator_angle,
        q.generator_speed,
    ] == pytest.approx(got, abs=1e-9)


@pytest.mark.slow
def test_few_sweeps_after_a_command_change_and_reference_accuracy(stationary):
    """After a change of injection the first guess of a block carries the linearised response
    to the difference from the remembered cycle: <= 2.5 sweeps per block over the next 20 cycles
    (4.1 with the plain cycle memory), and the speeds still match a tight reference integration
    (started once the new fuel is latched in every cylinder) to the discretisation error."""
    p = Plant(E, 0.5)
    p.set_state(stationary.get_state())
    u = p.u_nominal_s.copy()
    u[0] *= 1.03
    u[3] *= 0.98
    per = int(round(E.cycle_s / H))
    sweeps = []

    def step():  # p._blk (private): sweeps per block are a speed property, see above
        blk = p._blk
        p.advance(H, u)
        if p._blk is not blk:
            sweeps.append(p.last_sweeps)

    for _ in range(2 * per):
        step()
    n = 3 * per
    ref = reference_speeds(p, p.t + H * np.arange(1, n + 1), rtol=1e-10)
    out = np.empty((E.n_mass, n))
    for k in range(n):
        step()
        out[:, k] = p.speeds
    for _ in range(15 * per):
        step()
    assert len(sweeps) == 20 * 4 and np.mean(sweeps) <= 2.5
    assert max(sweeps[-8:]) <= 2  # the transient has not settled yet: 3-4 before
    err = np.abs(out - ref) * RPM
    assert err[E.flywheel_index].max() < 1.2e-5
    assert err[E.generator_index].max() < 3e-6
