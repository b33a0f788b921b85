"""Benchmark: an 8-run sweep on a 2-worker dask LocalCluster against the same runs in turn.

First, end to end as a user runs it: ``powerbalance sweep FILE --workers 2`` against
``powerbalance sweep FILE --workers 0`` (the same runs one after another in one process,
no dask), each a fresh process into a fresh folder, with the same table and figures at the
end; interpreter start, imports and writing are in both wall times (the FMUs are in the
build cache by then, from a warm-up run). Then, stricter, it
prints the wall time of the 8 runs one after another in this process (the same worker
function, so the same work), of the sweep on the cluster (cluster start and stop
included), the speed-up, and the cluster's overhead per run in worker-seconds:
(workers x cluster wall - sequential wall) / runs, i.e. what each run costs beyond its
own computation (process start, imports, dispatch, result transfer, writing). The
sequential runs go first after one warm-up run (imports, FMU build cache), so the
comparison is the sweep's steady state against the cluster's cold start. Every run also
records its CPU time: on a machine shared with other work the wall times include waiting
for a core, so the script also prints the speed-up that the CPU times give with a free
core per worker, and the load average. Last, the ceiling: the same runs on plain
processes that have each done one run already (no dask, no start-up, no result writing),
i.e. the best speed-up two processes get on this machine at all, and the sweep on a
cluster that is already running with warm workers (as with `--scheduler`).

    python benchmarks/bench_sweep.py [--master fmpy] [--runs 8] [--workers 2]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from orchestrator import sweep as sw
from orchestrator import sweep_cluster, sweep_expand, sweep_schema, sweep_worker


def sweep_file(folder: Path, master: str, runs: int, iterations: int) -> Path:
    """A Monte Carlo sweep of `runs` random injector spreads on the paper case."""
    path = folder / "bench.toml"
    path.write_text(
        textwrap.dedent(f"""
        [sweep]
        scenario = "paper"
        master = "{master}"
        draws = {runs}
        seed = 1
        [set]
        controller.iterations = {iterations}
        [random]
        injectors.spread = {{ distribution = "uniform", low = 0.02, high = 0.06 }}
        injectors.seed = {{ distribution = "integers", low = 0, high = 100000 }}
        """)
    )
    return path


def command_s(sweep: Path, out: Path, workers: int) -> float:
    """Wall time [s] of ``powerbalance sweep SWEEP --out OUT --workers N`` in a new process."""
    t0 = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator.cli",
            "sweep",
            str(sweep),
            "--out",
            str(out),
            "--workers",
            str(workers),
        ],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - t0


def _noop(i):
    return i


def dispatch_s(client, n: int = 200) -> float:
    """Round trip of a no-op task through the scheduler [s per task], tasks in flight."""
    client.gather(client.map(_noop, range(10), pure=False))
    t0 = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    return (time.perf_counter() - t0) / n


def cold_start_s(rows: list[dict]) -> float:
    """Extra CPU time of each worker's first run over its later runs (imports, FMU load)."""
    first, later = {}, []
    for r in sorted(rows, key=lambda r: r["index"]):
        if r["worker"] in first:
            later.append(r["run_cpu_s"])
        else:
            first[r["worker"]] = r["run_cpu_s"]
    return sum(first.values()) / len(first) - sum(later) / len(later) if later else float("nan")


def warm_pool_s(tasks: list[dict], workers: int) -> float:
    """Wall time [s] of `tasks` on `workers` plain processes that have each done one run
    already (multiprocessing, no dask, no start-up in the time): the speed-up that two
    processes on this machine allow at best, with every overhead of a cluster removed."""
    with concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=multiprocessing.get_context("spawn")
    ) as pool:
        warm = [pool.submit(_warm_once, tasks[0]) for _ in range(workers)]
        concurrent.futures.wait(warm)
        t0 = time.perf_counter()
        rows = list(pool.map(_run_row, tasks))
        wall = time.perf_counter() - t0
    _assert_ok(rows)
    return wall


def _warm_once(task: dict) -> None:
    """One run, then a pause, so that each pool process takes exactly one warm-up run."""
    sweep_worker.execute_run(task)
    time.sleep(2.0)


def _run_row(task: dict) -> dict:
    return sweep_worker.execute_run(task)["row"]


