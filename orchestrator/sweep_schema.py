"""Sweep files: their schema (Sweep, Run, Distribution) and the loader that validates them.

A sweep file (TOML) names a base scenario (a shipped name or a path) and the scenario keys
to vary, as a grid (lists of values, every combination) and/or Monte Carlo draws
(distributions with a seed) (the runs: :mod:`orchestrator.sweep_expand`).

File layout::

    [sweep]
    scenario = "paper"      # base scenario: shipped name or path (relative to this file)
    master = "monolithic"   # fmpy | libcosim | monolithic (default fmpy)
    name = "..."            # default: the file name without .toml
    draws = 16              # Monte Carlo draws (needs [random]); each grid point gets all
    seed = 2026             # seed of the draws (needs [random])
    run_time_limit_s = 1800 # wall time after which a run fails (default 1800 s)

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

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from models.file_names import MAX_NAME_LENGTH, exists, is_file, name_problem
from orchestrator import MASTERS
from orchestrator import scenario as scn
from orchestrator.errors import InputError
from orchestrator.scenario_schema import did_you_mean

SWEEP_DIR = Path(str(resources.files("orchestrator") / "sweeps"))
DEFAULT_MASTER = "fmpy"


#: Most runs in one sweep (grid points x draws): its table and keys stay within memory and
#: a run's results within the folder (each run some 5-50 kB and > 1 s).
MAX_RUNS = 100_000

SECTIONS = ("sweep", "set", "grid", "random")
HEAD_KEYS = ("scenario", "master", "name", "draws", "seed", "run_time_limit_s")
#: Default wall-time limit of one run of a sweep [s] (a run that would never finish, e.g. a
#: tiny step, fails with this message instead of holding a worker for ever).
DEFAULT_RUN_TIME_LIMIT_S = 1800.0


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
    run_time_limit_s: float = DEFAULT_RUN_TIME_LIMIT_S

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
    time_limit_s: float = DEFAULT_RUN_TIME_LIMIT_S  # wall time after which the run fails

    def task(self) -> dict:
        """What a worker needs (plain data, picklable)."""
        return dataclasses.asdict(self)


def sweep_names() -> list[str]:
    """Names of the shipped sweeps, sorted."""
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))


def resolve_sweep_path(name_or_path: str | Path) -> Path:
    """The file of a shipped sweep name, or the given path; InputError if neither."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or "/" in text or exists(path):
        if not is_file(path):
            raise InputError(f"sweep file not found: {path}")
        return path
    if text in sweep_names():
        return SWEEP_DIR / f"{text}.toml"
    raise InputError(
        f"unknown sweep {text!r}{did_you_mean(text, sweep_names())} "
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
                f"{key}: unknown section{did_you_mean(key, SECTIONS)} "
                f"(allowed: {', '.join(f'[{s}]' for s in SECTIONS)})"
            )
    head = _table(data, "sweep", problems)
    for key in head:
        if key not in HEAD_KEYS:
            problems.append(
                f"sweep.{key}: unknown key{did_you_mean(key, HEAD_KEYS)} "
                f"(allowed: {', '.join(HEAD_KEYS)})"
            )
    base_path, base = _base_scenario(head, path.parent, problems)
    master = head.get("master", DEFAULT_MASTER)
    if master not in MASTERS:
        problems.append(
            f"sweep.master: must be one of {', '.join(map(repr, MASTERS))}, got {master!r}"
        )
    name = head.get("name", path.stem)
    problem = name_problem(name)  # the default results folder; runs are <name>-<key>
    if problem is None and len(name) > MAX_NAME_LENGTH - 17:
        problem = f"must be at most {MAX_NAME_LENGTH - 17} characters, got {len(name)}"
    if problem:
        problems.append(f"sweep.name: {problem}")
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
    limit = head.get("run_time_limit_s", DEFAULT_RUN_TIME_LIMIT_S)
    if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not 0 < limit <= 1e6:
        problems.append(f"sweep.run_time_limit_s: must be a number in (0, 1e6] s, got {limit!r}")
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
    n_runs = draws if isinstance(draws, int) else 1
    for values in grid.values():
        n_runs *= len(values) if isinstance(values, list) and values else 1
    if n_runs > MAX_RUNS:
        problems.append(
            f"sweep: {n_runs:.3g} runs (grid points x draws); at most {MAX_RUNS} in one sweep"
        )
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
        run_time_limit_s=float(limit),
    )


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
        path = scn.resolve_scenario_path(candidate if is_file(candidate) else value)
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
        f"{where}: unknown scenario key {key!r}{did_you_mean(key, known)} "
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
            if isinstance(v, bool) or not ok or (isinstance(v, float) and not np.isfinite(v)):
                want = "an integer" if integer else "a finite number"
                problems.append(f"{where}.{k}: must be {want}, got {v!r}")
        if len(problems) == bad:
            a, b = params[required[0]], params[required[1]]
            if kind == "normal" and b < 0:
                problems.append(f"{where}.std: must be >= 0, got {b!r}")
            elif kind != "normal" and a > b:
                problems.append(f"{where}.high: must be >= low = {a!r}, got {b!r}")
            elif integer and not (-(2**63) <= a and b < 2**63 - 1):
                problems.append(f"{where}: low and high must be 64-bit integers, got {a!r}, {b!r}")
            elif not integer and not np.isfinite(abs(float(a)) + abs(float(b))):
                problems.append(
                    f"{where}: {required[0]} and {required[1]} too large "
                    f"(their range overflows), got {a!r}, {b!r}"
                )
    return Distribution(kind, params) if len(problems) == bad else None
