"""The co-simulation master on small test FMUs: algorithms against their exact
recurrences, type handling, recording, status handling and the lifecycle."""

import numpy as np
import pytest
from fmpy.util import read_csv, write_csv

from orchestrator.cosim.algorithm import dependency_order
from orchestrator.cosim.execution import Execution, simulate
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.system import Component, Connection, build_system
from orchestrator.errors import CosimError, InputError
from tests.fmus_master import build_test_fmus

H, X0, G, F, OFFSET = 0.01, 1.0, -2.0, 0.5, 0.25


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_test_fmus(tmp_path_factory.mktemp("fmus_master"))


def loop_system(fmus, stop=1.0, fail_after=1e300):
    """x' = f (g x) + o: integrator -> gain -> (linear transformation) -> integrator."""
    comps = [
        Component("integ", fmus["integrator"], {"x0": X0, "fail_after": fail_after}),
        Component("gain", fmus["gain"], {"k": G}),
    ]
    cons = [
        Connection(("integ", "x"), ("gain", "u")),
        Connection(("gain", "y"), ("integ", "u"), F, OFFSET),
    ]
    # pythonfmu declares no output dependencies (all inputs): accept the loop's delay
    return build_system("loop", comps, cons, H, stop, accept_loop_delay=True)


def test_gauss_seidel_matches_its_recurrence(fmus):
    res = simulate(loop_system(fmus), "gauss-seidel", record=[("integ", "x"), ("gain", "y")])
    x = [X0]
    for _ in range(100):  # integ first (loop broken there), gain sees x_{k+1}
        x.append(x[-1] + H * (F * (G * x[-1]) + OFFSET))
    np.testing.assert_allclose(res["integ.x"], x, rtol=1e-13)
    np.testing.assert_allclose(res["gain.y"], G * np.array(x), rtol=1e-13)
    np.testing.assert_allclose(res["time"], np.arange(101) * H, rtol=0, atol=1e-15)


def test_jacobi_matches_its_recurrence(fmus):
    res = simulate(loop_system(fmus), "jacobi", record=[("integ", "x"), ("gain", "y")])
    x, y = [X0], [G * X0]
    for _ in range(100):  # both step on the values of the previous communication point
        x, y = x + [x[-1] + H * (F * y[-1] + OFFSET)], y + [G * x[-1]]
    np.testing.assert_allclose(res["integ.x"], x, rtol=1e-13)
    np.testing.assert_allclose(res["gain.y"], y, rtol=1e-13)
    assert not np.allclose(
        res["integ.x"],
        simulate(loop_system(fmus), "gauss-seidel", record=[("integ", "x")])["integ.x"],
    )


def test_dependency_order_follows_connections_and_breaks_loops_at_first_listed(fmus):
    chain = build_system(
        "chain",
        [
            Component("integ", fmus["integrator"]),
            Component("gain", fmus["gain"]),
            Component("ramp", fmus["ramp"]),
        ],
        [Connection(("ramp", "y"), ("gain", "u")), Connection(("gain", "y"), ("integ", "u"))],
        H,
        1.0,
    )
    assert dependency_order(chain) == ["ramp", "gain", "integ"]
    assert dependency_order(loop_system(fmus)) == ["integ", "gain"]


def test_chain_with_integer_connection_and_parameters(fmus):
    system = build_system(
        "chain",
        [
            Component("ramp", fmus["ramp"], {"slope": 3.0, "offset": 1.0}),
            Component("gain", fmus["gain"], {"k": 2.0}),
            Component("integ", fmus["integrator"]),
        ],
        [
            Connection(("ramp", "y"), ("gain", "u")),
            Connection(("ramp", "steps"), ("gain", "n_in")),
            Connection(("gain", "y"), ("integ", "u")),
        ],
        H,
        0.5,
    )
    res = simulate(system, record=[("gain", "y"), ("gain", "n_out"), ("integ", "x")])
    t = res["time"]
    np.testing.assert_allclose(res["gain.y"], 2.0 * (3.0 * t + 1.0), rtol=1e-13)
    np.testing.assert_array_equal(res["gain.n_out"], np.arange(len(t)))  # Integer passes exactly
    # Gauss-Seidel: the integrator sees the ramp at the end of each step (right Riemann sum)
    expected = np.concatenate([[0.0], np.cumsum(H * 2.0 * (3.0 * t[1:] + 1.0))])
    np.testing.assert_allclose(res["integ.x"], expected, rtol=1e-12, atol=1e-15)


