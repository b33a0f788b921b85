"""Results of a run: the result objects and the files of a results folder.

A results folder holds ``summary.json`` (the fields below), ``timeseries.csv`` (fmpy's CSV
layout, readable by ``fmpy.util.read_csv``), ``system.ssp`` (the system exactly as it ran)
and the figures. Every file is written under a temporary name and then renamed, so that an
interrupted run never leaves a half-written file behind.

summary.json::

    scenario, master, engine {name, cylinders, firing_order, speed_rpm},
    controller {method, estimate, mu},
    iterations [{k, E_J, E_true_J, u, std_unbalance_J, total_work_J,
                 true_std_unbalance_J, true_spread}, ...]             (k = 0: initial)
    true_std_reduction     1 - std(E_true_J(last)) / std(E_true_J(0)): what the cylinders did
                           (this and the other reductions: null where std(k = 0) = 0)
    true_std_reduction_unsaturated  the same over the cylinders the balancer may move (the
                           saturated ones of `faults` left out; = true_std_reduction without)
    true_spread_worse      true if the balancing left the true spread of the cylinders it may
                           move larger than it started
    true_spread_verdict    that, as a sentence (the last line of `powerbalance run`)
    estimate_std_reduction 1 - std(E_J(last)) / std(E_J(0)): the estimate the balancer equalised
    std_reduction          the same as estimate_std_reduction (kept for older readers)
    orders {order, before_Nm, after_Nm}                                 (below ignition)
    orders_note            how `orders` was obtained, or why it is null

The true fields come from the plant's true indicated work per cylinder (E_true_J: this
project's plant always, a vendor plant when its E_true ports are mapped); without it they
are null. The true spread of iteration k is std(E_true_J - mean) [J] (true_std_unbalance_J)
and that divided by the mean (true_spread [-]). The mission rule: a method is judged by the
true spread, not by its estimate.
    simulated_time_s, wall_time_s, real_time_factor  (simulated / wall: > 1 is faster)
    faults {discarded [{k, start_s, end_s, reason}], saturated_cylinders,
            saturated_from_update, std_unbalance_unsaturated_J,
            true_std_unbalance_unsaturated_J}
                                       (fault scenarios only, orchestrator.run_result.fault_report)
    sensitivity {source, measured ("a" or "A"), scheme, a_J_per_unit, A_J_per_unit,
                 simulated_s, wall_s, ...}  (vendor plants only: the dE/du the balancer used,
                                       orchestrator.plant_sensitivity.PlantSensitivity.summary)
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.balancing import unbalance_std
from orchestrator.cosim.atomic import atomic_write
from orchestrator.errors import CosimError, InputError

SUMMARY = "summary.json"
TIMESERIES = "timeseries.csv"
SYSTEM = "system.ssp"
#: a vendor plant's measured dE/du (orchestrator.plant_sensitivity)
SENSITIVITY = "sensitivity.json"
#: the figures of a run (orchestrator.figures draws them)
FIGURES = ("fig2_work.png", "fig3_orders.png", "fig5_std.png", "work_estimate.png")
SUMMARY_FIELDS = (
    "scenario",
    "engine",
    "controller",
    "master",
    "iterations",
    "std_reduction",
    "orders",
    "simulated_time_s",
    "wall_time_s",
    "real_time_factor",
)
# written since issue 13 (orders_note: 14); optional when reading (older results folders lack them)
TRUE_FIELDS = (
    "true_std_reduction",
    "true_std_reduction_unsaturated",
    "orders_note",
    "true_spread_worse",
    "true_spread_verdict",
    "estimate_std_reduction",
)


@dataclass(frozen=True)
class IterationResult:
    """Measurement k of the balancing loop (k = 0: before the first update).

    E_J : estimated work per cylinder 1..N over the measurement window [J], eq. (4).
    E_true_J : the plant's indicated work per cylinder [J], or None if the plant has none.
    u_s : injection durations per cylinder during the window [s].
    """

    k: int
    E_J: np.ndarray
    E_true_J: np.ndarray | None
    u_s: np.ndarray

    @property
    def std_unbalance_J(self) -> float:
        """Standard deviation of the unbalance E_n - E_bar [J], eqs. (6), (12)."""
        return unbalance_std(self.E_J)

    @property
    def total_work_J(self) -> float:
        """E_tot = N E_bar [J]."""
        return float(np.sum(self.E_J))

    @property
    def true_std_unbalance_J(self) -> float | None:
        """std(E_true,n - mean) of the plant's true work [J] (None without E_true)."""
        return None if self.E_true_J is None else unbalance_std(self.E_true_J)

    @property
    def true_spread(self) -> float | None:
        """The true spread std(E_true,n - mean) / mean [-] (None without E_true)."""
        if self.E_true_J is None:
            return None
        return self.true_std_unbalance_J / float(np.mean(self.E_true_J))


