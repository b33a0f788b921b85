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
from orchestrator.errors import InputError


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# ----------------------------------------------------------------------------- the file

def test_shipped_sweeps_load_and_expand_to_distinct_runs():
    counts = {}
    for name in sw.sweep_names():
        runs = sw.expand(sw.load_sweep(name))
        assert len({r.key for r in runs}) == len(runs)
        counts[name] = len(runs)
    assert counts == {"injector-spread": 3 * 16, "methods": 3 * 3 * 2}


def test_every_problem_of_a_sweep_file_is_reported_with_its_key_path(tmp_path):
    path = _write(tmp_path, """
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
        """)
    with pytest.raises(InputError) as info:
        sw.load_sweep(path)
    text = str(info.value)
    for expected in ["sweep.master: must be one of 'fmpy', 'libcosim', 'monolithic', got 'fmpi'",
                     "sweep.draws: must be an integer >= 1",
                     "sweep.seed: must be an integer >= 0",
                     "sweep.sed: unknown key; did you mean 'seed'?",
                     "grid.controller.mux: unknown scenario key 'controller.mux'; did you mean "
                     "'controller.mu'?",
                     "grid.engine.load: must be a non-empty list of values, got 0.5",
                     "random.injectors.spread.high: must be >= low = 0.05, got 0.01",
                     "random.injectors.seed.distribution: must be one of",
                     "random.controller.method.value: not a parameter of 'choice'",
                     "random.controller.method.values: missing",
                     "rnd: unknown section; did you mean 'random'?"]:
        assert expected in text, expected
    assert text.count("\n  ") == 11


def test_base_scenario_must_exist(tmp_path):
    path = _write(tmp_path, '[sweep]\nscenario = "papr"\n[grid]\ncontroller.mu = [0.5]\n')
    with pytest.raises(InputError, match=r"sweep.scenario: unknown scenario 'papr'; did you "
                                         r"mean 'paper'\?"):
        sw.load_sweep(path)
    with pytest.raises(InputError, match="unknown sweep 'nope'"):
        sw.load_sweep("nope")


def test_run_key_hashes_the_resolved_parameters(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text("[controller]\niterations = 1\n")
    path = _write(tmp_path, """
        [sweep]
        scenario = "base.toml"
        master = "monolithic"
        [grid]
        controller.mu = [0.5, 0.7, 0.5]
        controller.method = ["diagonal"]
        """)
    runs = sw.expand(sw.load_sweep(path))
    assert [r.params["controller.mu"] for r in runs] == [0.5, 0.7, 0.5]
    # 0.5 and "diagonal" are the defaults: the same key as a table that leaves them out.
    assert runs[0].key == runs[2].key == sw.run_key({"controller": {"iterations": 1}},
                                                    "monolithic", tmp_path)
    assert runs[1].key != runs[0].key
    assert sw.run_key(runs[0].scenario, "fmpy", tmp_path) != runs[0].key
    assert runs[0].scenario == {"controller": {"iterations": 1, "mu": 0.5,
                                               "method": "diagonal"}}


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
    runs = sw.expand(sw.load_sweep(_write(tmp_path, text.format(seed=7))))
    again = sw.expand(sw.load_sweep(_write(tmp_path, text.format(seed=7), "t.toml")))
    other = sw.expand(sw.load_sweep(_write(tmp_path, text.format(seed=8), "u.toml")))
    assert len(runs) == 400
    assert [r.params for r in runs] == [r.params for r in again]
    assert [r.params for r in runs] != [r.params for r in other]
    first, second = runs[:200], runs[200:]
    # Each grid point sees the same draws.
    assert [{k: v for k, v in r.params.items() if k != "controller.mu"} for r in first] == \
        [{k: v for k, v in r.params.items() if k != "controller.mu"} for r in second]
    spread = np.array([r.params["injectors.spread"] for r in first])
    seeds = {r.params["injectors.seed"] for r in first}
    load = np.array([r.params["engine.load"] for r in first])
    assert spread.min() >= 0.02 and spread.max() <= 0.06
    assert seeds == {3, 4, 5}
    assert abs(load.mean() - 0.5) < 0.003 and 0.007 < load.std() < 0.013
    assert {r.params["controller.method"] for r in first} == {"diagonal", "full-A"}
    assert all("gain" not in r.scenario.get("injectors", {}) for r in runs)


# ----------------------------------------------------------------------------- the cluster

def test_bad_cluster_arguments_are_input_errors(tmp_path):
    sweep = sw.load_sweep(_write(tmp_path, '[sweep]\nscenario = "paper"\n'
                                           '[grid]\ncontroller.mu = [0.5]\n'))
    with pytest.raises(InputError, match="--workers: must be an integer >= 1, got 0"):
        sw.run_sweep(sweep, tmp_path / "out", workers=0, progress=False)
    with pytest.raises(InputError, match="--scheduler: must be a dask scheduler address"):
        sw.run_sweep(sweep, tmp_path / "out", scheduler="no address", progress=False)
    with pytest.raises(InputError, match="--workers: applies to the local cluster only"):
        sw.run_sweep(sweep, tmp_path / "out", workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(InputError, match=r"--scheduler: cannot reach a dask scheduler at "
                                         r"'tcp://127.0.0.1:1' within 1 s"):
        sw.run_sweep(sweep, tmp_path / "out", scheduler="tcp://127.0.0.1:1", progress=False,
                     connect_timeout_s=1)