def test_recorder_interval_file_and_fmpy_csv_conventions(fmus, tmp_path):
    path = tmp_path / "res.csv"
    res = simulate(
        loop_system(fmus),
        record=[("integ", "x"), ("gain", "y")],
        record_interval=0.1,
        result_file=path,
    )
    assert res.dtype.names == ("time", "integ.x", "gain.y")
    np.testing.assert_allclose(res["time"], np.arange(11) * 0.1, atol=1e-15)
    back = read_csv(path)
    assert back.dtype.names == res.dtype.names
    for name in res.dtype.names:
        np.testing.assert_array_equal(back[name], res[name])  # repr() round-trips exactly
    write_csv(tmp_path / "again.csv", res)
    np.testing.assert_array_equal(read_csv(tmp_path / "again.csv")["integ.x"], res["integ.x"])


def test_discard_with_a_termination_request_ends_the_run_cleanly(fmus, tmp_path):
    """pythonfmu's do_step returning False is fmi2Discard with fmi2Terminated true: the FMU
    asks to end the simulation. As in fmpy's simulate_fmu the run ends there cleanly (it
    was an FMUCallError before issue 18), keeping every row, and is terminated normally."""
    path = tmp_path / "partial.csv"
    execution = Execution(
        loop_system(fmus, fail_after=0.5), recorder=Recorder([("integ", "x")], 0.1, path)
    )
    execution.initialize()
    execution.run_until(1.0)
    assert execution.ended_by == "integ" and execution.time == pytest.approx(0.5, abs=1e-15)
    res = execution.result()
    np.testing.assert_allclose(res["time"], np.arange(6) * 0.1, atol=1e-15)
    with pytest.raises(CosimError, match="integ asked to end it"):
        execution.step()
    execution.terminate()
    np.testing.assert_array_equal(read_csv(path)["integ.x"], res["integ.x"])
    assert all(s.component is None for s in execution.slaves.values())  # freed


class _Interrupting(Recorder):
    def record(self, time, values):
        if time > 0.25:
            raise KeyboardInterrupt
        super().record(time, values)


def test_ctrl_c_frees_the_fmus_and_loses_no_recorded_row(fmus, tmp_path):
    path = tmp_path / "interrupted.csv"
    execution = Execution(loop_system(fmus), recorder=_Interrupting([("integ", "x")], 0.05, path))
    execution.initialize()
    with pytest.raises(KeyboardInterrupt):
        execution.run_until(1.0)
    np.testing.assert_allclose(
        read_csv(path)["time"], [0.0, 0.05, 0.1, 0.15, 0.2, 0.25], atol=1e-15
    )
    assert all(s.component is None for s in execution.slaves.values())


def test_lifecycle_out_of_order_is_an_error(fmus):
    execution = Execution(loop_system(fmus))
    with pytest.raises(CosimError, match="cannot step"):
        execution.step()
    execution.initialize()
    with pytest.raises(CosimError, match="cannot initialize"):
        execution.initialize()
    execution.run_until(0.1)
    assert execution.time == pytest.approx(0.1, abs=1e-15) and execution.k == 10
    execution.terminate()
    with pytest.raises(CosimError, match="cannot terminate"):
        execution.terminate()


def test_integer_nanosecond_time_does_not_drift(fmus):
    system = build_system("ramp", [Component("ramp", fmus["ramp"])], [], 0.001, 10.0)
    res = simulate(system, record=[("ramp", "y")], record_interval=1.0)
    assert res["time"][-1] == 10.0  # 10000 steps: exactly k * h from integer ns
    np.testing.assert_array_equal(res["ramp.y"], res["time"])