@dataclass(frozen=True)
class OrderMagnitudes:
    """Torque order magnitudes below ignition frequency, first and last measurement [N m]."""

    order: np.ndarray
    before_Nm: np.ndarray
    after_Nm: np.ndarray


@dataclass(frozen=True)
class RunResult:
    """Everything a run produced. `timeseries` is a structured array with `time` first;
    `estimate` what the balancer equalised (models.balancer.BalancerConfig.estimate)."""

    scenario: str
    master: str
    engine_name: str
    firing_order: tuple[int, ...]
    speed_rpm: float
    method: str
    mu: float
    iterations: tuple[IterationResult, ...]
    orders: OrderMagnitudes | None
    simulated_time_s: float
    wall_time_s: float
    timeseries: np.ndarray | None = None
    system_ssp: Path | None = None
    faults: dict | None = None
    estimate: str = "corrected"
    sensitivity: dict | None = None
    orders_note: str | None = None

    @property
    def n_cyl(self) -> int:
        return len(self.firing_order)

    @property
    def std_reduction(self) -> float:
        """1 - std of the last unbalance / std of the initial one (from E_J)."""
        first, last = self.iterations[0].std_unbalance_J, self.iterations[-1].std_unbalance_J
        return float(1.0 - last / first) if first > 0 else float("nan")

    @property
    def true_std_reduction(self) -> float | None:
        """1 - std of the last true unbalance / std of the initial one (from E_true_J);
        None when the plant gives no true work."""
        first, last = self.iterations[0], self.iterations[-1]
        if first.E_true_J is None or last.E_true_J is None:
            return None
        s0 = first.true_std_unbalance_J
        return float(1.0 - last.true_std_unbalance_J / s0) if s0 > 0 else float("nan")

    @property
    def saturated_cylinders(self) -> tuple[int, ...]:
        """Cylinders 1..N the balancer held as saturated at the end (fault scenarios: no
        injection in range brings them back), else ()."""
        return tuple((self.faults or {}).get("saturated_cylinders", ()))

    def _movable(self) -> np.ndarray:
        """Bool (N,): the cylinders the balancer may still move (not saturated)."""
        keep = np.ones(self.n_cyl, dtype=bool)
        keep[[n - 1 for n in self.saturated_cylinders]] = False
        return keep

    def true_spread_movable(self, k: int) -> float | None:
        """True spread std/mean [-] of iteration `k` over the unsaturated cylinders."""
        T = self.iterations[k].E_true_J
        if T is None:
            return None
        T = np.asarray(T)[self._movable()]
        return unbalance_std(T) / float(np.mean(T))

    @property
    def true_std_reduction_unsaturated(self) -> float | None:
        """1 - std(E_true(last)) / std(E_true(0)) over the cylinders the balancer may move
        (without the saturated ones; equal to true_std_reduction when none is saturated);
        None without E_true."""
        first, last = self.iterations[0].E_true_J, self.iterations[-1].E_true_J
        if first is None or last is None:
            return None
        keep = self._movable()
        s0 = unbalance_std(np.asarray(first)[keep])
        s1 = unbalance_std(np.asarray(last)[keep])
        return float(1.0 - s1 / s0) if s0 > 0 else float("nan")

    @property
    def true_spread_worse(self) -> bool | None:
        """True if the balancing left the true spread of the cylinders it may move (the
        unsaturated ones) larger than it started (None without E_true)."""
        r = self.true_std_reduction_unsaturated
        return None if r is None else bool(r < 0)

    def true_spread_verdict(self) -> str:
        """One sentence on what the balancing did to the cylinders (the true spread); with
        saturated cylinders, over the others, which it names."""
        est = f"the estimate's spread fell by {self.std_reduction:.1%}"
        if self.true_std_reduction is None:
            return f"no true cylinder work from the plant: {est} (estimate only)"
        red, where, whose, every = self.true_std_reduction_unsaturated, "", "the", ""
        if self.saturated_cylinders:
            sat = ", ".join(str(n) for n in self.saturated_cylinders)
            where = f"over the {self._movable().sum()} unsaturated cylinders ({sat} saturated) "
            whose = "their"
            every = f"; all {self.n_cyl} cylinders: reduction {self.true_std_reduction:.1%}"
        spread = (
            f"{where}{self.true_spread_movable(0):.2%} -> {self.true_spread_movable(-1):.2%} "
            f"of {whose} mean"
        )
        if self.true_spread_worse:
            return (
                f"WORSE: the balancing left the true cylinder-work spread larger than it "
                f"started ({spread}, {-red:.1%} larger{every}), although {est}"
            )
        return f"true cylinder-work spread {spread} (reduction {red:.1%}{every}); {est}"

    @property
    def real_time_factor(self) -> float:
        """Simulated time / wall time (> 1: faster than real time)."""
        return self.simulated_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def summary(self) -> dict:
        """The content of summary.json."""
        return {
            "scenario": self.scenario,
            "engine": {
                "name": self.engine_name,
                "cylinders": self.n_cyl,
                "firing_order": list(self.firing_order),
                "speed_rpm": self.speed_rpm,
            },
            "controller": {"method": self.method, "estimate": self.estimate, "mu": self.mu},
            "master": self.master,
            "iterations": [
                {
                    "k": it.k,
                    "E_J": _list(it.E_J),
                    "E_true_J": None if it.E_true_J is None else _list(it.E_true_J),
                    "u": _list(it.u_s),
                    "std_unbalance_J": it.std_unbalance_J,
                    "total_work_J": it.total_work_J,
                    "true_std_unbalance_J": it.true_std_unbalance_J,
                    "true_spread": it.true_spread,
                }
                for it in self.iterations
            ],
            "true_std_reduction": _finite_or_none(self.true_std_reduction),
            "true_std_reduction_unsaturated": _finite_or_none(self.true_std_reduction_unsaturated),
            "true_spread_worse": self.true_spread_worse,
            "true_spread_verdict": self.true_spread_verdict(),
            "estimate_std_reduction": _finite_or_none(self.std_reduction),
            "std_reduction": _finite_or_none(self.std_reduction),
            "orders": None
            if self.orders is None
            else {
                "order": _list(self.orders.order),
                "before_Nm": _list(self.orders.before_Nm),
                "after_Nm": _list(self.orders.after_Nm),
            },
            "orders_note": self.orders_note,
            "simulated_time_s": self.simulated_time_s,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": _finite_or_none(self.real_time_factor),
        } | {
            k: v
            for k, v in (("faults", self.faults), ("sensitivity", self.sensitivity))
            if v is not None
        }


