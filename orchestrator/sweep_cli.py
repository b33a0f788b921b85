"""The ``powerbalance sweep`` subcommand: arguments, exit status (0 ok, 1 a run failed, 2
bad input) and the report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orchestrator import sweep_results
from orchestrator.errors import InputError
from orchestrator.sweep import run_sweep
from orchestrator.sweep_schema import load_sweep, sweep_names


def add_sweep_subcommand(subparsers) -> argparse.ArgumentParser:
    """Add ``sweep SWEEP [--out DIR] [--workers N] [--scheduler ADDRESS]`` to a CLI.

    `subparsers` is the object returned by ``parser.add_subparsers()``; the new parser
    sets ``func = sweep_main`` as its default.
    """
    p = subparsers.add_parser(
        "sweep",
        help="run a scenario sweep on dask (local cluster or existing scheduler)",
        description="Run every scenario of a sweep file (grid and/or Monte Carlo) on "
        "dask.distributed; resumable: complete runs in DIR are skipped.",
    )
    p.add_argument(
        "sweep",
        metavar="SWEEP",
        help=f"shipped sweep name ({', '.join(sweep_names())}) or path to a .toml file",
    )
    p.add_argument(
        "--out", metavar="DIR", default=None, help="results folder (default: results/sweeps/NAME/)"
    )
    p.add_argument(
        "--workers",
        metavar="N",
        type=int,
        default=None,
        help="worker processes of the local cluster (default: one per core); 0: "
        "the runs one after another in this process, without dask",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="existing dask scheduler, e.g. tcp://host:8786 (instead of a local cluster)",
    )
    p.set_defaults(func=sweep_main)
    return p


def sweep_main(args: argparse.Namespace) -> int:
    """Run ``powerbalance sweep``; exit 0 if every run succeeded, 1 if any failed, 2 on bad
    input (message on stderr, no traceback)."""
    try:
        sweep = load_sweep(args.sweep)
        out = Path(args.out) if args.out else Path("results") / "sweeps" / sweep.name
        outcome = run_sweep(sweep, out, workers=args.workers, scheduler=args.scheduler)
    except InputError as exc:
        print(f"powerbalance sweep: error: {exc}", file=sys.stderr)
        return 2
    print(sweep_results.report(outcome.rows, outcome.executed, outcome.skipped, out))
    return 1 if outcome.failed else 0
