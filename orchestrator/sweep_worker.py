"""One sweep run on whatever process calls it (a dask worker or this process): validate,
run in a temporary folder, return its row and summary; never raises."""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
from pathlib import Path

from orchestrator import scenario as scn
from orchestrator import sweep_results


def execute_run(task: dict) -> dict:
    """Run one sweep run on whatever process calls it (a dask worker); never raises.

    Validates the scenario table, runs it in the chosen master inside a temporary folder
    (the master builds the FMUs on this host or takes them from the build cache, whose
    concurrent builds are safe) and returns ``{"row": ..., "summary": ...}``: the result row (see
    :mod:`orchestrator.sweep_results`) and the run's summary.json contents (None if it
    failed). Any exception becomes ``status = "failed"`` with its message, so one bad run
    does not stop the sweep. Nothing is written outside the temporary folder, so the
    workers need no shared file system with the client.
    """
    started, cpu = time.perf_counter(), time.process_time()
    summary = None
    try:
        from orchestrator import run as runner  # scipy and the masters: ~0.5 s, not at CLI start-up

        scenario = scn.scenario_from_dict(
            task["scenario"],
            name=task["name"],
            source=task["name"],
            base_dir=Path(task["base_dir"]),
        )
        from orchestrator.run_progress import time_limit

        limit = task.get("time_limit_s")
        with (
            tempfile.TemporaryDirectory(prefix="powerbalance-sweep-") as tmp,
            time_limit(limit, "sweep.run_time_limit_s"),
        ):
            runner.run_scenario(
                scenario, Path(tmp) / "run", master=task["master"], progress=False, figures=False
            )
            summary = json.loads((Path(tmp) / "run" / "summary.json").read_text(encoding="utf-8"))
        row = sweep_results.ok_row(task, summary)
    except Exception as exc:  # a failed run is a result, not a crash of the sweep
        row = sweep_results.failed_row(task, f"{type(exc).__name__}: {exc}")
        summary = None
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["run_wall_s"] = time.perf_counter() - started
    row["run_cpu_s"] = time.process_time() - cpu
    return {"row": row, "summary": summary}
