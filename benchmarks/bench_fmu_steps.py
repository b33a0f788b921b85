"""Python time per communication step inside each FMU during the default co-simulation.

    python benchmarks/bench_fmu_steps.py [--seconds 120] [--save out.npz] [--compare out.npz]

Runs the default case (the three FMUs of fmus/build.py, Gauss-Seidel, 4 ms step, as in
benchmarks/bench_master.py) until the balancer is done (at most --seconds of simulated
time) with the adapters' do_step,
get_real, set_real, get_integer and set_integer wrapped in time.perf_counter
accumulators per FMU class (on the FMUs' own bundled adapter module, imported here from
the plant FMU's resources before the FMUs load: the three share it), and
prints the mean time per step of each, initialisation excluded, less the wrapper's own
cost (measured on an empty method; printed, add it back per call to compare with
figures taken without that correction). This is the FMUs' own work that every master
pays, not the master's overhead; a shared machine's load adds to it (run it twice).

--save writes every recorded output of the run (balancer E, u, state and all encoder
slots) to an .npz; --compare checks a later run against such a file bit for bit.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fmus.adapter as adapter  # replaced in main by the FMUs' bundled copy
import orchestrator.pythonfmu_host  # noqa: F401  (the pythonfmu hook, as in a run)
from fmus.build import build_fmus
from fmus.ports import CHANNELS, DEFAULT_SLOTS, slot_count, slot_times
from models.closed_loop import (
    DEFAULT_GAIN_STD,
    DEFAULT_SEED,
    DEFAULT_STEP_S,
    DEFAULT_TIMER_HZ,
    default_plant,
    injector_errors,
)
from models.plant import nominal_injection_and_gain
from orchestrator.cosim.execution import simulate
from orchestrator.cosim.ssp import read_ssp
from orchestrator.default_system import write_default_ssp

METHODS = ("do_step", "get_real", "set_real", "get_integer", "set_integer")


def bundled_adapter(fmu: Path, folder: Path):
    """The FMU's own fmus.adapter module (powerbalance_<key>.fmus.adapter), imported from
    its extracted resources; the FMUs of that build loaded later in this process use it."""
    import importlib
    import zipfile

    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
        module = z.read("resources/slavemodule.txt").decode()
    package = "powerbalance_" + module.rpartition("_")[2]
    sys.path.insert(0, str(folder / "resources"))
    return importlib.import_module(f"{package}.fmus.adapter")


def instrument(totals, counts):
    """Wrap the Adapter methods with accumulators keyed (class name, method); only calls
    on initialised instances count."""
    for name in METHODS:
        original = getattr(adapter.Adapter, name)

        def timed(self, *args, _original=original, _name=name):
            if not self._initialised:
                return _original(self, *args)
            t0 = time.perf_counter()
            try:
                return _original(self, *args)
            finally:
                key = (type(self).__name__, _name)
                totals[key] += time.perf_counter() - t0
                counts[key] += 1

        setattr(adapter.Adapter, name, timed)


def wrapper_cost(reps: int = 200000) -> float:
    """Time [s] the accumulator adds to one call: an empty method wrapped the same way."""

    class Empty:
        _initialised = True

        def do_step(self, *args):
            return None

    totals, counts = defaultdict(float), defaultdict(int)
    saved = {m: getattr(adapter.Adapter, m) for m in METHODS}
    adapter.Adapter.do_step = Empty.do_step
    try:
        instrument(totals, counts)
        timed, empty = adapter.Adapter.do_step, Empty()
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(reps):
                timed(empty)
            t1 = time.perf_counter()
            for _ in range(reps):
                Empty.do_step(empty)
            best = min(best, (2 * (t1 - t0) - (time.perf_counter() - t0)) / reps)
    finally:
        for m, f in saved.items():
            setattr(adapter.Adapter, m, f)
    return best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--seconds",
        type=float,
        default=120.0,
        help="simulated time [s] at most (the run stops when the balancer is done)",
    )
    parser.add_argument("--save", help=".npz to write the recorded outputs to")
    parser.add_argument("--compare", help=".npz of an earlier run to compare bit for bit")
    args = parser.parse_args(argv)
    h = DEFAULT_STEP_S
    plant = default_plant()
    engine, n = plant.engine, plant.engine.n_cyl
    a = nominal_injection_and_gain(engine, plant.tables)[1]
    gains = injector_errors(n, DEFAULT_SEED, DEFAULT_GAIN_STD)
    params = {
        "plant": {f"injector_gain[{i}]": float(g) for i, g in enumerate(gains, 1)},
        "encoders": {"timer_hz": DEFAULT_TIMER_HZ},
        "balancer": {"n_iterations": 4, "a": a},
    }
    record = (
        [("balancer", f"E[{i}]") for i in range(1, n + 1)]
        + [("balancer", f"u[{i}]") for i in range(1, n + 1)]
        + [("balancer", "state")]
        + [("encoders", slot_count(ch)) for ch in CHANNELS]
        + [("encoders", name) for ch in CHANNELS for name in slot_times(ch, DEFAULT_SLOTS)]
    )
    totals, counts = defaultdict(float), defaultdict(int)
    with tempfile.TemporaryDirectory() as tmp:
        built = build_fmus(Path(tmp) / "fmus")
        fmus = {
            "plant": built["PowerBalancePlant"],
            "encoders": built["PowerBalanceEncoders"],
            "balancer": built["PowerBalanceBalancer"],
        }
        ssp = write_default_ssp(Path(tmp) / "gs.ssp", fmus, args.seconds, params, h)
        global adapter
        adapter = bundled_adapter(fmus["plant"], Path(tmp) / "bundled")
        overhead = wrapper_cost()
        instrument(totals, counts)
        t0, c0 = time.perf_counter(), time.thread_time()
        result = simulate(
            read_ssp(ssp), "gauss-seidel", record=record, stop_when=("balancer", "state", 3)
        )
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    steps = counts[("PowerBalancePlant", "do_step")]
    for key in totals:
        totals[key] -= counts[key] * overhead
    print(
        f"default case, Gauss-Seidel, h = {h * 1e3:g} ms, {steps} steps, {wall:.1f} s wall, "
        f"{cpu:.1f} s CPU; time inside the FMUs' Python methods (less {overhead * 1e6:.2f} us "
        "of timing per call):"
    )
    print(f"{'FMU':<24}" + "".join(f"{m:>12}" for m in METHODS) + f"{'get/set':>10}  [us/step]")
    for fmu in ("PowerBalancePlant", "PowerBalanceEncoders", "PowerBalanceBalancer"):
        per = [totals[(fmu, m)] / steps * 1e6 for m in METHODS]
        print(f"{fmu:<24}" + "".join(f"{x:12.1f}" for x in per) + f"{sum(per[1:]):10.1f}")
    if args.save:
        np.savez(args.save, **{c: result[c] for c in result.dtype.names})
    if args.compare:
        with np.load(args.compare) as ref:
            bad = [c for c in result.dtype.names if not np.array_equal(result[c], ref[c])]
        print("outputs bit-identical to", args.compare if not bad else f"DIFFER in {bad[:5]}")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
