"""A process that ran one of these FMUs exits without touching freed memory (fmus.exit_guard):
pythonfmu 0.7.0's library destructor releases its interpreter state a second time after the
C++ static destructors freed it, which now and then aborted finished runs in CI."""

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind")
@pytest.mark.slow
def test_exit_after_an_fmu_run_reads_no_freed_memory(built_fmus, tmp_path):
    script = textwrap.dedent(f"""
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        path = {str(built_fmus["PowerBalanceEncoders"])!r}  # the cheapest start: no tables
        md = read_model_description(path)
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName="exit",
                        modelIdentifier=md.coSimulation.modelIdentifier)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.terminate()
        fmu.freeInstance()
        print("ran")
    """)
    run = subprocess.run(
        ["valgrind", "--num-callers=8", "--undef-value-errors=no", sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
        env={"PYTHONMALLOC": "malloc", "PATH": "/usr/bin:/bin"},
    )
    assert run.returncode == 0 and run.stdout.strip() == "ran", run.stderr[-3000:]
    freed = [block for block in run.stderr.split("\n==") if "finalizePythonInterpreter" in block]
    assert not freed, "\n".join(freed)


def test_the_guard_is_registered_once_per_fmu_binary(built_fmus):
    from fmus import exit_guard
    from orchestrator.cosim.execution import Slave
    from orchestrator.cosim.system import read_fmu_info

    for name in ("PowerBalanceBalancer", "PowerBalanceEncoders"):
        info, problems = read_fmu_info(built_fmus[name])
        assert not problems
        # exit_guard._guarded (private): what the guard does shows only at process exit, under
        # valgrind (test_exit_after_an_fmu_run_reads_no_freed_memory); here: that it is registered once
        before = set(exit_guard._guarded)
        slaves = [Slave(f"{name}-{k}", info) for k in range(2)]
        for s in slaves:
            s.instantiate(0.0, 1.0)
        binary = str(Path(slaves[0].fmu.dll._name).resolve())
        assert binary in exit_guard._guarded  # the library the host loaded
        assert len(exit_guard._guarded - before) <= 1  # two instances, one registration
        for s in slaves:
            s.release()


def test_the_master_guards_any_python_fmu_it_loads(tmp_path):
    """Also a pythonfmu FMU that is not built on fmus.adapter (the tests' toy FMUs)."""
    from fmus import exit_guard
    from orchestrator.cosim.execution import Slave
    from orchestrator.cosim.system import read_fmu_info
    from tests.fmus_master import build_test_fmus

    built = build_test_fmus(tmp_path)
    info, problems = read_fmu_info(built["gain"])
    assert not problems
    slave = Slave("gain", info)
    binary = str(Path(slave.fmu.dll._name).resolve())
    assert binary in exit_guard._guarded
