"""Co-simulation faults: an FMU that discards, raises (fmi2Fatal) or produces NaN stops the
run with a message naming the FMU, the call and the time; every FMU is terminated and
freed; the rows recorded so far are on disk. SIGINT and SIGTERM: the same, exit 130/143."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from orchestrator.cosim.execution import Execution, FMUCallError
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.system import Component, Connection, build_system
from tests.fmus_faulty import MODES, build_faulty_fmu
from tests.fmus_master import build_test_fmus

H, FAIL_AT = 0.01, 0.05
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus_faulty")
    built = build_test_fmus(dest)
    built["faulty"] = build_faulty_fmu(dest)
    return built


def faulty_system(fmus, mode, trace, fail_at=FAIL_AT):
    """faulty.y -> gain -> integ: the faulty FMU first in the Gauss-Seidel order."""
    comps = [
        Component(
            "faulty", fmus["faulty"], {"mode": MODES[mode], "fail_at": fail_at, "trace": str(trace)}
        ),
        Component("gain", fmus["gain"], {"k": 2.0}),
        Component("integ", fmus["integrator"]),
    ]
    cons = [Connection(("faulty", "y"), ("gain", "u")), Connection(("gain", "y"), ("integ", "u"))]
    return build_system(f"faulty-{mode}", comps, cons, H, 1.0)


@pytest.mark.parametrize(
    "mode, call, status",
    [
        ("raise", "fmi2DoStep(h = 0.01 s)", "Fatal"),
        ("raise_in_get", "fmi2GetReal", "Fatal"),
        ("nan", "fmi2GetReal", "NaN"),
    ],
)
def test_fault_stops_the_run_frees_every_fmu_and_keeps_the_rows(fmus, tmp_path, mode, call, status):
    trace, csv = tmp_path / "trace.txt", tmp_path / "partial.csv"
    execution = Execution(
        faulty_system(fmus, mode, trace),
        recorder=Recorder([("faulty", "y"), ("integ", "x")], None, csv),
    )
    execution.initialize()
    with pytest.raises(FMUCallError) as info:
        execution.run_until(1.0)
    err = info.value
    assert (err.component, err.call, err.status) == ("faulty", call, status)
    assert f"faulty: {call} returned {status} at simulated time t = {FAIL_AT:g} s" in str(err)
    if mode == "nan":
        assert "output 'y' = nan after the step to t = 0.06 s" in str(err)
    if status == "Fatal":  # the FMU's exception text, logged by pythonfmu
        where = "do_step" if mode == "raise" else "get_real"
        assert "FMU log: Fatal py exception encountered:" in str(err)
        assert f"RuntimeError('injected fault in {where}" in str(err)
    # rows up to the last good communication point, in memory and on disk, identical
    np.testing.assert_allclose(err.result["time"], np.arange(6) * H, atol=1e-15)
    np.testing.assert_allclose(err.result["faulty.y"], np.arange(6) * H, rtol=1e-12)
    back = read_csv(csv)
    for name in err.result.dtype.names:
        np.testing.assert_array_equal(back[name], err.result[name])
    assert np.all(np.isfinite(back["faulty.y"]))  # the NaN row is not recorded
    # FMI 2.0: no call to an FMU after it returned fmi2Fatal, not even fmi2Terminate
    assert trace.read_text().split() == ["exit_initialization_mode"] + (
        [] if status == "Fatal" else ["terminate"]
    )
    assert execution.state == "failed"
    assert all(s.component is None for s in execution.slaves.values())


def test_discard_with_termination_request_is_a_clean_end(fmus, tmp_path):
    """pythonfmu's Discard carries fmi2Terminated: the run ends at the last good point, every
    FMU is terminated and freed normally (as fmpy does; an FMUCallError before issue 18)."""
    trace, csv = tmp_path / "trace.txt", tmp_path / "partial.csv"
    execution = Execution(
        faulty_system(fmus, "discard", trace), recorder=Recorder([("faulty", "y")], None, csv)
    )
    execution.initialize()
    execution.run_until(1.0)
    execution.terminate()
    assert execution.ended_by == "faulty"
    np.testing.assert_allclose(execution.result()["time"], np.arange(6) * H, atol=1e-15)
    np.testing.assert_array_equal(read_csv(csv)["faulty.y"], execution.result()["faulty.y"])
    assert trace.read_text().split() == ["exit_initialization_mode", "terminate"]


@pytest.mark.parametrize("mode", ["raise"])
def test_an_fmu_that_returned_fatal_is_neither_terminated_nor_freed(fmus, tmp_path, mode, caplog):
    """After fmi2Fatal the FMU gets no further call (FMI 2.0); the others are terminated and
    freed as after any other failure, and the message and the log say so."""
    trace = tmp_path / "trace.txt"
    execution = Execution(faulty_system(fmus, mode, trace))
    execution.initialize()
    freed = []
    for name, slave in execution.slaves.items():
        free = slave.fmu.freeInstance
        slave.fmu.freeInstance = lambda name=name, free=free: (freed.append(name), free())
    with pytest.raises(FMUCallError) as info:
        execution.run_until(1.0)
    note = "not terminated or freed (FMI 2.0: no call to an FMU after fmi2Fatal)"
    if mode == "raise":
        assert note in str(info.value)
        assert freed == ["gain", "integ"]
        assert trace.read_text().split() == ["exit_initialization_mode"]
        assert "faulty: returned fmi2Fatal; not terminated or freed" in caplog.text
    else:
        assert note not in str(info.value)
        assert freed == ["faulty", "gain", "integ"]
        assert trace.read_text().split() == ["exit_initialization_mode", "terminate"]


def test_fault_during_initialisation_frees_the_fmus_already_instantiated(fmus, tmp_path):
    trace = tmp_path / "trace.txt"
    execution = Execution(faulty_system(fmus, "raise_in_get", trace, fail_at=-1.0))
    # get_real fails only after a failing step; at t = 0 initialisation goes through
    execution.initialize()
    with pytest.raises(
        FMUCallError,
        match=r"faulty: fmi2GetReal returned Fatal at simulated "
        r"time t = 0 s",
    ):
        execution.step()
    assert all(s.component is None for s in execution.slaves.values())


def _start_driver(fmus, tmp_path):
    csv, trace = tmp_path / "run.csv", tmp_path / "trace.txt"
    fmu_dir = Path(fmus["faulty"]).parent
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.fmus_faulty.driver", str(fmu_dir), str(csv), str(trace)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "running"
    deadline = time.monotonic() + 30
    while not csv.exists() or len(csv.read_text().splitlines()) < 20:
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    return proc, csv, trace


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_terminates_fmus_keeps_results_and_sets_exit_status(fmus, tmp_path, signum, status):
    proc, csv, trace = _start_driver(fmus, tmp_path)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == status, err
    assert "Traceback" not in err and "interrupted at t =" in err
    res = read_csv(csv)  # readable, every row complete
    assert len(res) >= 20
    np.testing.assert_allclose(res["time"], np.arange(len(res)) * H, atol=1e-9)
    np.testing.assert_allclose(res["slow.y"], res["time"], rtol=1e-9, atol=1e-12)
    assert trace.read_text().split() == ["exit_initialization_mode", "terminate"]


# ---------------------------------------------------------------- `powerbalance run`

SHORT = "[controller]\niterations = 1\nsettle_cycles = 1\naverage_cycles = 2\n"
LONG = "[controller]\niterations = 4\nsettle_cycles = 5\naverage_cycles = 20\n"


def _powerbalance(args, tmp_path_factory, stderr):
    """Start `powerbalance run ARGS` with its stderr (the progress bar) into the file `stderr`."""
    cache = (
        tmp_path_factory.getbasetemp() / "fmu-cache"
    )  # shared with the built_fmus fixture (tests/conftest.py)
    with open(stderr, "w") as err:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "orchestrator.cli",
                "run",
                *map(str, args),
                "--no-figures",
                "--fmu-cache",
                str(cache),
            ],
            cwd=ROOT,
            text=True,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )


def _wait_for(proc, stderr, text, timeout=120):
    """Wait until `text` appears in the file `stderr`."""
    deadline = time.monotonic() + timeout
    while text not in stderr.read_text():
        assert proc.poll() is None and time.monotonic() < deadline, stderr.read_text()
        time.sleep(0.05)


@pytest.mark.slow
def test_interrupted_runs_keep_the_previous_results_and_write_their_rows(
    tmp_path, tmp_path_factory
):
    out = tmp_path / "results"
    (tmp_path / "short.toml").write_text(SHORT)
    (tmp_path / "long.toml").write_text(LONG)
    log = tmp_path / "stderr.txt"
    first = _powerbalance([tmp_path / "short.toml", "--out", out, "--quiet"], tmp_path_factory, log)
    assert first.wait(timeout=300) == 0, log.read_text()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"summary.json", "timeseries.csv", "system.ssp"} <= set(before)

    for signum, status in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        second = _powerbalance([tmp_path / "long.toml", "--out", out], tmp_path_factory, log)
        _wait_for(second, log, "measuring")  # stepping, past initialisation
        second.send_signal(signum)
        assert second.wait(timeout=60) == status, log.read_text()
        err = log.read_text()
        assert "Traceback" not in err
        assert f"interrupted (received {signal.Signals(signum).name})" in err
        failure = json.loads((out / "failure.json").read_text())
        assert failure["kind"] == "interrupted" and failure["exit_status"] == status
        partial = read_csv(out / "timeseries.partial.csv")
        assert len(partial) == failure["rows"] > 100
        assert np.all(np.diff(partial["time"]) > 0) and "balancer.u[7]" in partial.dtype.names
        for name, data in before.items():  # the first run's files intact
            assert (out / name).read_bytes() == data, name
        assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]

    third = _powerbalance([tmp_path / "short.toml", "--out", out, "--quiet"], tmp_path_factory, log)
    assert third.wait(timeout=300) == 0, log.read_text()
    assert not (out / "failure.json").exists() and not (out / "timeseries.partial.csv").exists()


@pytest.mark.slow
def test_second_signal_stops_an_fmu_that_does_not_return_from_its_step(fmus, tmp_path):
    """The first SIGTERM waits for the end of the step; an FMU sleeping 60 s in do_step is
    stopped by the second one, still with exit 143, the FMUs freed and the rows kept."""
    csv, trace = tmp_path / "run.csv", tmp_path / "trace.txt"
    script = (
        f"import sys; from tests.fmus_faulty.driver import main; "
        f"sys.exit(main({str(Path(fmus['faulty']).parent)!r}, {str(csv)!r}, "
        f"{str(trace)!r}, sleep_s=60.0, cli=True))"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "running"
    time.sleep(1.0)  # inside the first do_step
    proc.send_signal(signal.SIGTERM)
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=1.0)  # deferred: the step goes on
    start = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - start < 10
    assert proc.returncode == 143, err
    assert "interrupted (received SIGTERM)" in err and "slow: fmi2DoStep" in err
    assert "Traceback" not in err
    assert read_csv(csv)["time"].tolist() == [0.0]  # the initial row, on disk
    assert trace.read_text().split() == ["exit_initialization_mode"]  # Fatal: not terminated


@pytest.mark.slow
def test_fmu_error_during_powerbalance_run_writes_failure_and_rows(
    tmp_path, tmp_path_factory, monkeypatch, capsys
):
    """The plant FMU fails at t = 0.5 s (an Error status, injected at the master's call):
    exit 1 with the FMU, call and time; failure.json and the rows up to 0.5 s on disk."""
    from orchestrator.cli import main
    from orchestrator.cosim import execution

    original = execution.Slave.do_step

    def failing(self, t, h):
        if self.name == "plant" and t >= 0.5 - 1e-9:
            self.time = t
            raise execution.FMUCallError(self.name, f"fmi2DoStep(h = {h:.9g} s)", t, "Error")
        original(self, t, h)

    monkeypatch.setattr(execution.Slave, "do_step", failing)
    (tmp_path / "short.toml").write_text(SHORT)
    out = tmp_path / "out"
    cache = tmp_path_factory.getbasetemp() / "fmu-cache"
    assert (
        main(
            [
                "run",
                str(tmp_path / "short.toml"),
                "--out",
                str(out),
                "--quiet",
                "--no-figures",
                "--fmu-cache",
                str(cache),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    from orchestrator.scenario import CosimSection

    h = CosimSection().step_s  # the default step
    assert (
        f"simulation failed: plant: fmi2DoStep(h = {h:g} s) returned Error at simulated "
        "time t = 0.5 s"
        in err
        and "Traceback" not in err
    )
    failure = json.loads((out / "failure.json").read_text())
    assert (failure["kind"], failure["component"], failure["status"]) == (
        "failed",
        "plant",
        "Error",
    )
    assert failure["time_s"] == pytest.approx(0.5)
    rows = read_csv(out / "timeseries.partial.csv")
    assert len(rows) == failure["rows"] == round(0.5 / h) + 1  # t = 0 .. 0.5 s every step
    assert rows["time"][-1] == pytest.approx(0.5) and not (out / "summary.json").exists()
