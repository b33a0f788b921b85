"""Streaming balancer state machine on synthetic event streams."""

from types import SimpleNamespace

import numpy as np
import pytest

from models.balancer import Balancer, BalancerConfig
from models.balancing import unbalance_std
from models.errors import ModelError

N = 7
T_CYCLE = 0.16  # 750 rpm four-stroke [s]
H = 2e-3


def overlap_A(a=5.8e7, b=4.5e6):
    """Sensitivity [J/s]: 58 kJ on the diagonal, 4.5 kJ overlap per 100 % of u = 1 ms."""
    return a * np.eye(N) + b * np.roll(np.eye(N), -1, axis=1)


class SyntheticPlant:
    """Constant-speed event stream plus a linear work model E = E0 + A (u - u0).

    The fake estimator returns the work for the u that was in force over the window and
    records the window, the last change of u before it, so tests can check settling.
    """

    def __init__(self, A, E0, u0):
        self.A, self.E0, self.u0 = A, E0, np.asarray(u0, float)
        self.changes = [(0.0, self.u0.copy())]  # (time of change, u)
        self.windows = []

    def events(self, t0, t1):
        def between(period, phase):
            j0 = np.floor((t0 - phase) / period) + 1
            j1 = np.floor((t1 - phase) / period)
            return phase + period * np.arange(j0, j1 + 1)

        return SimpleNamespace(
            flywheel_s=between(T_CYCLE / 80, 0.0),
            generator_s=between(T_CYCLE / 240, 0.0),
            cam_s=between(T_CYCLE, -T_CYCLE / 160),
            generator_index_s=between(T_CYCLE / 2, -T_CYCLE / 480),
        )

    def apply(self, t, u):
        if not np.array_equal(u, self.changes[-1][1]):
            self.changes.append((t, np.array(u, float)))

    def estimate(self, ev, engine, cfg):
        start, end = ev.cam_s[0], ev.flywheel_s[-1]
        last_change = max(tc for tc, _ in self.changes if tc <= start)
        in_force = [u for tc, u in self.changes if tc <= start][-1]
        assert all(tc <= start for tc, _ in self.changes), "u changed during a window"
        self.windows.append(
            dict(
                start=start,
                end=end,
                last_change=last_change,
                cycles=len(ev.cam_s),
                fw=len(ev.flywheel_s),
            )
        )
        return SimpleNamespace(
            E_J=self.E0 + self.A @ (in_force - self.u0), torque_orders=np.zeros(8, complex)
        )


def run(cfg, plant, t_end=30.0, stop_when_done=True):
    bal = Balancer(SimpleNamespace(n_cyl=N), cfg, plant.u0, estimate=plant.estimate)
    t, states = 0.0, []
    while t < t_end:
        ev = plant.events(t, t + H)
        t += H
        u = bal.update(t, ev)
        plant.apply(t, u)
        states.append(bal.state)
        if stop_when_done and bal.state == "done":
            break
    return bal, states


def initial_E(seed=0):
    rng = np.random.default_rng(seed)
    return 40e3 * (1 + 0.045 * rng.standard_normal(N))


@pytest.mark.parametrize("settle,avg", [(0, 1), (2, 3), (3, 5)])
def test_state_sequence_settle_and_window_lengths(settle, avg):
    A = overlap_A()
    plant = SyntheticPlant(A, initial_E(), np.full(N, 1e-3))
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        mu=1.0,
        A=A,
        n_iterations=3,
        settle_cycles=settle,
        average_cycles=avg,
    )
    bal, states = run(cfg, plant)
    assert bal.state == "done" and bal.iteration == 3
    # compressed sequence of states
    seq = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert seq == ["settling", "measuring", "updating"] * 3 + ["settling", "measuring", "done"]
    assert states.count("updating") == 3  # one step each
    assert len(plant.windows) == 4
    for w in plant.windows:
        # window spans avg whole cycles (avg + 1 cam events) and reaches past the closing
        # cam event to the TDC tick after it, by at most the close margin
        assert w["cycles"] == avg + 1
        assert (
            avg * T_CYCLE + T_CYCLE / 160 - 1e-9 <= w["end"] - w["start"] <= (avg + 0.25) * T_CYCLE
        )
        # settle whole cycles between the change of u and the window
        assert w["start"] - w["last_change"] >= settle * T_CYCLE - 1e-9
        if w["last_change"] > 0:
            assert w["start"] - w["last_change"] < (settle + 1) * T_CYCLE + 1e-9


