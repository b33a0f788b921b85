"""The three FMUs connected in libcosim (a second, independent master) equal a hand-written
fmpy Jacobi loop at the same step, value for value."""

import numpy as np
import pytest
from fmpy import read_model_description

from fmus.ports import ANGLE_SPEED_PORTS, event_ports
from tests.fmu_helpers import Slave, names

pytestmark = pytest.mark.slow  # every test here takes over a second

H_NS = 2_000_000
N_STEPS = 420  # 0.84 s: one measurement and one update of u at settle 0, average 1
PARAMETERS = {"balancer": {"settle_cycles": 0, "average_cycles": 1, "n_iterations": 1, "mu": 0.5}}
RECORD = {
    "plant": ["flywheel_speed", "generator_angle", "E_true[3]", "mean_power"],
    "encoders": ["fw_t[1]", "gen_t[2]"],
    "balancer": names("u", 7) + names("E", 7),
}
RECORD_INT = {"encoders": ["fw_n", "gen_n"], "balancer": ["iteration", "state"]}


def connections():
    """(from component, output) -> (to component, input), per FMI type."""
    shaft = [(("plant", n), ("encoders", n)) for n, _, _ in ANGLE_SPEED_PORTS]
    events = [(("encoders", p.name), ("balancer", p.name)) for p in event_ports(8, "input")]
    injections = [(("balancer", n), ("plant", n)) for n in names("u", 7)]
    real = (
        shaft
        + injections
        + [c for c, p in zip(events, event_ports(8, "input")) if p.type == "Real"]
    )
    integer = [c for c, p in zip(events, event_ports(8, "input")) if p.type == "Integer"]
    return real, integer


@pytest.fixture(scope="module")
def paths(built_fmus):
    return {
        "plant": built_fmus["PowerBalancePlant"],
        "encoders": built_fmus["PowerBalanceEncoders"],
        "balancer": built_fmus["PowerBalanceBalancer"],
    }


def fmpy_jacobi(paths):
    """Every FMU steps from the outputs of the previous communication point (libcosim's
    fixed-step algorithm); inputs are transferred once in initialisation mode."""
    slaves = {n: Slave(p, n) for n, p in paths.items()}
    real, integer = connections()
    for name, s in slaves.items():
        s.fmu.setupExperiment(startTime=0.0)
        s.set_values(PARAMETERS.get(name, {}))
        s.fmu.enterInitializationMode()

    def transfer():
        values = {}
        for (src, out), dst in real:
            values[dst] = slaves[src].real([out])[0]
        for (src, out), dst in integer:
            values[dst] = slaves[src].integer([out])[0]
        for (dst, inp), v in values.items():
            slaves[dst].set_values({inp: v})

    transfer()
    for s in slaves.values():
        s.fmu.exitInitializationMode()
    rows = []
    for k in range(N_STEPS):
        t = k * H_NS / 1e9
        for s in slaves.values():
            s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H_NS / 1e9)
        transfer()
        rows.append(record(lambda c, n: slaves[c].real(n), lambda c, n: slaves[c].integer(n)))
    for s in slaves.values():
        s.free()
    return np.array(rows)


def record(get_real, get_int):
    row = []
    for c, n in RECORD.items():
        row += list(get_real(c, n))
    for c, n in RECORD_INT.items():
        row += list(get_int(c, n))
    return row


def libcosim_run(paths):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    vr = {
        n: {v.name: v.valueReference for v in read_model_description(str(p)).modelVariables}
        for n, p in paths.items()
    }
    ex = CosimExecution.from_step_size(step_size=H_NS)
    idx = {
        n: ex.add_local_slave(CosimLocalSlave(fmu_path=str(p), instance_name=n))
        for n, p in paths.items()
    }
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    for name, params in PARAMETERS.items():
        for p, v in params.items():
            (ex.real_initial_value if isinstance(v, float) else ex.integer_initial_value)(
                idx[name], vr[name][p], v
            )
    real, integer = connections()
    for (src, out), (dst, inp) in real:
        assert ex.connect_real_variables(idx[src], vr[src][out], idx[dst], vr[dst][inp]) == 0
    # libcosimpy 0.0.6: connect_integer_variables calls a misnamed attribute; call the wrapper it set up
    connect_int = ex._CosimExecution__connect_int_variables
    for (src, out), (dst, inp) in integer:
        assert (
            connect_int(ex._CosimExecution__ptr, idx[src], vr[src][out], idx[dst], vr[dst][inp])
            == 0
        )
    rows = []
    for _ in range(N_STEPS):
        assert ex.step(), ex.status()
        rows.append(
            record(
                lambda c, n: observer.last_real_values(idx[c], [vr[c][x] for x in n]),
                lambda c, n: observer.last_integer_values(idx[c], [vr[c][x] for x in n]),
            )
        )
    return np.array(rows)


def test_libcosim_equals_the_fmpy_jacobi_loop(paths):
    ours = fmpy_jacobi(paths)
    theirs = libcosim_run(paths)
    assert ours.shape == theirs.shape == (N_STEPS, 4 + 2 + 14 + 4)
    np.testing.assert_array_equal(theirs, ours)
    state = ours[:, -1]
    assert state[-1] == 3 and set(state) == {0, 1, 2, 3}  # the balancer measured, updated, done
    u = ours[:, 6:13]
    assert not np.array_equal(u[0], u[-1])  # and the plant got a new u
