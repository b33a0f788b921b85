"""Scenario sweeps on dask.distributed: sweep files, expansion into runs, resumable execution.

A sweep file (TOML) names a base scenario (a shipped name or a path) and the scenario keys
to vary, as a grid (lists of values, every combination) and/or Monte Carlo draws
(distributions with a seed). Every run is one scenario, keyed by a hash of its full
resolved parameters; a sweep started again skips the runs whose results are complete and
reruns the failed or missing ones. Runs execute on a ``dask.distributed`` cluster: a
``LocalCluster`` of worker processes (the FMUs are Python and share one GIL, so threads
would gain nothing) or an existing cluster given by its scheduler address.

File layout::

    [sweep]
    scenario = "paper"      # base scenario: shipped name or path (relative to this file)
    master = "monolithic"   # fmpy | libcosim | monolithic (default fmpy)
    name = "..."            # default: the file name without .toml
    draws = 16              # Monte Carlo draws (needs [random]); each grid point gets all
    seed = 2026             # seed of the draws (needs [random])

    [set]                   # scenario keys fixed for every run
    controller.iterations = 2

    [grid]                  # scenario key = list of values; runs = every combination
    controller.mu = [0.3, 0.5, 1.0]

    [random]                # scenario key = distribution; one value per draw
    injectors.spread = { distribution = "uniform", low = 0.02, high = 0.06 }

Distributions: ``uniform`` (low, high), ``normal`` (mean, std), ``integers`` (low, high,
both included), ``choice`` (values). Runs = grid points x draws (each grid point sees the
same draws, so grid values are compared on the same random cases).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import difflib
import hashlib
import itertools
import json
import os
import re
import socket
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from fmus.exit_guard import is_pythonfmu_resources
from orchestrator import scenario as scn
from orchestrator import sweep_results
from orchestrator.cosim.atomic import atomic_write
from orchestrator.errors import InputError

SWEEP_DIR = Path(str(resources.files("orchestrator") / "sweeps"))
MASTERS = ("fmpy", "libcosim", "monolithic")
DEFAULT_MASTER = "fmpy"
#: Seconds to wait for an existing scheduler before giving up with an InputError.
CONNECT_TIMEOUT_S = 10.0
SECTIONS = ("sweep", "set", "grid", "random")
HEAD_KEYS = ("scenario", "master", "name", "draws", "seed")
#: Scenario fields that name or describe a run but do not change its result (not hashed).
_NOT_HASHED = ("name", "description", "source")


@dataclass(frozen=True)
class Distribution:
    """A Monte Carlo distribution of one scenario key.

    kind : "uniform" (low, high), "normal" (mean, std), "integers" (low, high, inclusive)
        or "choice" (values).
    """

    kind: str
    params: dict

    REQUIRED = {
        "uniform": ("low", "high"),
        "normal": ("mean", "std"),
        "integers": ("low", "high"),
        "choice": ("values",),
    }

    def sample(self, rng: np.random.Generator, n: int) -> list:
        """n draws as plain Python values (float, int or the chosen values)."""
        p = self.params
        if self.kind == "uniform":
            return [float(x) for x in rng.uniform(p["low"], p["high"], n)]
        if self.kind == "normal":
            return [float(x) for x in rng.normal(p["mean"], p["std"], n)]
        if self.kind == "integers":
            return [int(x) for x in rng.integers(p["low"], p["high"], n, endpoint=True)]
        return [p["values"][i] for i in rng.integers(0, len(p["values"]), n)]


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file.

    scenario : base scenario file (resolved path); base : its parsed TOML table.
    fixed, grid, random : scenario key path -> value, list of values, Distribution.
    """

    name: str
    source: str
    scenario: str
    base: dict
    master: str = DEFAULT_MASTER
    fixed: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)
    draws: int = 1
    seed: int | None = None

    @property
    def varied(self) -> list[str]:
        """Key paths that vary between runs, grid first, in file order."""
        return list(self.grid) + [k for k in self.random if k not in self.grid]


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its key, its varied values and its scenario table."""

    index: int
    key: str
    params: dict  # varied key path -> value (plus "draw" for Monte Carlo)
    scenario: dict  # the base scenario's table with every override applied
    master: str
    name: str
    base_dir: str  # relative paths in `scenario` resolve against this folder

    def task(self) -> dict:
        """What a worker needs (plain data, picklable)."""
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------- loading


def sweep_names() -> list[str]:
    """Names of the shipped sweeps, sorted."""
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))


def resolve_sweep_path(name_or_path: str | Path) -> Path:
    """The file of a shipped sweep name, or the given path; InputError if neither."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or "/" in text or path.exists():
        if not path.is_file():
            raise InputError(f"sweep file not found: {path}")
        return path
    if text in sweep_names():
        return SWEEP_DIR / f"{text}.toml"
    raise InputError(
        f"unknown sweep {text!r}{_did_you_mean(text, sweep_names())} "
        f"(shipped: {', '.join(sweep_names())}; or give a path to a .toml file)"
    )


