"""Per-step cost of instantiating the FMUs with logging on (orchestrator.cosim.execution does, so
that a Python FMU's exception text reaches the error message) against logging off.

The project's three FMUs in the fmpy master (Gauss-Seidel, default step), stepped side by
side in one process, alternating, best and median of several repetitions.

    python benchmarks/bench_fmu_logging.py [--steps 1500] [--repeats 5]
"""

import argparse
import statistics
import time

import fmpy.fmi2

import orchestrator.cosim.execution as execution
import orchestrator.pythonfmu_host  # noqa: F401  (the pythonfmu hook, as in a run)
from fmus.build import build_fmus
from orchestrator.cosim.execution import Execution
from orchestrator.default_system import default_system

_instantiate = fmpy.fmi2.FMU2Slave.instantiate


def per_step_us(system, steps: int, logging_on: bool) -> float:
    def instantiate(self, visible=False, callbacks=None, loggingOn=False):
        return _instantiate(self, visible=visible, callbacks=callbacks, loggingOn=logging_on)

    execution.FMU2Slave.instantiate = instantiate
    try:
        ex = Execution(system)
        ex.initialize()
        start = time.perf_counter()
        ex.step(steps)
        elapsed = time.perf_counter() - start
        ex.terminate()
    finally:
        execution.FMU2Slave.instantiate = _instantiate
    return 1e6 * elapsed / steps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    built = build_fmus(None)
    fmus = {
        "plant": built["PowerBalancePlant"],
        "encoders": built["PowerBalanceEncoders"],
        "balancer": built["PowerBalanceBalancer"],
    }
    system = default_system(fmus, 10.0, {"balancer": {"a": 1.0e6}})
    times = {False: [], True: []}
    for _ in range(args.repeats):
        for on in (False, True):
            times[on].append(per_step_us(system, args.steps, on))
    for on in (False, True):
        print(
            f"logging {'on ' if on else 'off'}: best {min(times[on]):7.1f} us/step, "
            f"median {statistics.median(times[on]):7.1f} us/step"
        )
    print(f"on / off (best): {min(times[True]) / min(times[False]):.3f}")


if __name__ == "__main__":
    main()
