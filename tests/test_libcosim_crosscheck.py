"""The same SSP file in this master (Jacobi) and in libcosim gives the same results."""

import numpy as np
import pytest

from orchestrator.cosim.execution import simulate
from orchestrator.cosim.libcosim import run_libcosim, ssd_path
from orchestrator.cosim.ssp import read_ssp, write_ssp
from orchestrator.cosim.system import Component, Connection, build_system
from tests.fmus_master import build_test_fmus


@pytest.fixture(scope="module")
def loop_ssp(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("crosscheck")
    fmus = build_test_fmus(tmp)
    comps = [
        Component("integ", fmus["integrator"], {"x0": 1.0}),
        Component("gain", fmus["gain"], {"k": -2.0}),
        Component("ramp", fmus["ramp"], {"slope": 0.5}),
    ]
    cons = [
        Connection(("integ", "x"), ("gain", "u")),
        Connection(("gain", "y"), ("integ", "u"), 0.75, 0.1),
        Connection(("ramp", "steps"), ("gain", "n_in")),
    ]
    return write_ssp(build_system("loop", comps, cons, 0.002, 0.5), tmp / "loop.ssp")


def test_small_system_equal_in_both_masters(loop_ssp):
    record = [("integ", "x"), ("gain", "y"), ("gain", "n_out")]
    ours = simulate(read_ssp(loop_ssp), "jacobi", record=record, record_interval=0.01)
    theirs = run_libcosim(loop_ssp, record=record, record_interval=0.01)
    assert ours.dtype == theirs.dtype and len(ours) == 51
    np.testing.assert_array_equal(ours["time"], theirs["time"])
    for name in ("integ.x", "gain.y", "gain.n_out"):
        np.testing.assert_allclose(ours[name], theirs[name], rtol=1e-12, atol=0)
    assert theirs["gain.n_out"][-1] == 249  # Jacobi: the count one step late


def test_libcosim_takes_the_step_from_the_annotation(loop_ssp):
    from libcosimpy.CosimExecution import CosimExecution

    execution = CosimExecution.from_ssp_file(str(ssd_path(loop_ssp)))
    execution.step(3)
    assert execution.status().current_time == 3 * 2_000_000  # ns


@pytest.mark.slow
def test_default_system_equal_in_both_masters(tmp_path):
    """Plant, encoders and balancer (issue 5 FMUs), Jacobi, default step: balancer injections and
    work estimates equal within 1e-9 relative through two balancing updates."""
    from fmus.build import build_fmus
    from orchestrator.default_system import write_default_ssp

    built = build_fmus(tmp_path / "fmus")
    fmus = {
        "plant": built["PowerBalancePlant"],
        "encoders": built["PowerBalanceEncoders"],
        "balancer": built["PowerBalanceBalancer"],
    }
    gains = [1.04, 0.97, 1.02, 0.98, 1.0, 1.03, 0.96]
    params = {
        "plant": {f"injector_gain[{n}]": g for n, g in enumerate(gains, 1)},
        "balancer": {"settle_cycles": 1, "average_cycles": 3, "n_iterations": 2},
    }
    ssp = write_default_ssp(tmp_path / "default.ssp", fmus, 2.5, params, algorithm="jacobi")
    record = (
        [("balancer", f"u[{n}]") for n in range(1, 8)]
        + [("balancer", f"E[{n}]") for n in range(1, 8)]
        + [("balancer", "iteration")]
    )
    system = read_ssp(ssp)
    assert system.algorithm == "jacobi"
    ours = simulate(system, record=record, record_interval=0.02)
    theirs = run_libcosim(ssp, record=record, record_interval=0.02)
    assert theirs["balancer.iteration"][-1] == 2  # both updates happened in the window
    assert np.ptp(theirs["balancer.u[2]"]) > 1e-5  # the injections moved
    for name in ours.dtype.names:
        np.testing.assert_allclose(ours[name], theirs[name], rtol=1e-9, atol=0, err_msg=name)