def load_sweep(name_or_path: str | Path) -> Sweep:
    """Load and validate a sweep file: structure, distributions and scenario key paths.

    Raises
    ------
    InputError
        Listing every problem, one per line, each with its key path in the sweep file
        (``grid.controller.mux: unknown scenario key; did you mean 'controller.mu'?``).
        The values themselves are checked per run by the scenario loader: a value out of
        range fails that run only (a Monte Carlo draw may leave the allowed range).
    """
    path = resolve_sweep_path(name_or_path)
    data = scn.read_toml(path)
    problems: list[str] = []
    for key in data:
        if key not in SECTIONS:
            problems.append(
                f"{key}: unknown section{_did_you_mean(key, SECTIONS)} "
                f"(allowed: {', '.join(f'[{s}]' for s in SECTIONS)})"
            )
    head = _table(data, "sweep", problems)
    for key in head:
        if key not in HEAD_KEYS:
            problems.append(
                f"sweep.{key}: unknown key{_did_you_mean(key, HEAD_KEYS)} "
                f"(allowed: {', '.join(HEAD_KEYS)})"
            )
    base_path, base = _base_scenario(head, path.parent, problems)
    master = head.get("master", DEFAULT_MASTER)
    if master not in MASTERS:
        problems.append(
            f"sweep.master: must be one of {', '.join(map(repr, MASTERS))}, got {master!r}"
        )
    name = head.get("name", path.stem)
    if not isinstance(name, str) or not re.fullmatch(r"[\w.-]+", name):
        problems.append(
            f"sweep.name: must be a non-empty string of letters, digits, '_', "
            f"'-', '.', got {name!r}"
        )
    fixed = _leaves(_table(data, "set", problems), "set", problems)
    grid = _leaves(_table(data, "grid", problems), "grid", problems)
    random_raw = _leaves(
        _table(data, "random", problems),
        "random",
        problems,
        stop=lambda v: isinstance(v, dict) and "distribution" in v,
    )
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            problems.append(f"grid.{key}: must be a non-empty list of values, got {values!r}")
    random = {}
    for key, spec in random_raw.items():
        dist = _distribution(f"random.{key}", spec, problems)
        if dist is not None:
            random[key] = dist
    for section, keys in (("set", fixed), ("grid", grid), ("random", random_raw)):
        for key in keys:
            _check_scenario_key(f"{section}.{key}", key, problems)
    for key in set(grid) & set(random_raw):
        problems.append(f"random.{key}: also varied in [grid]; vary a key in one section")
    for key in set(fixed) & (set(grid) | set(random_raw)):
        problems.append(f"set.{key}: also varied in [grid] or [random]")
    draws, seed = head.get("draws"), head.get("seed")
    if random_raw:
        if not (isinstance(draws, int) and not isinstance(draws, bool) and draws >= 1):
            problems.append(f"sweep.draws: must be an integer >= 1 with [random], got {draws!r}")
        if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
            problems.append(
                f"sweep.seed: must be an integer >= 0 with [random] (the draws "
                f"must be reproducible), got {seed!r}"
            )
    else:
        for key, value in (("draws", draws), ("seed", seed)):
            if value is not None:
                problems.append(f"sweep.{key}: only meaningful with a [random] section")
        draws, seed = 1, None
    if problems:
        raise InputError(
            f"{path}: {len(problems)} problem{'s' * (len(problems) > 1)}:\n"
            + "\n".join(f"  {p}" for p in problems)
        )
    return Sweep(
        name=name,
        source=str(path),
        scenario=str(base_path),
        base=base,
        master=master,
        fixed=fixed,
        grid=grid,
        random=random,
        draws=draws,
        seed=seed,
    )


def _did_you_mean(word: str, candidates) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _table(data: dict, key: str, problems: list[str]) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        problems.append(f"{key}: must be a table [{key}], got {value!r}")
        return {}
    return value


def _leaves(table: dict, prefix: str, problems: list[str], stop=lambda v: False) -> dict:
    """Flatten nested TOML tables into dotted key paths (``controller.mu``)."""
    out = {}

    def walk(node: dict, path: tuple):
        for key, value in node.items():
            here = path + (key,)
            if isinstance(value, dict) and not stop(value):
                if not value:
                    problems.append(f"{prefix}.{'.'.join(here)}: empty table")
                walk(value, here)
            else:
                out[".".join(here)] = value

    walk(table, ())
    return out


