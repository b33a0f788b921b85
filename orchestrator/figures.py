"""The figures of the paper's section 5, drawn from a summary (the content of summary.json).

``fig2_work.png``      normalised work E_n / E_bar per cylinder over the iterations (Fig. 2)
``fig3_orders.png``    torque order magnitudes below ignition frequency, before/after (Fig. 3)
``fig5_std.png``       normalised standard deviation of the unbalance per iteration (Fig. 5):
                       the plant's true cylinder work beside the estimate
``work_estimate.png``  estimated against the plant's true work per cylinder
``compare.png``        (``powerbalance compare``) the normalised std of several runs, true
                       (solid) and estimated (dashed)
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after selecting the Agg backend)
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from orchestrator.cosim.atomic import atomic_write  # noqa: E402
from orchestrator.results import FIGURES  # noqa: E402


def _title(summary: dict, what: str) -> str:
    return (
        f"{what}\n{summary['scenario']}: {summary['engine']['name']}, "
        f"{summary['controller']['method']} on the "
        f"{summary['controller'].get('estimate', 'flywheel')} estimate "
        f"(mu = {summary['controller']['mu']:g}), "
        f"{summary['master']}"
    )


def percent(value, digits: int = 0) -> str:
    """A fraction as a percentage; "n/a" for None (summary.json's null for NaN)."""
    return "n/a" if value is None else f"{value:.{digits}%}"


def save_png(fig, path: Path, dpi: int = 110) -> Path:
    """Write `fig` as PNG under a temporary name, then rename it to `path`, and close it
    (an earlier run's figure stays intact, and `fig` is closed, if drawing or writing fails)."""
    try:
        fig.tight_layout()
        return atomic_write(Path(path), lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    finally:
        plt.close(fig)


def normalised_std(summary: dict, key: str = "std_unbalance_J") -> np.ndarray | None:
    """std(E_n - E_bar) of each iteration divided by that of k = 0 [-]: of the estimate
    (``std_unbalance_J``) or of the plant's true work (``true_std_unbalance_J``; None when
    the summary has none)."""
    its = summary["iterations"]
    if any(it.get(key) is None for it in its):
        return None
    std = np.array([it[key] for it in its])
    return std / std[0] if std[0] > 0 else np.full_like(std, np.nan)


def _reduction_label(summary: dict) -> str:
    """'true 97.1%, estimate 99.0%' (the true one first; 'estimate 99.0%' without it)."""
    est = f"estimate {percent(summary['std_reduction'], 1)}"
    true = summary.get("true_std_reduction")
    if true is None:
        return est
    return f"true {percent(true, 1)}{' WORSE' if summary.get('true_spread_worse') else ''}, {est}"


def fig2_work(summary: dict, path: Path) -> Path:
    """Fig. 2: E_n / E_bar per cylinder over the iterations k: the estimate the balancer
    equalised (solid) and, where the plant gives it, the true work E_true (dashed)."""
    its = summary["iterations"]
    k = [it["k"] for it in its]
    E = np.array([it["E_J"] for it in its])
    true = its[0].get("E_true_J") is not None and all(it.get("E_true_J") for it in its)
    T = np.array([it["E_true_J"] for it in its]) if true else None
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for n in range(E.shape[1]):
        line = ax.plot(k, E[:, n] / E.mean(axis=1), marker="o", label=f"cyl {n + 1}")[0]
        if T is not None:
            ax.plot(k, T[:, n] / T.mean(axis=1), ls="--", marker="s", color=line.get_color())
    ax.axhline(1.0, color="k", lw=0.8)
    what = "Normalised cylinder work" + (
        ": estimate (solid), true (dashed)" if T is not None else ", estimate"
    )
    ax.set(
        xlabel="iteration k [-]",
        ylabel="E_n / E_bar [-]",
        xticks=k,
        title=_title(summary, f"{what} (Fig. 2)"),
    )
    ax.legend(ncol=4, fontsize=8)
    ax.grid(alpha=0.3)
    return save_png(fig, path)


def fig3_orders(summary: dict, path: Path) -> Path | None:
    """Fig. 3: torque order magnitudes below ignition frequency, first and last measurement."""
    orders = summary.get("orders")
    if not orders or not orders["order"]:
        return None
    o = np.asarray(orders["order"])
    width = 0.2
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.bar(o - width / 2, np.asarray(orders["before_Nm"]) / 1e3, width, label="before (k = 0)")
    ax.bar(
        o + width / 2,
        np.asarray(orders["after_Nm"]) / 1e3,
        width,
        label=f"after (k = {summary['iterations'][-1]['k']})",
    )
    ax.set(
        xlabel="order [-]",
        ylabel="torque order magnitude [kN m]",
        xticks=o,
        title=_title(summary, "Torque orders below ignition frequency (Fig. 3)"),
    )
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    return save_png(fig, path)


def fig5_std(summary: dict, path: Path) -> Path:
    """Fig. 5: std(E_n - E_bar) per iteration, normalised by the initial one."""
    k = [it["k"] for it in summary["iterations"]]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    true = normalised_std(summary, "true_std_unbalance_J")
    if true is not None:
        ax.plot(k, true, marker="o", label="true cylinder work E_true")
    ax.plot(k, normalised_std(summary), marker="s", ls="--", label="estimate (balanced)")
    ax.set(
        xlabel="iteration k [-]",
        ylabel="std(E_n - E_bar) / initial [-]",
        xticks=k,
        ylim=(0, None),
        title=_title(
            summary,
            f"Normalised std of the unbalance (Fig. 5): {_reduction_label(summary)}",
        ),
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return save_png(fig, path)


def work_estimate(summary: dict, path: Path) -> Path | None:
    """Estimated work E_n against the plant's indicated work per cylinder, every iteration."""
    its = [it for it in summary["iterations"] if it["E_true_J"] is not None]
    if not its:
        return None
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for it in its:
        ax.plot(
            np.asarray(it["E_true_J"]) / 1e3,
            np.asarray(it["E_J"]) / 1e3,
            "o",
            label=f"k = {it['k']}",
        )
    lo, hi = ax.get_xlim()
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="E = E_true")
    ax.set(
        xlabel="true indicated work E_true,n [kJ]",
        ylabel="estimated work E_n [kJ]",
        title=_title(summary, "Estimated against true cylinder work"),
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return save_png(fig, path)


def write_figures(summary: dict, out_dir: Path) -> list[Path]:
    """Draw the run's figures into `out_dir` (removing a stale one that this run has no data
    for); the paths written."""
    out_dir = Path(out_dir)
    drawn = []
    for f, name in zip((fig2_work, fig3_orders, fig5_std, work_estimate), FIGURES):
        path = f(summary, out_dir / name)
        if path is None:
            (out_dir / name).unlink(missing_ok=True)
        else:
            drawn.append(path)
    return drawn


def compare_figure(summaries: list[dict], labels: list[str], path: Path) -> Path:
    """Several runs side by side: the normalised std of the unbalance per iteration (left)
    and each torque order below ignition, last over first measurement (right)."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    width = 0.8 / max(len(summaries), 1)
    for i, (summary, label) in enumerate(zip(summaries, labels)):
        k = [it["k"] for it in summary["iterations"]]
        true = normalised_std(summary, "true_std_unbalance_J")
        line = ax.plot(
            k,
            normalised_std(summary) if true is None else true,
            marker="o",
            label=f"{label} ({_reduction_label(summary)})",
        )[0]
        if true is not None:
            ax.plot(k, normalised_std(summary), ls="--", marker="s", color=line.get_color())
        o = summary.get("orders")
        if o and o["order"]:
            order = np.asarray(o["order"])
            ratio = np.asarray(o["after_Nm"]) / np.asarray(o["before_Nm"])
            bx.bar(
                order + (i - (len(summaries) - 1) / 2) * width * 0.5,
                ratio,
                width * 0.5,
                label=label,
            )
    ax.set(
        xlabel="iteration k [-]",
        ylabel="std(E_n - E_bar) / initial [-]",
        ylim=(0, None),
        title="Normalised std of the unbalance: true (solid), estimate (dashed)\n"
        "(reductions in brackets)",
    )
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    bx.axhline(1.0, color="k", lw=0.8)
    bx.set(
        xlabel="order [-]",
        ylabel="order magnitude after / before [-]",
        title="Torque orders below ignition: last / first measurement",
    )
    for a in (ax, bx):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    return save_png(fig, path)