def _finite_or_none(x: float | None) -> float | None:
    """x, or None (JSON null) where it is None, NaN or infinite (not JSON): the std reduction of
    a run without initial unbalance (one cylinder), the real-time factor of a 0 s run."""
    return float(x) if x is not None and np.isfinite(x) else None


def _list(x) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def write_results(result: RunResult, out_dir: Path) -> list[Path]:
    """Write summary.json, timeseries.csv and system.ssp into `out_dir`; the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        text = json.dumps(result.summary(), indent=2, allow_nan=False) + "\n"
    except ValueError as exc:  # NaN or inf in the estimates: not JSON, and a failed run
        raise CosimError(f"the results hold values that are not finite: {exc}") from None
    written = [atomic_write(out_dir / SUMMARY, lambda p: p.write_text(text, encoding="utf-8"))]
    if result.timeseries is not None:
        written.append(
            atomic_write(out_dir / TIMESERIES, lambda p: write_timeseries_csv(p, result.timeseries))
        )
    if result.system_ssp is not None:
        written.append(
            atomic_write(out_dir / SYSTEM, lambda p: shutil.copyfile(result.system_ssp, p))
        )
    return written


def write_timeseries_csv(path: Path, rows: np.ndarray) -> None:
    """Write a structured array in fmpy's CSV layout: a header of quoted names, `time` first,
    one row per sample, values with 17 significant digits (``fmpy.util.read_csv`` reads it)."""
    names = rows.dtype.names
    if not names or names[0] != "time":
        raise ValueError(f"timeseries: first column must be 'time', got {names}")
    table = np.column_stack([np.asarray(rows[n], dtype=float) for n in names])
    with open(path, "w", encoding="utf-8") as f:
        f.write(",".join(f'"{n}"' for n in names) + "\n")
        np.savetxt(f, table, fmt="%.17g", delimiter=",")


def read_summary(folder: str | Path) -> dict:
    """summary.json of a results folder; InputError if it is absent or unreadable."""
    path = Path(folder) / SUMMARY
    if not path.is_file():
        raise InputError(f"{folder}: not a results folder (no {SUMMARY})")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # ValueError: not UTF-8 or not JSON
        raise InputError(f"{path}: cannot read: {exc}") from None
    missing = [k for k in SUMMARY_FIELDS if not isinstance(summary, dict) or k not in summary]
    if missing or not summary["iterations"]:
        raise InputError(
            f"{path}: not a powerbalance summary (missing {', '.join(missing)}"
            f"{'' if missing else 'iterations'})"
        )
    return summary