def _base_scenario(head: dict, folder: Path, problems: list[str]) -> tuple[Path | None, dict]:
    if "scenario" not in head:
        problems.append(
            "sweep.scenario: missing; name a shipped scenario "
            f"({', '.join(scn.scenario_names())}) or a path to a .toml file"
        )
        return None, {}
    value = head["scenario"]
    if not isinstance(value, str) or not value:
        problems.append(f"sweep.scenario: must be a scenario name or path, got {value!r}")
        return None, {}
    candidate = folder / value
    try:
        path = scn.resolve_scenario_path(candidate if candidate.is_file() else value)
        base = scn.read_toml(path)
    except InputError as exc:
        problems.append(f"sweep.scenario: {exc}")
        return None, {}
    return path.resolve(), base


def _check_scenario_key(where: str, key: str, problems: list[str]) -> None:
    parts = key.split(".")
    known = [f"{s}.{f.name}" for s, cls in scn.SECTIONS.items() for f in dataclasses.fields(cls)]
    if len(parts) == 2 and parts[0] in scn.SECTIONS and key in known:
        return
    problems.append(
        f"{where}: unknown scenario key {key!r}{_did_you_mean(key, known)} "
        "(a sweep varies keys of the form section.key, e.g. controller.mu)"
    )


def _distribution(where: str, spec, problems: list[str]) -> Distribution | None:
    if not isinstance(spec, dict):
        problems.append(f"{where}: must be a table {{ distribution = ..., ... }}, got {spec!r}")
        return None
    kind = spec.get("distribution")
    if kind not in Distribution.REQUIRED:
        problems.append(
            f"{where}.distribution: must be one of "
            f"{', '.join(map(repr, Distribution.REQUIRED))}, got {kind!r}"
        )
        return None
    required = Distribution.REQUIRED[kind]
    params = {k: v for k, v in spec.items() if k != "distribution"}
    bad = len(problems)
    for k in params:
        if k not in required:
            problems.append(
                f"{where}.{k}: not a parameter of {kind!r} (it takes {', '.join(required)})"
            )
    for k in required:
        if k not in params:
            problems.append(
                f"{where}.{k}: missing (distribution {kind!r} takes {', '.join(required)})"
            )
    if len(problems) > bad:
        return None
    if kind == "choice":
        if not isinstance(params["values"], list) or not params["values"]:
            problems.append(f"{where}.values: must be a non-empty list, got {params['values']!r}")
    else:
        integer = kind == "integers"
        for k in required:
            v = params[k]
            ok = isinstance(v, int) if integer else isinstance(v, (int, float))
            if isinstance(v, bool) or not ok or not np.isfinite(v):
                want = "an integer" if integer else "a finite number"
                problems.append(f"{where}.{k}: must be {want}, got {v!r}")
        if len(problems) == bad:
            a, b = params[required[0]], params[required[1]]
            if kind == "normal" and b < 0:
                problems.append(f"{where}.std: must be >= 0, got {b!r}")
            elif kind != "normal" and a > b:
                problems.append(f"{where}.high: must be >= low = {a!r}, got {b!r}")
    return Distribution(kind, params) if len(problems) == bad else None


# ----------------------------------------------------------------------------- expansion


def expand(sweep: Sweep) -> list[Run]:
    """The sweep's runs: every grid combination x every Monte Carlo draw, in file order."""
    grid_points = [
        dict(zip(sweep.grid, values)) for values in itertools.product(*sweep.grid.values())
    ]
    if sweep.random:
        rng = np.random.default_rng(sweep.seed)
        columns = {key: dist.sample(rng, sweep.draws) for key, dist in sweep.random.items()}
        draws = [dict(draw=d, **{k: columns[k][d] for k in columns}) for d in range(sweep.draws)]
    else:
        draws = [{}]
    base_dir = str(Path(sweep.scenario).parent)
    runs = []
    for index, (point, draw) in enumerate(itertools.product(grid_points, draws)):
        params = {**point, **draw}
        table = copy.deepcopy(sweep.base)
        for key, value in itertools.chain(
            sweep.fixed.items(), point.items(), ((k, v) for k, v in draw.items() if k != "draw")
        ):
            _set_path(table, key, value)
        key = run_key(table, sweep.master, base_dir)
        runs.append(
            Run(
                index=index,
                key=key,
                params=params,
                scenario=table,
                master=sweep.master,
                name=f"{sweep.name}-{key}",
                base_dir=base_dir,
            )
        )
    return runs