def _assert_ok(rows: list[dict]) -> None:
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--master", default="fmpy", choices=sweep_schema.MASTERS)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--iterations",
        type=int,
        default=4,
        help="balancing iterations per run (default 4, the paper's)",
    )
    args = ap.parse_args(argv)
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = sweep_file(tmp, args.master, args.runs, args.iterations)
        sweep = sw.load_sweep(path)
        runs = sweep_expand.expand(sweep)
        warm = sweep_worker.execute_run(runs[0].task())  # also fills the FMU build cache
        assert warm["row"]["status"] == "ok", warm["row"]["error"]
        t_cli_seq = command_s(path, tmp / "cli-0", 0)
        t_cli = command_s(path, tmp / "cli-w", args.workers)

        t0 = time.perf_counter()
        seq = [_run_row(r.task()) for r in runs]
        t_seq = time.perf_counter() - t0
        _assert_ok(seq)

        t0 = time.perf_counter()
        outcome = sw.run_sweep(sweep, tmp / "out", workers=args.workers, progress=False)
        t_cluster = time.perf_counter() - t0
        assert not outcome.failed, [r["error"] for r in outcome.failed]
        same = all(a["std_reduction"] == b["std_reduction"] for a, b in zip(seq, outcome.rows))

        t_pool = warm_pool_s([r.task() for r in runs], args.workers)

        t0 = time.perf_counter()
        with sweep_cluster.DaskClient(workers=args.workers) as client:
            t_start = time.perf_counter() - t0
            t_task = dispatch_s(client)
            # the same sweep on this cluster once every worker has done one run (a cluster
            # kept running between sweeps, `powerbalance sweep --scheduler ADDRESS`)
            client.gather(
                [
                    client.submit(sweep_worker.execute_run, runs[0].task(), pure=False, workers=[a])
                    for a in client.scheduler_info()["workers"]
                ]
            )
            t0 = time.perf_counter()
            warm_outcome = sw.run_sweep(
                sweep, tmp / "out-warm", scheduler=client.scheduler.address, progress=False
            )
            t_warm = time.perf_counter() - t0
            assert not warm_outcome.failed, [r["error"] for r in warm_outcome.failed]
    n, w = len(runs), args.workers
    per_run = t_seq / n
    overhead = (w * t_cluster - t_seq) / n
    print(
        f"sweep of {n} runs (master {args.master}, {args.iterations} balancing iterations "
        f"each) on {w} worker processes; load average {load_before:.1f} before, "
        f"{os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores"
    )
    print(
        f"  end to end, `powerbalance sweep` (new process, imports, table and figures "
        f"included): --workers 0 {t_cli_seq:.2f} s, --workers {w} {t_cli:.2f} s: "
        f"{t_cli_seq / t_cli:.2f} x (target >= 1.7 x)"
    )
    print(
        "  stricter: the runs one after another in this process, warm (imports done, no "
        "table or figures), against the sweep on a fresh cluster:"
    )
    print(f"  one after another, one process : {t_seq:8.2f} s  ({per_run:.2f} s per run)")
    print(
        f"  dask LocalCluster, {w} workers  : {t_cluster:8.2f} s  "
        f"({sum(r['run_wall_s'] for r in outcome.rows) / n:.2f} s per run on a worker)"
    )
    print(f"  speed-up                       : {t_seq / t_cluster:8.2f} x")
    print(
        f"  cluster overhead per run       : {overhead:8.2f} worker-s "
        f"({100 * overhead / per_run:.0f} % of a run) = (workers x sweep - sequential) / runs"
    )
    print(
        f"    of which: cluster start {outcome.cluster_s:.2f} s once (forkserver imports "
        f"included; {t_start:.2f} s for a further cluster), a worker's first run "
        f"{cold_start_s(outcome.rows):+.2f} CPU-s over its later ones, "
        f"dispatch {1e3 * t_task:.1f} ms per task"
    )
    cpu_seq = sum(r["run_cpu_s"] for r in seq) / n
    cpu_cluster = sum(r["run_cpu_s"] for r in outcome.rows) / n
    print(
        f"  CPU time per run               : {cpu_seq:8.2f} s in one process, "
        f"{cpu_cluster:.2f} s on a worker (wall above minus CPU = waiting for a core)"
    )
    # On a machine shared with other work the wall times include waiting for a core; the
    # CPU times do not. With a core per worker the sweep would take about this long:
    idle = t_start + sum(r["run_cpu_s"] for r in outcome.rows) / w
    print(
        f"  speed-up with a free core per worker (from the CPU times: cluster start + "
        f"worker CPU / {w}): {cpu_seq * n / idle:.2f} x"
    )
    print(
        f"  the same sweep on that cluster kept running, workers warm (--scheduler): "
        f"{t_warm:.2f} s, {t_seq / t_warm:.2f} x"
    )
    print(
        f"  ceiling: the same runs on {w} plain processes already warm (no dask, no start-up): "
        f"{t_pool:.2f} s, {t_seq / t_pool:.2f} x"
    )
    print(f"  identical std_reduction per run: {same}")


if __name__ == "__main__":
    main()
