"""Results of a scenario sweep: one row per run, the table (Parquet and CSV) and figures.

A row holds the run's varied parameters (columns named by their scenario key path, e.g.
``controller.mu``, plus ``draw`` for Monte Carlo), its ``status`` ("ok" or "failed") and
``error``, and from its summary.json, the truth first: ``true_std_reduction`` (1 - last std /
initial std of the plant's true work E_true - mean), ``initial_true_spread`` and
``final_true_spread`` (std / mean of E_true) [-], ``true_std_reduction_unsaturated`` (the
same over the cylinders the balancer may move, fault scenarios) and ``true_spread_worse`` (null where the
plant gives no true work or the summary predates them), then the estimate's
``std_reduction`` (1 - last std / initial std of E_n - E_bar), the initial and final standard deviation of the unbalance [J], the final
unbalance relative to the mean work E_bar [-], ``order_<o>_reduction`` (1 - after / before
of each torque order magnitude below ignition frequency), ``real_time_factor`` and times;
and where it ran: ``worker`` (host:pid), ``run_wall_s`` and ``run_cpu_s`` (the whole run on
the worker, validation and FMU set-up included) [s].
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import numpy as np

from orchestrator.cosim.atomic import atomic_write

LEAD = ["index", "run_key"]
METRICS = [
    "status",
    "error",
    "true_std_reduction",
    "true_std_reduction_unsaturated",
    "initial_true_spread",
    "final_true_spread",
    "true_spread_worse",
    "std_reduction",
    "initial_std_unbalance_J",
    "final_std_unbalance_J",
    "final_unbalance_rel",
    "iterations",
    "real_time_factor",
    "simulated_time_s",
    "wall_time_s",
    "master",
    "worker",
    "run_wall_s",
    "run_cpu_s",
]
#: The paper's simulated reduction of the unbalance std (section 5.1), drawn for reference.
PAPER_REDUCTION = 0.82


def _base(task: dict) -> dict:
    return {
        "index": task["index"],
        "run_key": task["key"],
        **task["params"],
        "master": task["master"],
    }


def failed_row(task: dict, error: str) -> dict:
    """The row of a run that failed: its parameters, status "failed" and the error."""
    return {**_base(task), "status": "failed", "error": error}


def ok_row(task: dict, summary: dict) -> dict:
    """The row of a completed run, from its summary.json contents."""
    iterations = summary["iterations"]
    first, last = iterations[0], iterations[-1]
    row = {
        **_base(task),
        "status": "ok",
        "error": None,
        "true_std_reduction": summary.get("true_std_reduction"),
        "true_std_reduction_unsaturated": summary.get("true_std_reduction_unsaturated"),
        "initial_true_spread": first.get("true_spread"),
        "final_true_spread": last.get("true_spread"),
        "true_spread_worse": summary.get("true_spread_worse"),
        "std_reduction": _number(summary["std_reduction"]),
        "initial_std_unbalance_J": float(first["std_unbalance_J"]),
        "final_std_unbalance_J": float(last["std_unbalance_J"]),
        "final_unbalance_rel": float(last["std_unbalance_J"]) / float(np.mean(last["E_J"])),
        "iterations": len(iterations) - 1,
        "real_time_factor": _number(summary["real_time_factor"]),
        "simulated_time_s": float(summary["simulated_time_s"]),
        "wall_time_s": float(summary["wall_time_s"]),
    }
    orders = summary.get("orders") or {"order": [], "before_Nm": [], "after_Nm": []}
    for order, before, after in zip(orders["order"], orders["before_Nm"], orders["after_Nm"]):
        row[order_column(order)] = 1.0 - after / before if before > 0 else math.nan
    return row


def _number(value) -> float:
    """A summary's number; NaN for its null (a value that is not finite)."""
    return math.nan if value is None else float(value)


def order_column(order: float) -> str:
    """Column name of a torque order's reduction, e.g. ``order_0.5_reduction``."""
    return f"order_{float(order):g}_reduction"


