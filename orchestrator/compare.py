"""`powerbalance compare`: several results folders side by side (table and figure)."""

from __future__ import annotations

from pathlib import Path

from orchestrator.errors import InputError
from orchestrator.figures import compare_figure, percent
from orchestrator.results import read_summary

COLUMNS = (
    "run",
    "scenario",
    "master",
    "method",
    "estimate",
    "mu",
    "k",
    "TRUE spread 0 -> k",
    "TRUE reduction",
    "est. std0 [J]",
    "est. std [J]",
    "est. reduction",
    "orders after/before",
    "dE_tot",
    "wall [s]",
    "RTF",
)


def compare_rows(summaries: list[dict], labels: list[str]) -> list[tuple[str, ...]]:
    """One row of COLUMNS per run: the true spread std/mean of the plant's E_true first and
    last and its reduction ("-" without E_true, or in a summary older than issue 13), then
    the estimate's; the orders column gives the smallest and largest ratio of a torque order
    below ignition after / before; dE_tot the relative change of E_tot. A true spread that
    grew is marked WORSE."""
    rows = []
    for label, s in zip(labels, summaries):
        first, last = s["iterations"][0], s["iterations"][-1]
        o = s["orders"]
        r = [a / b for a, b in zip(o["after_Nm"], o["before_Nm"]) if b > 0] if o else []
        ratio = f"{min(r):.2f}..{max(r):.2f}" if r else "-"  # no orders below ignition: "-"
        true_red = s.get("true_std_reduction")
        spread = "-"
        if true_red is not None:
            spread = f"{first['true_spread']:.2%} -> {last['true_spread']:.2%}"
        rows.append(
            (
                label,
                s["scenario"],
                s["master"],
                s["controller"]["method"],
                s["controller"].get("estimate", "flywheel"),  # before issue 13: the paper's
                f"{s['controller']['mu']:g}",
                str(last["k"]),
                spread,
                "-"
                if true_red is None
                else f"{true_red:.1%}" + (" WORSE" if s.get("true_spread_worse") else ""),
                f"{first['std_unbalance_J']:.0f}",
                f"{last['std_unbalance_J']:.0f}",
                percent(s["std_reduction"], 1),
                ratio,
                f"{last['total_work_J'] / first['total_work_J'] - 1:+.2%}"
                if first["total_work_J"]
                else "-",
                f"{s['wall_time_s']:.1f}",
                "-" if s["real_time_factor"] is None else f"{s['real_time_factor']:.2f}",
            )
        )
    return rows


def format_table(header, rows) -> str:
    """Plain text table with columns padded to their widest cell."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]

    def line(cells):
        return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()

    return "\n".join([line(header), line("-" * w for w in widths)] + [line(r) for r in rows])


def compare(dirs: list[Path], figure: Path) -> str:
    """Read the summaries of `dirs`, draw the comparison figure; return the table."""
    summaries = [read_summary(d) for d in dirs]
    labels = [Path(d).name or str(d) for d in dirs]
    rows = []
    for d, summary, label in zip(dirs, summaries, labels):
        try:
            rows += compare_rows([summary], [label])
        except (KeyError, TypeError, ValueError, IndexError, ZeroDivisionError) as exc:
            raise InputError(
                f"{Path(d) / 'summary.json'}: not a complete powerbalance summary "
                f"({type(exc).__name__}: {exc})"
            ) from None
    Path(figure).parent.mkdir(parents=True, exist_ok=True)
    try:
        compare_figure(summaries, labels, Path(figure))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"compare: a summary.json cannot be drawn ({exc})") from None
    return format_table(COLUMNS, rows)
