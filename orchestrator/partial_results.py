"""What a failed or interrupted run leaves in its results folder.

A run that stops early (an FMU error, NaN, a simulation error, an input the models refuse
once the run has started, SIGINT or SIGTERM) writes,
next to whatever a previous run left there (which it does not touch):

``failure.json``
    ``scenario``, ``master``, ``error`` (the message), ``kind`` (``failed`` or
    ``interrupted``), ``exit_status``, the FMU ``component``, ``call``, ``status`` and
    simulated ``time_s`` where the master names them, and ``rows`` recorded.
``timeseries.partial.csv``
    The rows recorded up to the failure, in fmpy's CSV layout (``fmpy.util.read_csv``).

Both are written under a temporary name and renamed. A later successful run replaces the
folder with its own (`orchestrator.results_folder`), without them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orchestrator.cosim.atomic import atomic_write
from orchestrator.results import write_timeseries_csv

FAILURE = "failure.json"
PARTIAL = "timeseries.partial.csv"


def write_partial(
    out_dir: Path, scenario: str, master: str, exc: BaseException, rows: np.ndarray | None
) -> list[Path]:
    """Write failure.json and (if there are rows) timeseries.partial.csv; the paths written."""
    from orchestrator.cosim.signals import exit_status
    from orchestrator.errors import InputError

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    interrupted = isinstance(exc, KeyboardInterrupt)
    info = {
        "scenario": scenario,
        "master": master,
        "error": str(exc) or type(exc).__name__,
        "kind": "interrupted" if interrupted else "failed",
        "exit_status": exit_status(exc) if interrupted else 2 if isinstance(exc, InputError) else 1,
        "rows": 0 if rows is None else int(len(rows)),
    }
    for key, attr in (
        ("component", "component"),
        ("call", "call"),
        ("status", "status"),
        ("time_s", "time"),
    ):
        if getattr(exc, attr, None) is not None:
            info[key] = getattr(exc, attr)
    written = []
    if rows is not None and len(rows):
        written.append(atomic_write(out_dir / PARTIAL, lambda p: write_timeseries_csv(p, rows)))
    written.append(
        atomic_write(
            out_dir / FAILURE,
            lambda p: p.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8"),
        )
    )
    return written