def _set_path(table: dict, path: str, value) -> None:
    *parents, leaf = path.split(".")
    node = table
    for p in parents:
        node = node.setdefault(p, {})
    if leaf == "spread" and parents == ["injectors"]:
        node.pop("gain", None)  # a random spread replaces explicit gains
    node[leaf] = value


def resolved_parameters(table: dict, base_dir: str | Path) -> dict:
    """Every scenario parameter of a run, defaults included (validates: InputError)."""
    scenario = scn.scenario_from_dict(table, base_dir=Path(base_dir))
    full = dataclasses.asdict(scenario)
    for key in _NOT_HASHED:
        full.pop(key, None)
    return full


def run_key(table: dict, master: str, base_dir: str | Path) -> str:
    """The run's key: 16 hex digits of SHA-256 over its full resolved parameters and master.

    Defaults are filled in first, so a key set to its default value hashes like an absent
    one. A table that does not validate is hashed as given (the run will fail and record why).
    """
    try:
        params = resolved_parameters(table, base_dir)
    except InputError:
        params = {"unvalidated": table, "base_dir": str(base_dir)}
    text = json.dumps(
        {"scenario": params, "master": master}, sort_keys=True, separators=(",", ":"), default=str
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- one run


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
        from orchestrator import run as runner

        scenario = scn.scenario_from_dict(
            task["scenario"],
            name=task["name"],
            source=task["name"],
            base_dir=Path(task["base_dir"]),
        )
        with tempfile.TemporaryDirectory(prefix="powerbalance-sweep-") as tmp:
            runner.run_scenario(
                scenario, Path(tmp), master=task["master"], progress=False, figures=False
            )
            summary = json.loads((Path(tmp) / "summary.json").read_text(encoding="utf-8"))
        row = sweep_results.ok_row(task, summary)
    except Exception as exc:  # a failed run is a result, not a crash of the sweep
        row = sweep_results.failed_row(task, f"{type(exc).__name__}: {exc}")
        summary = None
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["run_wall_s"] = time.perf_counter() - started
    row["run_cpu_s"] = time.process_time() - cpu
    return {"row": row, "summary": summary}


# ----------------------------------------------------------------------------- the sweep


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


def run_dir(out: Path, key: str) -> Path:
    """Folder of one run's files: DIR/runs/<key>/."""
    return Path(out) / "runs" / key


def is_complete(out: Path, key: str) -> bool:
    """A run is complete when its row says ok and its summary.json is there."""
    folder = run_dir(out, key)
    try:
        row = json.loads((folder / "row.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return row.get("status") == "ok" and (folder / "summary.json").is_file()


def _store(out: Path, result: dict) -> dict:
    """Write a run's summary.json, then its row.json (last: its presence marks the end)."""
    row = result["row"]
    folder = run_dir(out, row["run_key"])
    folder.mkdir(parents=True, exist_ok=True)
    if result["summary"] is not None:
        _write_json(folder / "summary.json", result["summary"])
    else:
        (folder / "summary.json").unlink(missing_ok=True)
    _write_json(folder / "row.json", row)
    return row


def _row_of(out: Path, run: Run) -> dict:
    """The stored row of a run, with this run's own index and parameters (runs with
    identical parameters share one result folder)."""
    row = json.loads((run_dir(out, run.key) / "row.json").read_text(encoding="utf-8"))
    row = {k: v for k, v in row.items() if "." not in k and k != "draw"}
    return {**row, "index": run.index, **run.params}


def _write_json(path: Path, obj) -> None:
    """Write `obj` as indented JSON to `path` atomically (orchestrator.cosim.atomic)."""
    text = json.dumps(obj, indent=2, default=str) + "\n"
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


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
    import multiprocessing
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
        import dask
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


def _on_dask(client, todo: list[Run]):
    """(run, result) of every run in `todo` executed on the cluster, as they finish; a run
    whose worker died is a failed result. Once fewer runs are left than the cluster has
    threads, a core is idle: the table and figure writers are imported meanwhile."""
    from dask.distributed import as_completed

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
    from tqdm import tqdm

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
                results = _on_dask(client, todo)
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
                row = _store(out, result)
                executed.append(run.key)
                failed += row["status"] != "ok"
                bar.set_postfix(failed=failed)
                bar.update(1)
    rows = [_row_of(out, r) for r in runs]
    files = sweep_results.write_results(rows, sweep.varied, out)
    return SweepOutcome(
        rows=rows,
        executed=executed,
        skipped=skipped,
        files=files,
        wall_s=time.perf_counter() - started,
        cluster_s=cluster_s,
    )


# ----------------------------------------------------------------------------- command line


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
