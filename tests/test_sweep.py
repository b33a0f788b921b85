"""Scenario sweeps: sweep files, expansion, run keys, and sweeps on a real dask LocalCluster.

The cluster tests run tiny scenarios (monolithic master, one balancing iteration, a few
engine cycles) on 2 worker processes, without mocks.
"""

import json
import textwrap

import numpy as np
import pyarrow.csv
import pyarrow.parquet
import pytest

from orchestrator import sweep as sw
from orchestrator import sweep_cli, sweep_cluster, sweep_expand, sweep_schema, sweep_store
from orchestrator.errors import InputError
from orchestrator.scenario import ControllerSection


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# ----------------------------------------------------------------------------- the file


def test_shipped_sweeps_load_and_expand_to_distinct_runs():
    counts = {}
    for name in sweep_schema.sweep_names():
        runs = sweep_expand.expand(sw.load_sweep(name))
        assert len({r.key for r in runs}) == len(runs)
        for run in runs:  # every run is a valid scenario
            sweep_expand.resolved_parameters(run.scenario, run.base_dir)
        counts[name] = len(runs)
    assert counts == {"injector-spread": 3 * 16, "methods": 3 * 3 * 2}


def test_every_problem_of_a_sweep_file_is_reported_with_its_key_path(tmp_path):
    path = _write(
        tmp_path,
        """
        [sweep]
        scenario = "paper"
        master = "fmpi"
        draws = 0
        sed = 1
        [grid]
        controller.mux = [0.5]
        engine.load = 0.5
        [random]
        injectors.spread = { distribution = "uniform", low = 0.05, high = 0.01 }
        injectors.seed = { distribution = "poisson", lam = 3 }
        controller.method = { distribution = "choice", value = ["diagonal"] }
        [rnd]
        """,
    )
    with pytest.raises(InputError) as info:
        sw.load_sweep(path)
    text = str(info.value)
    for expected in [
        "sweep.master: must be one of 'fmpy', 'libcosim', 'monolithic', got 'fmpi'",
        "sweep.draws: must be an integer >= 1",
        "sweep.seed: must be an integer >= 0",
        "sweep.sed: unknown key; did you mean 'seed'?",
        "grid.controller.mux: unknown scenario key 'controller.mux'; did you mean 'controller.mu'?",
        "grid.engine.load: must be a non-empty list of values, got 0.5",
        "random.injectors.spread.high: must be >= low = 0.05, got 0.01",
        "random.injectors.seed.distribution: must be one of",
        "random.controller.method.value: not a parameter of 'choice'",
        "random.controller.method.values: missing",
        "rnd: unknown section; did you mean 'random'?",
    ]:
        assert expected in text, expected
    assert text.count("\n  ") == 11


def test_base_scenario_must_exist(tmp_path):
    path = _write(tmp_path, '[sweep]\nscenario = "papr"\n[grid]\ncontroller.mu = [0.5]\n')
    with pytest.raises(
        InputError,
        match=r"sweep.scenario: unknown scenario 'papr'; did you "
        r"mean 'paper'\?",
    ):
        sw.load_sweep(path)
    with pytest.raises(InputError, match="unknown sweep 'nope'"):
        sw.load_sweep("nope")