def test_stop_when_ends_the_run_after_the_first_matching_step(fmus):
    system = build_system("ramp", [Component("ramp", fmus["ramp"])], [], H, 1.0)
    res = simulate(system, record=[("ramp", "steps")], stop_when=("ramp", "steps", 7))
    assert res["time"][-1] == pytest.approx(7 * H, abs=1e-15)
    assert res["ramp.steps"][-1] == 7 and len(res) == 8
    sparse = simulate(
        system, record=[("ramp", "steps")], record_interval=5 * H, stop_when=("ramp", "steps", 7)
    )
    np.testing.assert_array_equal(sparse["ramp.steps"], [0, 5, 7])  # final state kept


def test_one_get_call_per_fmu_and_type_reads_connected_recorded_and_watched(fmus, monkeypatch):
    """Per step each FMU gets its connected, recorded and stop_when outputs of one type in
    one fmi2Get call, and the recorded values are those of separate reads. (Counting calls by
    patching Slave.bare is on purpose: the number of FMI calls is a speed property.)"""
    from orchestrator.cosim import execution as ex_module

    calls = []
    bare = ex_module.Slave.bare

    def counting(self, function):
        f = bare(self, function)
        if not function.startswith("fmi2Get"):
            return f
        return lambda *args: calls.append((self.name, function)) or f(*args)

    system = build_system(
        "chain",
        [
            Component("ramp", fmus["ramp"], {"slope": 3.0}),
            Component("gain", fmus["gain"], {"k": 2.0}),
            Component("integ", fmus["integrator"]),
        ],
        [
            Connection(("ramp", "y"), ("gain", "u")),
            Connection(("ramp", "steps"), ("gain", "n_in")),
            Connection(("gain", "y"), ("integ", "u")),
        ],
        H,
        0.5,
    )
    record = [("ramp", "y"), ("gain", "y"), ("gain", "n_out"), ("integ", "x")]
    reference = simulate(system, record=record)
    monkeypatch.setattr(ex_module.Slave, "bare", counting)
    execution = Execution(system, recorder=Recorder(record))
    execution.initialize()
    calls.clear()
    execution.step(10, stop_when=("gain", "n_out", 10**6))
    # ramp: Real y, Integer steps; gain: Real y, Integer n_out (recorded and watched); integ: Real x
    assert len(calls) == 10 * 5
    assert sorted(set(calls)) == [
        ("gain", "fmi2GetInteger"),
        ("gain", "fmi2GetReal"),
        ("integ", "fmi2GetReal"),
        ("ramp", "fmi2GetInteger"),
        ("ramp", "fmi2GetReal"),
    ]
    execution.step(5, stop_when=("gain", "n_out", 13))  # stops after step 13
    execution.terminate()
    res = execution.result()
    assert len(res) == 14
    for name in res.dtype.names:
        np.testing.assert_array_equal(res[name], reference[name][:14])


def test_unknown_recorded_variable_is_refused_before_instantiation(fmus):
    with pytest.raises(InputError, match="component 'integ' has no variable 'nope'"):
        Execution(loop_system(fmus), recorder=Recorder([("integ", "nope")]))


def test_sigint_is_deferred_to_a_step_boundary_and_unwinds_cleanly(fmus, tmp_path):
    import os
    import signal
    import threading

    from orchestrator.cosim.signals import Terminated, signals_as_exceptions

    path = tmp_path / "signalled.csv"
    execution = Execution(
        loop_system(fmus, stop=1000.0), recorder=Recorder([("integ", "x")], 0.1, path)
    )
    execution.initialize()
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    with signals_as_exceptions():
        timer.start()
        with pytest.raises(Terminated):
            execution.run_until(1000.0)
    timer.join()
    assert 0.0 < execution.time < 1000.0 and execution.state == "failed"
    assert all(s.component is None for s in execution.slaves.values())
    rows = read_csv(path)
    assert len(rows) == execution.k // 10 + 1  # every row up to the interruption is on disk


def test_repeated_runs_keep_the_host_sys_path_first_and_do_not_grow_it(fmus):
    import sys

    before = list(sys.path)
    simulate(loop_system(fmus, stop=0.01))
    after_first = list(sys.path)
    for _ in range(2):
        simulate(loop_system(fmus, stop=0.01))
    assert sys.path == after_first  # no growth per run
    assert sys.path[: len(before)] == before  # what was there stays first
    assert all(p.endswith("resources") for p in sys.path[len(before) :])