def columns(rows: list[dict], varied: list[str]) -> list[str]:
    """Column order: index and key, varied parameters, metrics, order reductions, rest."""
    present = {k for r in rows for k in r}
    params = [k for k in varied if k in present] + (["draw"] if "draw" in present else [])
    orders = sorted(
        (k for k in present if k.startswith("order_") and k.endswith("_reduction")),
        key=lambda k: float(k[len("order_") : -len("_reduction")]),
    )
    head = LEAD + params + METRICS + orders
    return head + sorted(present - set(head))


def table(rows: list[dict], varied: list[str]):
    """The rows as a pyarrow Table; lists and mixed-type columns become JSON text."""
    import pyarrow as pa

    data = {}
    for name in columns(rows, varied):
        values = [r.get(name) for r in rows]
        if any(isinstance(v, (list, dict, tuple)) for v in values):
            values = [None if v is None else json.dumps(v) for v in values]
        try:
            data[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            data[name] = pa.array([None if v is None else json.dumps(v) for v in values])
    return pa.table(data)


def import_writers() -> None:
    """Import what :func:`write_results` needs (pyarrow's writers, matplotlib: ~0.4 s), so
    that a sweep can do it while its last runs finish; an import that fails here fails
    again, with its message, in :func:`write_results`."""
    with contextlib.suppress(Exception):
        import pyarrow.csv  # noqa: F401
        import pyarrow.parquet  # noqa: F401

        import orchestrator.figures  # noqa: F401


def write_results(rows: list[dict], varied: list[str], out: Path) -> list[Path]:
    """Write results.parquet, results.csv and the figures into `out`; return the paths."""
    import pyarrow.csv
    import pyarrow.parquet

    out = Path(out)
    t = table(rows, varied)
    files = [
        atomic_write(out / "results.parquet", lambda p: pyarrow.parquet.write_table(t, p)),
        atomic_write(out / "results.csv", lambda p: pyarrow.csv.write_csv(t, p)),
    ]
    return files + plot_figures(rows, varied, out / "figures")


def reductions(ok: list[dict]) -> list[tuple[str, str, np.ndarray]]:
    """What the figures draw, the truth first: (row key, label, values) of the TRUE
    reduction (runs whose plant gives E_true; NaN for the others) and the estimate's."""
    series = []
    if any(r.get("true_std_reduction") is not None for r in ok):
        true = [r.get("true_std_reduction") for r in ok]
        values = np.array([np.nan if v is None else v for v in true], dtype=float)
        series.append(("true_std_reduction", "TRUE cylinder work E_true", values))
    estimate = np.array([r["std_reduction"] for r in ok], dtype=float)
    return series + [("std_reduction", "estimate E_n the balancer equalised", estimate)]


def plot_figures(rows: list[dict], varied: list[str], folder: Path) -> list[Path]:
    """Distribution of the achieved reduction, and the reduction against each varied key:
    the TRUE reduction of the cylinder-work spread first (where the plant gives it), then
    the estimate's."""
    import matplotlib.pyplot as plt

    from orchestrator.figures import save_png  # selects the Agg backend

    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    series = reductions(ok)
    files = []
    fig, ax = plt.subplots(figsize=(6, 4))
    every = np.concatenate([v[np.isfinite(v)] for _, _, v in series])
    bins = np.histogram_bin_edges(every, bins=min(30, max(5, len(ok) // 3)))
    for (_, label, values), color in zip(series, ("tab:green", "tab:blue")):
        values = values[np.isfinite(values)]
        ax.hist(values, bins=bins, color=color, alpha=0.6, edgecolor="white", label=label)
        ax.axvline(np.median(values), color=color, ls="--", label=f"median {np.median(values):.3f}")
    ax.axvline(
        PAPER_REDUCTION,
        color="tab:red",
        ls=":",
        label=f"paper, section 5.1 (estimate): {PAPER_REDUCTION}",
    )
    ax.set_xlabel("std reduction of the unbalance, 1 - last / initial std [-]")
    ax.set_ylabel("runs [-]")
    ax.set_title(f"Achieved reduction over {len(ok)} runs ({len(rows) - len(ok)} failed)")
    ax.legend(fontsize="small")
    files.append(save_png(fig, folder / "reduction_distribution.png", dpi=120))
    for key in varied:
        fig, axes = plt.subplots(len(series), 1, figsize=(6, 3 + 2 * len(series)), sharex=True)
        axes = np.atleast_1d(axes)
        values = [r.get(key) for r in ok]
        for ax, (_, label, reduction) in zip(axes, series):
            _plot_against(ax, ok, varied, key, values, reduction)
            ax.set_ylabel(f"std reduction [-]\n{label}", fontsize="small")
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel(_describe(key))
        axes[0].set_title(f"Reduction against {key}")
        files.append(save_png(fig, folder / f"reduction_vs_{key}.png", dpi=120))
    return files


def _plot_against(ax, ok, varied, key, values, reduction) -> None:
    """One panel: `reduction` of each run against its value of `key` (points coloured by
    another varied key, or a box per value of a key that is not a number)."""
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        group = _group_key(ok, varied, key)
        labels = sorted({_label(r.get(group)) for r in ok}) if group else [None]
        for lab in labels:
            pick = [group is None or _label(r.get(group)) == lab for r in ok]
            ax.plot(
                np.array(values)[pick],
                reduction[pick],
                "o",
                alpha=0.7,
                label=None if group is None else f"{group} = {lab}",
            )
        if group is not None:
            ax.legend(fontsize="small")
    else:
        labels = sorted({_label(v) for v in values})
        groups = [
            [red for v, red in zip(values, reduction) if _label(v) == lab and np.isfinite(red)]
            for lab in labels
        ]
        ax.boxplot(groups)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=15)


def _describe(key: str) -> str:
    """Axis label of a scenario key: the path and its documentation (with the unit)."""
    import dataclasses

    from orchestrator.scenario import SECTIONS

    section, _, name = key.partition(".")
    docs = (
        {f.name: f.metadata.get("doc") for f in dataclasses.fields(SECTIONS[section])}
        if section in SECTIONS
        else {}
    )
    return f"{key}: {docs[name]}" if docs.get(name) else key


def _label(value) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _group_key(rows: list[dict], varied: list[str], x: str, most: int = 6) -> str | None:
    """The first other varied key with at most `most` values: points are coloured by it."""
    for key in varied:
        if key != x and len({_label(r.get(key)) for r in rows}) <= most:
            return key
    return None


def report(
    rows: list[dict], executed: list[str], skipped: list[str], out: Path, max_errors: int = 5
) -> str:
    """A short text summary of a sweep for the terminal."""
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] != "ok"]
    lines = [
        f"{len(rows)} runs: {len(executed)} run now, {len(skipped)} already complete; "
        f"{len(ok)} ok, {len(failed)} failed"
    ]
    true = [r for r in ok if r.get("true_std_reduction") is not None]
    if true:
        red = np.array([r["true_std_reduction"] for r in true])
        worse = sum(bool(r["true_spread_worse"]) for r in true)
        lines.append(
            f"TRUE std reduction: median {np.median(red):.3f}, min {red.min():.3f}, "
            f"max {red.max():.3f}; {worse} of {len(true)} runs left the true spread larger"
        )
        unsat = np.array([r.get("true_std_reduction_unsaturated", math.nan) for r in true])
        if np.any(np.isfinite(unsat) & (unsat != red)):  # saturated cylinders left out
            lines.append(
                f"TRUE std reduction over the unsaturated cylinders (what judges a run): "
                f"median {np.nanmedian(unsat):.3f}, min {np.nanmin(unsat):.3f}, "
                f"max {np.nanmax(unsat):.3f}"
            )
    if ok:
        red = np.array([r["std_reduction"] for r in ok])
        lines.append(
            f"std_reduction (estimate): median {np.median(red):.3f}, min {red.min():.3f}, "
            f"max {red.max():.3f}"
        )
    for r in failed[:max_errors]:
        lines.append(f"  failed run {r['index']} ({r['run_key']}): {r['error']}")
    if len(failed) > max_errors:
        lines.append(f"  ... and {len(failed) - max_errors} more (see results.csv)")
    lines.append(
        f"results: {Path(out) / 'results.parquet'}, {Path(out) / 'results.csv'}, "
        f"{Path(out) / 'figures'}/"
    )
    return "\n".join(lines)