def test_run_key_hashes_the_resolved_parameters(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text("[controller]\niterations = 1\n")
    defaults = ControllerSection()
    mu, other = defaults.mu, defaults.mu / 2
    path = _write(
        tmp_path,
        f"""
        [sweep]
        scenario = "base.toml"
        master = "monolithic"
        [grid]
        controller.mu = [{mu}, {other}, {mu}]
        controller.method = ["{defaults.method}"]
        """,
    )
    runs = sweep_expand.expand(sw.load_sweep(path))
    assert [r.params["controller.mu"] for r in runs] == [mu, other, mu]
    # The default mu and method: the same key as a table that leaves them out.
    assert (
        runs[0].key
        == runs[2].key
        == sweep_expand.run_key({"controller": {"iterations": 1}}, "monolithic", tmp_path)
    )
    assert runs[1].key != runs[0].key
    assert sweep_expand.run_key(runs[0].scenario, "fmpy", tmp_path) != runs[0].key
    assert runs[0].scenario == {
        "controller": {"iterations": 1, "mu": mu, "method": defaults.method}
    }


@pytest.mark.slow
def test_monte_carlo_draws_are_reproducible_and_within_their_bounds(tmp_path):
    text = """
        [sweep]
        scenario = "paper"
        draws = 200
        seed = {seed}
        [grid]
        controller.mu = [0.4, 0.6]
        [random]
        injectors.spread = {{ distribution = "uniform", low = 0.02, high = 0.06 }}
        injectors.seed = {{ distribution = "integers", low = 3, high = 5 }}
        engine.load = {{ distribution = "normal", mean = 0.5, std = 0.01 }}
        controller.method = {{ distribution = "choice", values = ["diagonal", "full-A"] }}
        """
    runs = sweep_expand.expand(sw.load_sweep(_write(tmp_path, text.format(seed=7))))
    again = sweep_expand.expand(sw.load_sweep(_write(tmp_path, text.format(seed=7), "t.toml")))
    other = sweep_expand.expand(sw.load_sweep(_write(tmp_path, text.format(seed=8), "u.toml")))
    assert len(runs) == 400
    assert [r.params for r in runs] == [r.params for r in again]
    assert [r.params for r in runs] != [r.params for r in other]
    first, second = runs[:200], runs[200:]
    # Each grid point sees the same draws.
    assert [{k: v for k, v in r.params.items() if k != "controller.mu"} for r in first] == [
        {k: v for k, v in r.params.items() if k != "controller.mu"} for r in second
    ]
    spread = np.array([r.params["injectors.spread"] for r in first])
    seeds = {r.params["injectors.seed"] for r in first}
    load = np.array([r.params["engine.load"] for r in first])
    assert spread.min() >= 0.02 and spread.max() <= 0.06
    assert seeds == {3, 4, 5}
    assert abs(load.mean() - 0.5) < 0.003 and 0.007 < load.std() < 0.013
    assert {r.params["controller.method"] for r in first} == {"diagonal", "full-A"}
    assert all("gain" not in r.scenario.get("injectors", {}) for r in runs)


# ----------------------------------------------------------------------------- the cluster


@pytest.mark.slow
def test_bad_cluster_arguments_are_input_errors(tmp_path, capsys):
    assert _sweep_cli(["nope", "--out", str(tmp_path)]) == 2
    assert "unknown sweep 'nope'" in capsys.readouterr().err
    sweep = sw.load_sweep(
        _write(tmp_path, '[sweep]\nscenario = "paper"\n[grid]\ncontroller.mu = [0.5]\n')
    )
    with pytest.raises(
        InputError,
        match=r"--workers: must be an integer >= 0 \(0: the runs "
        r"one after another in this process\), got -1",
    ):
        sw.run_sweep(sweep, tmp_path / "out", workers=-1, progress=False)
    with pytest.raises(InputError, match="--workers 0: .* does not go with --scheduler"):
        sw.run_sweep(sweep, tmp_path / "out", workers=0, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(InputError, match="--scheduler: must be a dask scheduler address"):
        sw.run_sweep(sweep, tmp_path / "out", scheduler="no address", progress=False)
    with pytest.raises(InputError, match="--workers: applies to the local cluster only"):
        sw.run_sweep(sweep, tmp_path / "out", workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(
        InputError,
        match=r"--scheduler: cannot reach a dask scheduler at "
        r"'tcp://127.0.0.1:1' within 1 s",
    ):
        sw.run_sweep(
            sweep,
            tmp_path / "out",
            scheduler="tcp://127.0.0.1:1",
            progress=False,
            connect_timeout_s=1,
        )


TINY = """
    [sweep]
    scenario = "paper"
    master = "monolithic"
    [set]
    controller.iterations = 1
    controller.settle_cycles = 1
    controller.average_cycles = 2
    [grid]
    controller.mu = [0.5, 2.5, 1.0]     # 2.5 is outside (0, 2): that run must fail alone
    """


def _sweep_cli(argv):
    import argparse

    parser = argparse.ArgumentParser()
    sweep_cli.add_sweep_subcommand(parser.add_subparsers())
    args = parser.parse_args(["sweep", *argv])
    return args.func(args)


@pytest.mark.slow
def test_sweep_on_a_local_cluster_records_every_run_and_resumes(tmp_path, capsys):
    from dask.distributed import LocalCluster

    path = _write(tmp_path, TINY)
    out = tmp_path / "out"
    sweep = sw.load_sweep(path)
    first = sw.run_sweep(sweep, out, workers=2, progress=False)

    # All rows present, in run order; the bad run failed with its reason, the others ran.
    assert [r["index"] for r in first.rows] == [0, 1, 2]
    assert [r["controller.mu"] for r in first.rows] == [0.5, 2.5, 1.0]
    assert [r["status"] for r in first.rows] == ["ok", "failed", "ok"]
    bad = first.rows[1]
    assert "controller.mu" in bad["error"] and "2.5" in bad["error"]
    assert bad.get("std_reduction") is None
    assert sorted(first.executed) == sorted(r["run_key"] for r in first.rows)
    assert len({r["worker"] for r in first.rows}) >= 1
    for row in (first.rows[0], first.rows[2]):
        summary = json.loads(
            (sweep_store.run_dir(out, row["run_key"]) / "summary.json").read_text()
        )
        assert summary["controller"]["mu"] == row["controller.mu"]
        assert row["std_reduction"] == pytest.approx(summary["std_reduction"], rel=1e-12)
        assert 0.0 < row["std_reduction"] <= 1.0
        assert row["true_std_reduction"] == summary["true_std_reduction"]
        assert row["final_true_spread"] == summary["iterations"][-1]["true_spread"]
        assert row["true_spread_worse"] is summary["true_spread_worse"]
        assert row["final_std_unbalance_J"] < row["initial_std_unbalance_J"]
        assert row["real_time_factor"] > 0
        assert any(k.startswith("order_") for k in row)
    assert not (sweep_store.run_dir(out, bad["run_key"]) / "summary.json").exists()

    # The table, in both formats, and the figures.
    parquet = pyarrow.parquet.read_table(out / "results.parquet").to_pylist()
    csv = pyarrow.csv.read_csv(out / "results.csv").to_pylist()
    for table in (parquet, csv):
        assert [r["status"] for r in table] == ["ok", "failed", "ok"]
        assert [r["run_key"] for r in table] == [r["run_key"] for r in first.rows]
        assert table[0]["std_reduction"] == pytest.approx(first.rows[0]["std_reduction"])
    assert (out / "figures" / "reduction_distribution.png").stat().st_size > 1000
    assert (out / "figures" / "reduction_vs_controller.mu.png").stat().st_size > 1000

    # Resumed on an existing cluster given by address: the complete runs are skipped, only
    # the failed one runs again (and fails again); the progress bar starts at 2 of 3.
    ok_keys = [first.rows[0]["run_key"], first.rows[2]["run_key"]]
    stamps = {k: (sweep_store.run_dir(out, k) / "summary.json").stat().st_mtime_ns for k in ok_keys}
    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    try:
        again = sw.run_sweep(sweep, out, scheduler=cluster.scheduler_address)
        assert again.executed == [bad["run_key"]]
        assert sorted(again.skipped) == sorted(ok_keys)
        assert stamps == {
            k: (sweep_store.run_dir(out, k) / "summary.json").stat().st_mtime_ns for k in ok_keys
        }
        assert [r["status"] for r in again.rows] == ["ok", "failed", "ok"]
        assert "3/3" in capsys.readouterr().err

        # A missing run is run again; through the command line, which exits 1 (a run failed).
        import shutil

        shutil.rmtree(sweep_store.run_dir(out, ok_keys[1]))
        assert (
            _sweep_cli([str(path), "--out", str(out), "--scheduler", cluster.scheduler_address])
            == 1
        )
        printed = capsys.readouterr().out
        assert "3 runs: 2 run now, 1 already complete; 2 ok, 1 failed" in printed
        assert "controller.mu" in printed
    finally:
        cluster.close()
    assert (sweep_store.run_dir(out, ok_keys[1]) / "summary.json").is_file()


@pytest.mark.slow
def test_a_sweep_without_failures_resumes_to_nothing(tmp_path):
    path = _write(tmp_path, TINY.replace("[0.5, 2.5, 1.0]", "[0.8]"))
    out = tmp_path / "out"
    assert _sweep_cli([str(path), "--out", str(out), "--workers", "1"]) == 0
    again = sw.run_sweep(sw.load_sweep(path), out, workers=1, progress=False)
    assert again.executed == [] and len(again.skipped) == 1
    assert again.rows[0]["status"] == "ok"


@pytest.mark.slow
def test_workers_0_runs_the_same_sweep_in_this_process_without_dask(tmp_path):
    # the same rows, results and figures as on the cluster (test above), one run after
    # another in this process
    import os

    out = tmp_path / "out"
    outcome = sw.run_sweep(sw.load_sweep(_write(tmp_path, TINY)), out, workers=0, progress=False)
    assert [r["status"] for r in outcome.rows] == ["ok", "failed", "ok"]
    assert "2.5" in outcome.rows[1]["error"]
    assert {r["worker"] for r in outcome.rows} == {f"{os.uname().nodename}:{os.getpid()}"}
    assert outcome.cluster_s == 0.0
    assert [r["status"] for r in pyarrow.csv.read_csv(out / "results.csv").to_pylist()] == [
        "ok",
        "failed",
        "ok",
    ]
    assert (out / "figures" / "reduction_vs_controller.mu.png").stat().st_size > 1000


def _worker_state():
    import os
    import sys

    # the environment the forkserver (the worker's parent) started with, in which it
    # imported numpy and so fixed OpenBLAS's thread count (Linux)
    with open(f"/proc/{os.getppid()}/environ", "rb") as f:
        start_env = dict(item.split(b"=", 1) for item in f.read().split(b"\0") if b"=" in item)
    return {
        "path": list(sys.path),
        "blas_threads": start_env.get(b"OPENBLAS_NUM_THREADS"),
        "preloaded": sorted(m for m in sweep_cluster.WORKER_IMPORTS if m in sys.modules),
    }


@pytest.mark.slow
def test_local_workers_do_not_inherit_the_resources_of_loaded_fmus(tmp_path, monkeypatch):
    # A pythonfmu FMU run in this process leaves its resources/ folder (copies of models,
    # fmus and pythonfmu without binaries) first on sys.path; local workers must not see it.
    # They come from a forkserver that has imported what a run needs, with one BLAS thread
    # (as dask sets for the workers it spawns).
    import sys

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    resources = tmp_path / "resources"
    resources.mkdir()
    (resources / "slavemodule.txt").write_text("PowerBalancePlant")
    sys.path.insert(0, str(resources))
    try:
        with sweep_cluster.DaskClient(workers=1) as client:
            (state,) = client.run(_worker_state).values()
        assert state["path"] and all(str(resources) not in p for p in state["path"])
        assert sys.path[0] == str(resources)
    finally:
        sys.path.remove(str(resources))
    assert state["preloaded"] == sorted(sweep_cluster.WORKER_IMPORTS)
    assert state["blas_threads"] == b"1"
