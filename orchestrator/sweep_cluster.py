"""The dask cluster of a sweep: a LocalCluster tuned for this workload (forkserver with the
run's imports preloaded, one BLAS thread, no glibc malloc-trim threshold, slower periodic
checks) or an existing scheduler; runs submitted and collected as they finish."""

from __future__ import annotations

import contextlib
import os
import re
import sys
import threading
import time

from fmus.exit_guard import is_pythonfmu_resources
from orchestrator import sweep_results
from orchestrator.errors import InputError
from orchestrator.sweep_schema import Run
from orchestrator.sweep_worker import execute_run

#: Seconds to wait for an existing scheduler before giving up with an InputError.
CONNECT_TIMEOUT_S = 10.0


@contextlib.contextmanager
def _without_fmu_resources_on_sys_path():
    """Hide the resources/ folders of loaded pythonfmu FMUs from sys.path for a while.

    A pythonfmu FMU puts its resources/ folder (with copies of `models`, `fmus` and
    `pythonfmu`, the last without the FMU binaries) first on sys.path. Worker processes
    are spawned with the parent's sys.path, so a cluster started from a process that has
    run an FMU would import those copies and build FMUs without binaries.
    """
    saved = list(sys.path)
    sys.path[:] = [p for p in saved if not is_pythonfmu_resources(p or ".")]
    try:
        yield
    finally:
        sys.path[:] = saved


#: dask settings for a local cluster (benchmarks/bench_sweep.py): workers without the
#: statistical profiler (it takes the GIL every 10 ms to sample the stack, for a dashboard a
#: sweep does not open; a run took 6 % longer with it); slower periodic checks in the
#: workers and in this process, which hosts the scheduler and the nannies and otherwise
#: took ~7 % of a core from the two runs of a 2-core machine: system monitor, event-loop
#: health tick (20 ms, for a warning about a blocked loop), the nannies' memory check and the
#: cluster's widget repr; workers forked from a forkserver that has imported what a run
#: needs (:data:`WORKER_IMPORTS`) once, instead of each worker spawning a fresh interpreter
#: and importing it again.
LOCAL_WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.deploy.cluster-repr-interval": "10s",
    "distributed.worker.multiprocessing-method": "forkserver",
}

#: Modules the forkserver of local workers imports before forking them: dask's worker and
#: everything a run imports (scipy's interpolate and linalg alone take ~0.4 s, about 0.9
#: CPU-s in all per worker otherwise, paid in its first run).
WORKER_IMPORTS = (
    "distributed",
    "numpy",
    "orchestrator.sweep",
    "orchestrator.run",
    "orchestrator.cosim.execution",
    "orchestrator.cosim.libcosim",
    "fmus.build",
    "fmus.adapter",
)


#: Environment of the forkserver, hence of every local worker: one thread per numerical
#: library, as dask's nanny sets it before it spawns a worker (its default
#: ``distributed.nanny.pre-spawn-environ``), which a worker forked from a forkserver started
#: earlier would not see. A variable already set in the environment is kept. Not dask's
#: ``MALLOC_TRIM_THRESHOLD_=65536``: setting it fixes glibc's mmap threshold at 128 kB, so
#: the plant's larger temporaries are mapped and unmapped on every use (7x the page faults,
#: runs ~5 % slower; benchmarks/bench_sweep.py).
WORKER_ENVIRONMENT = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def start_worker_forkserver() -> None:
    """Start the forkserver of local workers now, with :data:`WORKER_IMPORTS` loaded in it.

    Called before dask is imported, so that the forkserver's imports run on the other
    core while this process imports dask and starts the scheduler. The forkserver is one
    per process and serves every later local cluster; it starts with
    :data:`WORKER_ENVIRONMENT` and a sys.path without FMU resources folders
    (:func:`_without_fmu_resources_on_sys_path`), and this process's environment is left
    as it was.
    """
    import multiprocessing  # lazy (~5 ms): the CLI imports this at start-up
    import multiprocessing.forkserver

    multiprocessing.get_context("forkserver").set_forkserver_preload(list(WORKER_IMPORTS))
    added = {k: v for k, v in WORKER_ENVIRONMENT.items() if k not in os.environ}
    os.environ.update(added)
    try:
        with _without_fmu_resources_on_sys_path():
            multiprocessing.forkserver.ensure_running()
    finally:
        for k in added:
            del os.environ[k]


class DaskClient:
    """A dask Client on a new LocalCluster of processes, or on an existing scheduler.

    Context manager: the client and the cluster it started are closed on every path.
    """

    def __init__(
        self,
        workers: int | None = None,
        scheduler: str | None = None,
        connect_timeout_s: float = CONNECT_TIMEOUT_S,
    ):
        if scheduler is not None and workers is not None:
            raise InputError(
                "--workers: applies to the local cluster only; with --scheduler "
                "the cluster's own workers run the sweep"
            )
        if workers is not None and (
            isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
        ):
            raise InputError(f"--workers: must be an integer >= 1, got {workers!r}")
        if scheduler is not None and not re.fullmatch(
            r"(tcp|tls|ws|wss|ucx)://\S+|[\w.-]+:\d+", str(scheduler)
        ):
            raise InputError(
                f"--scheduler: must be a dask scheduler address such as "
                f"tcp://host:8786, got {scheduler!r}"
            )
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self.connect_timeout_s = connect_timeout_s
        self.cluster = self.client = None

    def __enter__(self):
        if self.scheduler is None:
            start_worker_forkserver()
        import dask  # dask: ~0.5 s, not at CLI start-up
        from dask.distributed import Client, LocalCluster

        try:
            if self.scheduler is None:
                with _without_fmu_resources_on_sys_path(), dask.config.set(LOCAL_WORKER_CONFIG):
                    self.cluster = LocalCluster(
                        n_workers=self.workers,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                    )
                self.client = Client(self.cluster)
            else:
                try:
                    self.client = Client(self.scheduler, timeout=self.connect_timeout_s)
                except (OSError, TimeoutError, ValueError) as exc:
                    raise InputError(
                        f"--scheduler: cannot reach a dask scheduler at {self.scheduler!r} "
                        f"within {self.connect_timeout_s:g} s ({type(exc).__name__}: {exc}); "
                        "start one with `dask scheduler` and workers with `dask worker "
                        "ADDRESS`, or omit --scheduler for a local cluster"
                    ) from None
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self.client

    def __exit__(self, *exc_info):
        for thing in (self.client, self.cluster):
            if thing is not None:
                thing.close()
        return False


def run_on_dask(client, todo: list[Run]):
    """(run, result) of every run in `todo` executed on the cluster, as they finish; a run
    whose worker died is a failed result. Once fewer runs are left than the cluster has
    threads, a core is idle: the table and figure writers are imported meanwhile."""
    from dask.distributed import as_completed  # dask, as in DaskClient

    by_future = {
        client.submit(execute_run, r.task(), key=f"run-{r.key}-{time.time_ns()}", pure=False): r
        for r in todo
    }
    threads = sum(client.nthreads().values())
    writers = threading.Thread(target=sweep_results.import_writers, daemon=True)
    for done, future in enumerate(as_completed(by_future), 1):
        run = by_future[future]
        try:
            result = future.result()
        except Exception as exc:  # the worker died (KilledWorker) or was lost
            result = {
                "row": sweep_results.failed_row(run.task(), f"{type(exc).__name__}: {exc}"),
                "summary": None,
            }
        if writers.ident is None and len(todo) - done < threads:
            writers.start()
        yield run, result
    if writers.ident is not None:
        writers.join()
