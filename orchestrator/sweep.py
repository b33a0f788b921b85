"""Scenario sweeps on dask.distributed: run a sweep's missing and failed runs, write its
table and figures.

A sweep file (:mod:`orchestrator.sweep_schema`, where its layout is described) names a base
scenario and the scenario keys to vary, as a grid and/or Monte Carlo draws. Every run is one
scenario, keyed by a hash of its full resolved parameters (:mod:`orchestrator.sweep_expand`);
a sweep started again skips the runs whose results are complete
(:mod:`orchestrator.sweep_store`) and reruns the failed or missing ones. Runs execute on a
``dask.distributed`` cluster (:mod:`orchestrator.sweep_cluster`): a ``LocalCluster`` of worker
processes (the FMUs are Python and share one GIL, so threads would gain nothing) or an
existing cluster given by its scheduler address; or, ``workers = 0``, one after another in
this process (:mod:`orchestrator.sweep_worker`).
"""

from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from orchestrator import sweep_results
from orchestrator.errors import InputError
from orchestrator.sweep_cluster import CONNECT_TIMEOUT_S, DaskClient, run_on_dask
from orchestrator.sweep_expand import expand
from orchestrator.sweep_schema import Sweep, load_sweep
from orchestrator.sweep_store import is_complete, store_result, stored_row
from orchestrator.sweep_worker import execute_run

__all__ = ["Sweep", "SweepOutcome", "load_sweep", "run_sweep"]


@dataclass
class SweepOutcome:
    """What a sweep did: every row (run order), which keys ran now, where the files are;
    its wall time and the part of it spent starting or reaching the cluster [s]."""

    rows: list[dict]
    executed: list[str]
    skipped: list[str]
    files: list[Path]
    wall_s: float
    cluster_s: float = 0.0

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["status"] != "ok"]


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> SweepOutcome:
    """Run the sweep's missing and failed runs on dask (or, `workers` = 0, one after another
    in this process); write the table and figures.

    Parameters
    ----------
    sweep : a loaded sweep (:func:`load_sweep`).
    out : results folder; DIR/runs/<key>/ holds each run's summary.json and row.json.
    workers : worker processes of the local cluster (default: one per core); 0: no
        cluster, the runs one after another in this process (no dask).
    scheduler : address of an existing dask scheduler (``tcp://host:8786``) instead.
    progress : show a tqdm bar counting runs.

    Runs already complete in `out` are not run again. The cluster is closed on return.
    """
    from tqdm import tqdm  # tqdm: ~20 ms at CLI start-up, which imports this module

    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 0
    ):
        raise InputError(
            f"--workers: must be an integer >= 0 (0: the runs one after another "
            f"in this process), got {workers!r}"
        )
    if workers == 0 and scheduler is not None:
        raise InputError(
            "--workers 0: runs one after another in this process; it does not go with --scheduler"
        )
    started = time.perf_counter()
    out = Path(out)
    runs = expand(sweep)
    unique = list({r.key: r for r in reversed(runs)}.values())[::-1]  # identical runs once
    todo = [r for r in unique if not is_complete(out, r.key)]
    skipped = [r.key for r in unique if is_complete(out, r.key)]
    out.mkdir(parents=True, exist_ok=True)
    executed, cluster_s = [], 0.0
    if todo:
        with contextlib.ExitStack() as stack:
            if workers == 0:
                results = ((r, execute_run(r.task())) for r in todo)
            else:
                client = stack.enter_context(DaskClient(workers, scheduler, connect_timeout_s))
                cluster_s = time.perf_counter() - started
                results = run_on_dask(client, todo)
            bar = stack.enter_context(
                tqdm(
                    total=len(unique),
                    initial=len(skipped),
                    unit="run",
                    desc=sweep.name,
                    disable=not progress,
                    file=sys.stderr,
                )
            )
            failed = 0
            for run, result in results:
                row = store_result(out, result)
                executed.append(run.key)
                failed += row["status"] != "ok"
                bar.set_postfix(failed=failed)
                bar.update(1)
    rows = [stored_row(out, r) for r in runs]
    files = sweep_results.write_results(rows, sweep.varied, out)
    return SweepOutcome(
        rows=rows,
        executed=executed,
        skipped=skipped,
        files=files,
        wall_s=time.perf_counter() - started,
        cluster_s=cluster_s,
    )
