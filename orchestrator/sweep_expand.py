"""A sweep -> its runs (every grid point x every Monte Carlo draw), each keyed by a hash of
its full resolved scenario parameters and master."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
from pathlib import Path

import numpy as np

from orchestrator import scenario as scn
from orchestrator.errors import InputError
from orchestrator.sweep_schema import Run, Sweep

#: Scenario fields that name or describe a run but do not change its result (not hashed).
_NOT_HASHED = ("name", "description", "source")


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
                time_limit_s=sweep.run_time_limit_s,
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