def test_full_law_closed_loop_follows_one_minus_mu():
    A = (
        overlap_A()
        * (1 + 0.05 * np.random.default_rng(2).standard_normal((N, N)))
        * (overlap_A() != 0)
    )
    E0 = initial_E(1)
    mu = 0.7
    plant = SyntheticPlant(A, E0, np.full(N, 1e-3))
    bal, _ = run(
        BalancerConfig(
            estimate="flywheel",
            law="full",
            mu=mu,
            A=A,
            n_iterations=4,
            settle_cycles=1,
            average_cycles=2,
        ),
        plant,
    )
    s = np.array([unbalance_std(E) for E in bal.E_history_J])
    np.testing.assert_allclose(s, s[0] * (1 - mu) ** np.arange(5), rtol=1e-9)
    np.testing.assert_allclose(bal.E_history_J.sum(axis=1), E0.sum(), rtol=1e-12)
    np.testing.assert_allclose(bal.E_J, bal.E_history_J[-1])
    assert np.all(np.diff(bal.u_history_s, axis=0) != 0)


def test_diagonal_law_reduces_unbalance():
    A = overlap_A()
    plant = SyntheticPlant(A, initial_E(3), np.full(N, 1e-3))
    bal, _ = run(
        BalancerConfig(
            estimate="flywheel",
            law="diagonal",
            mu=1.0,
            A=A,
            n_iterations=4,
            settle_cycles=1,
            average_cycles=1,
        ),
        plant,
    )
    s = [unbalance_std(E) for E in bal.E_history_J]
    assert s[4] < 0.05 * s[0]


def test_done_holds_u_and_state():
    A = overlap_A()
    plant = SyntheticPlant(A, initial_E(), np.full(N, 1e-3))
    bal, _ = run(
        BalancerConfig(
            estimate="flywheel", law="full", A=A, n_iterations=1, settle_cycles=0, average_cycles=1
        ),
        plant,
        t_end=3.0,
        stop_when_done=False,
    )
    assert bal.state == "done"
    u_end = bal.u.copy()
    for i in range(200):
        t = 5.0 + i * H
        np.testing.assert_array_equal(bal.update(t, plant.events(t - H, t)), u_end)
    assert len(plant.windows) == 2
    with pytest.raises(ModelError, match="time must increase"):
        bal.update(t, plant.events(t, t))


def test_get_set_state_reproduces_the_run():
    A = overlap_A()
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        mu=0.8,
        A=A,
        n_iterations=2,
        settle_cycles=1,
        average_cycles=2,
    )
    plant = SyntheticPlant(A, initial_E(), np.full(N, 1e-3))
    bal = Balancer(SimpleNamespace(n_cyl=N), cfg, plant.u0, estimate=plant.estimate)
    t = 0.0
    for _ in range(300):  # part way into a window
        bal.update(t + H, plant.events(t, t + H))
        t += H
    snap, t_snap = bal.get_state(), t
    out_a = []
    for _ in range(800):
        out_a.append(bal.update(t + H, plant.events(t, t + H)))
        t += H
    bal.set_state(snap)
    t = t_snap
    out_b = [
        bal.update(t + H * (i + 1), plant.events(t + H * i, t + H * (i + 1))) for i in range(800)
    ]
    np.testing.assert_array_equal(np.array(out_a), np.array(out_b))
    # the snapshot is a copy, not a view of the live arrays
    assert snap["u"] is not bal.u


def test_limits_bind_and_are_reported():
    A = overlap_A()
    E0 = initial_E(4)
    u0 = np.full(N, 1e-3)
    plant = SyntheticPlant(A, E0, u0)
    worst = int(np.argmin(E0))  # the weakest cylinder wants the most fuel
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        A=A,
        n_iterations=2,
        settle_cycles=0,
        average_cycles=1,
        u_min_s=0.9e-3,
        u_max_s=1.0e-3 + 5e-6,
    )
    bal, _ = run(cfg, plant)
    assert bal.bound_history[1, worst]
    assert np.all(bal.u <= 1.0e-3 + 5e-6 + 1e-15)
    g = A.sum(axis=0)
    # decoupling kept while limits bind
    for k in (1, 2):
        du = bal.u_history_s[k] - bal.u_history_s[k - 1]
        assert abs(g @ du) < 0.005 * E0.sum()


