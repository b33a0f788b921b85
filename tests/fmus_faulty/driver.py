"""Run the slow faulty FMU beside the master's test integrator until a signal stops it.

``python -m tests.fmus_faulty.driver FMU_DIR CSV TRACE`` (FMU_DIR holds FtFaulty.fmu and
MtIntegrator.fmu). Signals are handled as the command line handles them
(`orchestrator.cosim.signals`); the exit status is 128 + the signal number.
"""

import sys
from pathlib import Path

import orchestrator.pythonfmu_host  # noqa: F401  (the pythonfmu hook, as in a run)
from orchestrator.cosim.execution import Execution
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.signals import (
    Terminated,
    exit_status,
    interrupted_by,
    signals_as_exceptions,
)
from orchestrator.cosim.system import Component, Connection, build_system
from orchestrator.errors import CosimError


def main(fmu_dir, csv, trace, sleep_s=0.002, cli=False) -> int:
    """Run until a signal; ``cli``: report errors as `orchestrator.cli.main` does."""
    fmu_dir = Path(fmu_dir)
    system = build_system(
        "slow",
        [
            Component(
                "slow", fmu_dir / "FtFaulty.fmu", {"mode": 5, "sleep_s": sleep_s, "trace": trace}
            ),
            Component("integ", fmu_dir / "MtIntegrator.fmu", {"x0": 0.0}),
        ],
        [Connection(("slow", "y"), ("integ", "u"))],
        0.01,
        1e6,
    )
    with signals_as_exceptions():
        execution = Execution(system, recorder=Recorder([("slow", "y"), ("integ", "x")], None, csv))
        try:
            execution.initialize()
            print("running", flush=True)
            execution.run_until(system.stop_time)
        except KeyboardInterrupt as exc:
            print(f"interrupted at t = {execution.time} s: {exc}", file=sys.stderr)
            return exit_status(exc)
        except CosimError as exc:
            if not cli or interrupted_by() is None:
                raise
            error = exc
    signum = interrupted_by()
    print(f"interrupted ({Terminated(signum)}): {error}", file=sys.stderr)
    return exit_status(Terminated(signum))


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
