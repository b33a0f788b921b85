"""The execution's observer hook and stop predicate (orchestrator.cosim.observer): observers
are called once per observed communication point with the right time and values, a stop
predicate ends the run at the right step, and the recorder as an observer gives the same
rows as the recorder of the execution."""

import numpy as np
import pytest

from orchestrator.cosim.execution import Execution, simulate
from orchestrator.cosim.observer import Observer
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.system import Component, Connection, build_system
from tests.fmus_master import build_test_fmus

H = 0.01


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_test_fmus(tmp_path_factory.mktemp("fmus_observers"))


def chain(fmus, stop=0.2):
    """ramp (y = slope t, steps = k) -> gain (y = k u, n_out = n_in) -> integrator."""
    return build_system(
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
        stop,
    )


class Log(Observer):
    """Keeps (time, step, values, ramp.steps, integ.x read undeclared) of every call."""

    variables = (("gain", "n_out"), ("integ", "x"))

    def __init__(self, every=1):
        self.every, self.calls, self.started, self.closed = every, [], 0, 0

    def prepare(self, system):
        return self.every

    def start(self):
        self.started += 1

    def observe(self, view):
        self.calls.append((view.time, view.step, view.values.copy(), view.value("ramp", "steps")))

    def close(self):
        self.closed += 1


def test_observer_is_called_once_per_step_with_the_time_and_values(fmus):
    log = Log()
    res = simulate(chain(fmus), record=[("gain", "n_out"), ("integ", "x")], observers=[log])
    assert log.started == 1 and log.closed == 1
    times, steps, values, ramp_steps = zip(*log.calls)
    assert list(steps) == list(range(21))  # the start and each of the 20 steps, once
    np.testing.assert_array_equal(times, res["time"])
    np.testing.assert_allclose(times, np.arange(21) * H, rtol=0, atol=1e-15)
    assert list(ramp_steps) == list(range(21)) and all(type(n) is int for n in ramp_steps)
    np.testing.assert_array_equal([v[0] for v in values], res["gain.n_out"])
    np.testing.assert_array_equal([v[1] for v in values], res["integ.x"])
    assert res["gain.n_out"][-1] == 20


def test_observer_every_few_steps_still_sees_the_final_state(fmus):
    log = Log(every=3)
    simulate(chain(fmus), observers=[log])  # 20 steps: 0, 3, ..., 18 and the end, 20
    assert [step for _, step, _, _ in log.calls] == [0, 3, 6, 9, 12, 15, 18, 20]


def test_observer_view_is_read_only(fmus):
    class Writer(Log):
        def observe(self, view):
            view.values[0] = 1.0

    with pytest.raises(ValueError, match="read-only"):
        simulate(chain(fmus), observers=[Writer()])


@pytest.mark.parametrize("declared", [True, False])
def test_stop_predicate_ends_the_run_after_the_first_step_it_holds(fmus, declared):
    """A callable stop predicate ends the run at step 7, the final state recorded, with or
    without declaring what it reads (undeclared: read from the FMU)."""

    def stop(view):
        return view.value("gain", "n_out") >= 7 and view.value("integ", "x") > 0.0

    if declared:
        stop.variables = (("gain", "n_out"), ("integ", "x"))
    record = [("gain", "n_out")]
    res = simulate(chain(fmus), record=record, record_interval=5 * H, stop_when=stop)
    assert res["gain.n_out"].tolist() == [0, 5, 7]
    assert res["time"][-1] == pytest.approx(7 * H, abs=1e-15)
    same = simulate(
        chain(fmus), record=record, record_interval=5 * H, stop_when=("gain", "n_out", 7)
    )
    np.testing.assert_array_equal(res, same)


def test_recorder_as_an_observer_gives_the_same_rows(fmus):
    record = [("ramp", "y"), ("gain", "y"), ("gain", "n_out"), ("integ", "x")]
    main = Execution(chain(fmus), recorder=Recorder(record, 2 * H))
    observer = Recorder(record[::-1], 2 * H)
    other = Execution(chain(fmus), observers=[observer])
    for ex in (main, other):
        ex.initialize()
        ex.step(5)
        ex.run_until(0.155, stop_when=("gain", "n_out", 12))
        ex.terminate()
    ours, theirs = main.result(), observer.result()
    assert ours["gain.n_out"].tolist() == [0, 2, 4, 6, 8, 10, 12]  # stopped after step 12
    assert ours["time"].tobytes() == theirs["time"].tobytes()
    for name in ours.dtype.names:
        assert ours[name].tobytes() == theirs[name].tobytes(), name
    own = other.result()  # its own recorder: the time of every step only
    assert own.dtype.names == ("time",) and own["time"].tobytes() == main_times(fmus)


def main_times(fmus):
    return simulate(chain(fmus), stop_when=("gain", "n_out", 12))["time"].tobytes()


def test_an_observer_failing_on_the_final_state_unwinds_the_run(fmus):
    """An exception from an observer, also at the final state after the last step, frees
    every FMU and leaves the rows recorded so far."""

    class Failing(Log):
        def observe(self, view):
            if view.time > 0.1:
                raise RuntimeError("observer failed")

    ex = Execution(chain(fmus), recorder=Recorder([("integ", "x")]), observers=[Failing(1000)])
    ex.initialize()
    with pytest.raises(RuntimeError, match="observer failed"):
        ex.run_until(0.15)  # due only at the start and at the end
    assert ex.state == "failed" and all(s.component is None for s in ex.slaves.values())
    assert len(ex.result()) == 16  # the recorder, called first, has the final row