def test_config_errors():
    with pytest.raises(ModelError, match="mu"):
        BalancerConfig(estimate="flywheel", law="diagonal", a_J_per_s=5e7, mu=2.0)
    with pytest.raises(ModelError, match="law"):
        BalancerConfig(estimate="flywheel", law="pid", a_J_per_s=5e7)
    with pytest.raises(ModelError, match="A"):
        BalancerConfig(estimate="flywheel", law="full")
    with pytest.raises(ModelError, match="average_cycles"):
        BalancerConfig(estimate="flywheel", law="diagonal", a_J_per_s=5e7, average_cycles=0)
    with pytest.raises(ModelError, match="S_orders"):
        BalancerConfig(estimate="flywheel", law="orders", A=np.eye(N))
    with pytest.raises(ModelError, match="u0"):
        Balancer(
            SimpleNamespace(n_cyl=N),
            BalancerConfig(estimate="flywheel", a_J_per_s=5e7),
            np.ones(3),
            estimate=lambda *a: None,
        )
    with pytest.raises(ModelError, match="injection range"):
        Balancer(
            SimpleNamespace(n_cyl=N),
            BalancerConfig(estimate="flywheel", a_J_per_s=5e7, u_max_s=1e-3),
            np.full(N, 2e-3),
            estimate=lambda *a: None,
        )


def test_orders_law_drives_orders_down_decoupled():
    rng = np.random.default_rng(5)
    A = overlap_A()
    g = A.sum(axis=0)
    S = np.zeros((8, N), complex)
    S[1:7] = 1e6 * (rng.standard_normal((6, N)) + 1j * rng.standard_normal((6, N)))
    u0 = np.full(N, 1e-3)
    M0 = -S @ (1e-5 * rng.standard_normal(N))

    class OrderPlant(SyntheticPlant):
        def estimate(self, ev, engine, cfg):
            est = super().estimate(ev, engine, cfg)
            in_force = [u for tc, u in self.changes if tc <= ev.cam_s[0]][-1]
            est.torque_orders = M0 + S @ (in_force - u0)
            return est

    plant = OrderPlant(A, initial_E(6), u0)
    orders = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    cfg = BalancerConfig(
        estimate="flywheel",
        law="orders",
        mu=1.0,
        A=A,
        S_orders=S[1:7],
        orders=orders,
        n_iterations=2,
        settle_cycles=1,
        average_cycles=1,
    )
    bal, _ = run(cfg, plant)
    M_end = M0 + S @ (bal.u - u0)
    # least squares on the decoupled subspace: the orders fall, the total work stays
    assert np.linalg.norm(M_end[1:7]) < 0.5 * np.linalg.norm(M0[1:7])
    assert abs(g @ (bal.u - u0)) < 1e-9 * np.abs(g) @ np.abs(bal.u - u0)
    with pytest.raises(ModelError, match="orders"):
        BalancerConfig(estimate="flywheel", law="orders", A=A, S_orders=S[1:3], orders=(0.5, 0.7))


def test_update_times_from_lists_equals_update_from_events():
    """The FMU's entry (four lists of times, u read from the balancer) runs the same
    controller as update(t, Events): same u every step, same estimates."""
    A = overlap_A()
    cfg = BalancerConfig(
        estimate="flywheel",
        law="full",
        mu=0.8,
        A=A,
        n_iterations=2,
        settle_cycles=1,
        average_cycles=2,
    )
    plant = SyntheticPlant(A, initial_E(), np.full(N, 1e-3))
    plant_b = SyntheticPlant(A, initial_E(), np.full(N, 1e-3))
    a = Balancer(SimpleNamespace(n_cyl=N), cfg, plant.u0, estimate=plant.estimate)
    b = Balancer(SimpleNamespace(n_cyl=N), cfg, plant.u0, estimate=plant_b.estimate)
    fields = ("flywheel_s", "generator_s", "cam_s", "generator_index_s")
    t = 0.0
    while a.state != "done":
        ev = plant.events(t, t + H)
        u = a.update(t + H, ev)
        b.update_times(t + H, [getattr(ev, f).tolist() for f in fields])
        t += H
        plant.apply(t, u)
        plant_b.apply(t, b.u)
        np.testing.assert_array_equal(b.u, u)
        assert b.state == a.state
    np.testing.assert_array_equal(b.E_history_J, a.E_history_J)
    assert plant_b.windows == plant.windows and len(plant.windows) == 3
