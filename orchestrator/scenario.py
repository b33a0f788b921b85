"""Scenarios: what one `powerbalance run` simulates, as frozen dataclasses built from TOML.

The built-in defaults are the paper's case (section 5.1: the W7L32 at 50 % load, four
balancing iterations of the diagonal controller, eq. (17), from an initial unbalance of 3 to
6 % of E_bar). A scenario file sets only what differs from them. One loader,
:func:`load_scenario`, validates everything before anything runs and reports every problem
at once, each with its key path (``controller.mu: must be in (0, 2), got 2.5``), as an
:class:`~orchestrator.errors.InputError`.

File layout (every key optional)::

    name = "paper"              # default: the file name without .toml
    description = "..."
    [engine]      data, load, speed_rpm, crankshaft_stiffness_factor
    [injectors]   gain, offset_kg            (explicit, per cylinder 1..N)
                  spread, seed               (or seeded zero-mean random gains, std spread)
    [sensors]     ideal, holes, every, timer_hz, timer_error_ppm, generator_pulses,
                  downsample, jitter_s, mark_error_rms_rad, seed
    [controller]  method, mu, settle_cycles, average_cycles, iterations, cutoff_order, orders
    [cosim]       step_s, algorithm, record_interval_s
    [plant_fmu]   path, ports = { contract port = "vendor name", ... }
    [faults]      checks, cylinder, factor, drift_per_s, start_s, end_s, load_step_s,
                  load_step, sensor, sensor_start_s, sensor_end_s, sensor_every, sensor_noise_s
                  (models.faults, models.data_quality; in every master)
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tempfile
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from models.balancer import BalancerConfig
from models.sensors import EncoderConfig
from orchestrator.errors import InputError

SCENARIO_DIR = Path(str(resources.files("orchestrator") / "scenarios"))
METHODS = ("diagonal", "full-A", "frequency")
ALGORITHMS = ("gauss-seidel", "jacobi")

# Injector gains of the paper case: the initial estimated work E_n (eq. (4)) is off by 3 to
# 6 % of E_bar in every cylinder (section 5.1), with the total fuel unchanged; solved and
# checked by studies/paper_injector_gains.py.
PAPER_INJECTOR_GAIN = (1.0988, 0.9662, 1.0508, 0.9376, 0.9052, 1.0794, 0.9619)


def _opt(
    default, kind: str, doc: str, *, lo=None, hi=None, lo_open=False, hi_open=False, choices=None
):
    """A scenario key: default (the paper case), kind, allowed range or choices, docs."""
    meta = dict(kind=kind, doc=doc, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices)
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class EngineSection:
    """Engine data set and operating point."""

    data: str = _opt("w7l32", "engine", "shipped engine name or path to an engine TOML file")
    load: float = _opt(
        0.5, "float", "load as a fraction of rated power [-]", lo=0.0, hi=1.1, lo_open=True
    )
    speed_rpm: float | None = _opt(
        None,
        "float",
        "engine speed [rpm]; default: the engine's nominal speed",
        lo=0.0,
        hi=3000.0,
        lo_open=True,
    )
    crankshaft_stiffness_factor: float = _opt(
        1.0,
        "float",
        "multiply the crankshaft segment stiffnesses (100: rigid, section 4)",
        lo=1.0,
        hi=1e4,
    )

    @property
    def modified(self) -> bool:
        """True if the speed or the crankshaft stiffness differ from the engine file's."""
        return self.speed_rpm is not None or self.crankshaft_stiffness_factor != 1.0

    def engine_file(self, folder: Path) -> Path:
        """The engine TOML to run: the data file itself, or a variant written into `folder`
        with `speed_rpm` and the crankshaft stiffness applied (so that the FMUs, which
        bundle an engine file, and the monolithic run use the same data)."""
        from models.engine_data import load_engine

        source = Path(load_engine(self.data).source)
        if not self.modified:
            return source
        raw = tomllib.loads(source.read_text(encoding="utf-8"))
        suffix = []
        if self.speed_rpm is not None:
            raw["engine"]["speed_rpm"] = self.speed_rpm
            suffix.append(f"{self.speed_rpm:g}rpm")
        if self.crankshaft_stiffness_factor != 1.0:
            f = self.crankshaft_stiffness_factor
            raw["shaft"]["stiffness_Nm_rad"] = [k * f for k in raw["shaft"]["stiffness_Nm_rad"]]
            suffix.append(f"stiff{f:g}")
        raw["engine"]["name"] = "-".join([raw["engine"]["name"]] + suffix)
        path = Path(folder) / f"{raw['engine']['name']}.toml"
        path.write_text(
            "".join(
                f"[{name}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in table.items()) + "\n"
                for name, table in raw.items()
            ),
            encoding="utf-8",
        )
        return path

    def engine_data(self):
        """The models.engine_data.EngineData to run (speed and stiffness applied)."""
        from models.engine_data import load_engine

        if not self.modified:
            return load_engine(self.data)
        with tempfile.TemporaryDirectory(prefix="powerbalance-engine-") as tmp:
            return load_engine(self.engine_file(Path(tmp)))


@dataclass(frozen=True)
class InjectorSection:
    """Injector errors: explicit gains/offsets per cylinder 1..N, or a seeded random spread."""

    gain: tuple[float, ...] | None = _opt(
        PAPER_INJECTOR_GAIN, "floats", "fuel mass gain per cylinder 1..N [-]", lo=0.5, hi=1.5
    )
    offset_kg: tuple[float, ...] | None = _opt(
        None, "floats", "fuel mass offset per cylinder 1..N [kg]; default 0", lo=-1e-3, hi=1e-3
    )
    spread: float | None = _opt(
        None,
        "float",
        "standard deviation of zero-mean random gains 1 + e_n [-] (replaces gain)",
        lo=0.0,
        hi=0.3,
    )
    seed: int = _opt(0, "int", "seed of the random gains", lo=0)

    def gains(self, n_cyl: int) -> np.ndarray:
        """Injector gain per cylinder 1..N [-] (drawn with `seed` if `spread` is set)."""
        if self.spread is not None:
            from models.closed_loop import injector_errors

            return injector_errors(n_cyl, self.seed, self.spread)
        return np.asarray(self.gain if self.gain is not None else np.ones(n_cyl), float)

    def offsets_kg(self, n_cyl: int) -> np.ndarray:
        """Injector fuel offset per cylinder 1..N [kg]."""
        return np.asarray(self.offset_kg if self.offset_kg is not None else np.zeros(n_cyl), float)


@dataclass(frozen=True)
class SensorSection:
    """Speed sensors (section 5.2): flywheel holes timed by a counter, generator encoder.
    Keys are those of models.sensors.EncoderConfig."""

    ideal: bool = _opt(False, "bool", "exact event times (no timer quantisation, no jitter)")
    holes: int = _opt(120, "int", "holes on the flywheel rim", lo=1, hi=10000)
    every: int = _opt(3, "int", "a timer tick every so many holes", lo=1, hi=10000)
    timer_hz: float = _opt(
        167e3, "float", "capture timer clock, nominal [Hz]", lo=0.0, hi=1e12, lo_open=True
    )
    timer_error_ppm: float = _opt(
        EncoderConfig.timer_error_ppm,
        "float",
        "the timer's actual frequency error [ppm] "
        "(an exact timer repeats its quantisation every cycle)",
        lo=-1e4,
        hi=1e4,
        lo_open=True,
        hi_open=True,
    )
    generator_pulses: int = _opt(
        7200, "int", "generator encoder pulses per revolution", lo=1, hi=10_000_000
    )
    downsample: int = _opt(60, "int", "keep every so many generator pulses", lo=1, hi=10_000_000)
    jitter_s: float = _opt(
        0.0, "float", "RMS timing jitter before quantisation [s]", lo=0.0, hi=1e-3
    )
    mark_error_rms_rad: float = _opt(
        0.0,
        "float",
        "RMS angle error of the flywheel and generator marks, random with `seed` [rad]",
        lo=0.0,
        hi=0.1,
    )
    seed: int = _opt(0, "int", "seed of the jitter and of the mark errors", lo=0)

    def encoder_config(self, **options):
        """The models.sensors.EncoderConfig of these sensors (ModelError if inconsistent)."""
        from models.sensors import EncoderConfig, random_mark_errors

        marks = {}
        if self.mark_error_rms_rad > 0:  # drawn as the encoder FMU draws them
            marks = dict(
                flywheel_mark_error_rad=random_mark_errors(
                    self.holes // self.every, self.mark_error_rms_rad, self.seed
                ),
                generator_mark_error_rad=random_mark_errors(
                    self.generator_pulses // self.downsample, self.mark_error_rms_rad, self.seed
                ),
            )
        return EncoderConfig(
            holes=self.holes,
            every=self.every,
            timer_hz=self.timer_hz,
            timer_error_ppm=self.timer_error_ppm,
            generator_pulses=self.generator_pulses,
            downsample=self.downsample,
            jitter_s=self.jitter_s,
            ideal=self.ideal,
            seed=self.seed,
            **marks,
            **options,
        )


@dataclass(frozen=True)
class ControllerSection:
    """Balancing controller: eq. (14) with K = -mu A^-1 (full-A), eq. (17) (diagonal), or
    the frequency-domain law (section 4)."""

    method: str = _opt("diagonal", "choice", "balancing law", choices=METHODS)
    mu: float = _opt(
        1.0,
        "float",
        "step length mu, convergence for 0 < mu < 2 [-]",
        lo=0.0,
        hi=2.0,
        lo_open=True,
        hi_open=True,
    )
    settle_cycles: int = _opt(
        BalancerConfig.settle_cycles,
        "int",
        "engine cycles to wait after an update (studies/balancer_defaults.py)",
        lo=0,
        hi=10000,
    )
    average_cycles: int = _opt(
        BalancerConfig.average_cycles,
        "int",
        "engine cycles averaged per measurement (studies/balancer_defaults.py)",
        lo=1,
        hi=10000,
    )
    iterations: int = _opt(4, "int", "balancing iterations (updates of u)", lo=0, hi=100)
    cutoff_order: float = _opt(
        3.0,
        "float",
        "low-pass cut-off of the torque estimate (stage 2) [order]",
        lo=0.0,
        hi=50.0,
        lo_open=True,
    )
    orders: tuple[float, ...] | None = _opt(
        None,
        "floats",
        "torque orders the frequency method drives to zero; default the "
        "lowest (N-1)//2 (as many as the N-1 decoupled injections can zero)",
        lo=0.5,
        hi=50.0,
    )

    def frequency_orders(self, n_cyl: int) -> tuple[float, ...]:
        """The orders of the frequency-domain law for an N-cylinder engine."""
        if self.orders is not None:
            return self.orders
        return tuple(0.5 * k for k in range(1, (n_cyl - 1) // 2 + 1))


@dataclass(frozen=True)
class CosimSection:
    """Co-simulation master settings."""

    step_s: float = _opt(
        4e-3,
        "float",
        "communication step h [s] (the contract's default)",
        lo=0.0,
        hi=0.05,
        lo_open=True,
    )
    algorithm: str = _opt(
        "gauss-seidel", "choice", "coupling of the FMUs in a step", choices=ALGORITHMS
    )
    record_interval_s: float = _opt(
        0.02, "float", "interval of timeseries.csv rows [s]", lo=0.0, hi=10.0, lo_open=True
    )


@dataclass(frozen=True)
class PlantFmuSection:
    """Optional plant FMU of another vendor, with a map from contract ports to its names."""

    path: str | None = _opt(None, "file", "path to the plant .fmu (relative to the scenario)")
    ports: dict = _opt({}, "ports", "contract port name = vendor variable name")


@dataclass(frozen=True)
class FaultsSection:
    """Faults and disturbances (models.faults) and the balancer's window checks
    (models.data_quality): on whenever a fault is set. In every master (the FMUs'
    fault parameters, orchestrator.run.fmu_parameters)."""

    checks: bool = _opt(
        False,
        "bool",
        "balancer checks each window (bad data, not steady: "
        "discard and measure again; saturated cylinders held)",
    )
    cylinder: int = _opt(0, "int", "cylinder with an injector fault, 1..N (0: none)", lo=0, hi=64)
    factor: float = _opt(
        1.0,
        "float",
        "fuel its injector delivers from start_s, x nominal (0: fuel cut, misfire) [-]",
        lo=0.0,
        hi=10.0,
    )
    drift_per_s: float = _opt(
        0.0, "float", "injector drift of that factor after start_s [1/s]", lo=-10.0, hi=10.0
    )
    start_s: float = _opt(0.0, "float", "time the injector fault starts [s]", lo=0.0, hi=1e6)
    end_s: float | None = _opt(
        None, "float", "time the drift stops [s]; default never", lo=0.0, hi=1e6
    )
    load_step_s: float | None = _opt(
        None, "float", "time of a load step [s]; default none", lo=0.0, hi=1e6
    )
    load_step: float = _opt(
        0.0, "float", "fuel change of every cylinder at the load step [-]", lo=-0.9, hi=1.0
    )
    sensor: str = _opt(
        "none",
        "choice",
        "flywheel sensor fault",
        choices=("none", "missing_ticks", "stuck_timer", "noise"),
    )
    sensor_start_s: float = _opt(0.0, "float", "sensor fault from [s]", lo=0.0, hi=1e6)
    sensor_end_s: float | None = _opt(
        None, "float", "sensor fault until [s]; default never", lo=0.0, hi=1e6
    )
    sensor_every: int = _opt(
        10, "int", "missing_ticks: every so many-th tick is lost", lo=2, hi=100000
    )
    sensor_noise_s: float = _opt(
        5e-6, "float", "noise: RMS timing noise [s]", lo=0.0, hi=1e-3, lo_open=True
    )

    @property
    def active(self) -> bool:
        """True if a fault is set or the checks are asked for."""
        return (
            self.checks
            or self.cylinder > 0
            or self.load_step_s is not None
            or self.sensor != "none"
        )

    def plant_faults(self) -> tuple:
        """models.faults InjectorFault / LoadStep of this section."""
        from models.faults import InjectorFault, LoadStep

        faults = []
        if self.cylinder > 0:
            faults.append(
                InjectorFault(
                    self.cylinder,
                    self.start_s,
                    self.factor,
                    self.drift_per_s,
                    np.inf if self.end_s is None else self.end_s,
                )
            )
        if self.load_step_s is not None:
            faults.append(LoadStep(self.load_step_s, self.load_step))
        return tuple(faults)

    def sensor_faults(self) -> tuple:
        """models.faults SensorFault of this section."""
        from models.faults import SensorFault

        if self.sensor == "none":
            return ()
        return (
            SensorFault(
                self.sensor,
                self.sensor_start_s,
                np.inf if self.sensor_end_s is None else self.sensor_end_s,
                self.sensor_every,
                self.sensor_noise_s,
            ),
        )

    def quality(self):
        """The balancer's models.data_quality.QualityConfig, or None when inactive."""
        from models.data_quality import QualityConfig

        return QualityConfig() if self.active else None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. `source` is the file it came from ("" for the defaults)."""

    name: str = "paper"
    description: str = (
        "Paper, section 5.1: W7L32 at 50 % load, diagonal controller (17), "
        "four iterations from a 3 to 6 % unbalance"
    )
    source: str = ""
    engine: EngineSection = field(default_factory=EngineSection)
    injectors: InjectorSection = field(default_factory=InjectorSection)
    sensors: SensorSection = field(default_factory=SensorSection)
    controller: ControllerSection = field(default_factory=ControllerSection)
    cosim: CosimSection = field(default_factory=CosimSection)
    plant_fmu: PlantFmuSection = field(default_factory=PlantFmuSection)
    faults: FaultsSection = field(default_factory=FaultsSection)


SECTIONS: dict[str, type] = {
    "engine": EngineSection,
    "injectors": InjectorSection,
    "sensors": SensorSection,
    "controller": ControllerSection,
    "cosim": CosimSection,
    "plant_fmu": PlantFmuSection,
    "faults": FaultsSection,
}
TOP_KEYS = ("name", "description")


def plant_analysis_ports(n_cyl: int) -> list[str]:
    """Optional plant analysis outputs (our plant's): true work per cylinder, mean power."""
    return [f"E_true[{i}]" for i in range(1, n_cyl + 1)] + ["mean_power"]


# ---------------------------------------------------------------------------- loading


def scenario_names() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def list_scenarios() -> list[Scenario]:
    """Every shipped scenario, loaded and validated."""
    return [load_scenario(name) for name in scenario_names()]


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """The file of a shipped scenario name, or the given path; InputError if neither."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or path.exists() or "/" in text:
        if not path.is_file():
            raise InputError(f"scenario file not found: {path}")
        return path
    names = scenario_names()
    if text in names:
        return SCENARIO_DIR / f"{text}.toml"
    raise InputError(
        f"unknown scenario {text!r}{_did_you_mean(text, names)} "
        f"(shipped: {', '.join(names)}; or give a path to a .toml file)"
    )


def load_scenario(name_or_path: str | Path = "paper") -> Scenario:
    """Load and validate a scenario: a shipped name (``paper``) or a path to a TOML file.

    Raises
    ------
    InputError
        Listing every problem found, one per line, each with its key path.
    """
    path = resolve_scenario_path(name_or_path)
    return scenario_from_dict(
        read_toml(path), name=path.stem, source=str(path), base_dir=path.parent
    )


def read_toml(path: Path) -> dict:
    """The parsed TOML file at `path`; InputError naming the file if it cannot be read or
    is not valid TOML."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None


def scenario_from_dict(
    data: dict, name: str = "paper", source: str = "", base_dir: Path | None = None
) -> Scenario:
    """Build a validated Scenario from a parsed TOML table (keys absent = paper defaults)."""
    problems: list[str] = []
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    top: dict[str, Any] = {"name": name, "source": source}
    allowed = list(TOP_KEYS) + list(SECTIONS)
    for key, value in data.items():
        if key not in allowed:
            problems.append(f"{key}: unknown key{_did_you_mean(key, allowed)}")
        elif key in TOP_KEYS:
            if isinstance(value, str) and value.strip():
                top[key] = value
            else:
                problems.append(f"{key}: must be a non-empty string, got {_show(value)}")
        elif not isinstance(value, dict):
            problems.append(f"{key}: must be a table [{key}], got {_show(value)}")
    sections = {}
    for sec_name, cls in SECTIONS.items():
        table = data.get(sec_name, {})
        sections[sec_name] = _build_section(
            sec_name, cls, table if isinstance(table, dict) else {}, base_dir, problems
        )
    _check_injector_mode(data.get("injectors"), problems)
    if "injectors" in data and sections["plant_fmu"].path is not None:
        problems.append(
            "injectors: a plant FMU of another vendor models its own injectors; "
            "remove [injectors] or plant_fmu.path"
        )
    if not problems:
        _check_cross(sections, problems)
    if problems:
        where = source or "scenario"
        raise InputError(
            f"{where}: {len(problems)} problem{'s' * (len(problems) > 1)}:\n"
            + "\n".join(f"  {p}" for p in problems)
        )
    return Scenario(**top, **sections)


def _build_section(sec_name: str, cls: type, table: dict, base_dir: Path, problems: list[str]):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in table.items():
        path = f"{sec_name}.{key}"
        if key not in fields:
            problems.append(f"{path}: unknown key{_did_you_mean(key, list(fields))}")
            continue
        converted = _convert(path, value, fields[key].metadata, base_dir, problems)
        if converted is not _BAD:
            values[key] = converted
    if sec_name == "injectors" and "spread" in values:
        values["gain"] = None
    return cls(**values)


_BAD = object()


def _convert(path: str, value, meta, base_dir: Path, problems: list[str]):
    """Check one value against its metadata; append problems; return it converted."""
    kind = meta["kind"]
    bad = len(problems)

    def fail(message: str):
        problems.append(f"{path}: {message}")
        return _BAD

    if kind == "bool":
        return (
            value if isinstance(value, bool) else fail(f"must be true or false, got {_show(value)}")
        )
    if kind in ("float", "int"):
        if kind == "int" and not (isinstance(value, int) and not isinstance(value, bool)):
            return fail(f"must be an integer, got {_show(value)}")
        if not _is_number(value):
            return fail(f"must be a number, got {_show(value)}")
        _check_range(path, value, meta, problems)
        return _BAD if len(problems) > bad else (float(value) if kind == "float" else value)
    if kind == "floats":
        if not isinstance(value, list) or not value:
            return fail(f"must be a non-empty list of numbers, got {_show(value)}")
        for i, v in enumerate(value):
            if not _is_number(v):
                problems.append(f"{path}[{i}]: must be a number, got {_show(v)}")
            else:
                _check_range(f"{path}[{i}]", v, meta, problems)
        return _BAD if len(problems) > bad else tuple(float(v) for v in value)
    if kind == "choice":
        if not isinstance(value, str):
            return fail(f"must be a string, got {_show(value)}")
        if value not in meta["choices"]:
            return fail(
                f"must be one of {', '.join(map(repr, meta['choices']))}, got "
                f"{value!r}{_did_you_mean(value, meta['choices'])}"
            )
        return value
    if kind == "engine":
        if not isinstance(value, str) or not value:
            return fail(f"must be an engine name or a file path, got {_show(value)}")
        return _resolve_engine(path, value, base_dir, problems)
    if kind == "file":
        if not isinstance(value, str) or not value:
            return fail(f"must be a file path, got {_show(value)}")
        file = (base_dir / value).resolve()
        return str(file) if file.is_file() else fail(f"file not found: {file}")
    if kind == "ports":
        if not isinstance(value, dict):
            return fail(f'must be a table of port = "vendor name", got {_show(value)}')
        for port, vendor in value.items():
            if not isinstance(vendor, str) or not vendor:
                problems.append(
                    f"{path}.{port}: must be a variable name (string), got {_show(vendor)}"
                )
        return _BAD if len(problems) > bad else dict(value)
    raise AssertionError(kind)


def _resolve_engine(path: str, value: str, base_dir: Path, problems: list[str]):
    from models.engine_data import list_engines

    if value in list_engines():
        return value
    file = (base_dir / value).resolve()
    if value.endswith(".toml") or "/" in value or file.is_file():
        if file.is_file():
            return str(file)
        problems.append(f"{path}: file not found: {file}")
        return _BAD
    problems.append(
        f"{path}: unknown engine {value!r}{_did_you_mean(value, list_engines())} "
        f"(shipped: {', '.join(list_engines())}; or a path to a .toml file)"
    )
    return _BAD


def _check_injector_mode(table, problems: list[str]) -> None:
    if not isinstance(table, dict):
        return
    if "gain" in table and ("spread" in table or "seed" in table):
        problems.append(
            "injectors: set either gain (explicit) or spread and seed (random), not both"
        )
    elif "seed" in table and "spread" not in table:
        problems.append("injectors.seed: has no effect without injectors.spread")


def _check_cross(sections: dict, problems: list[str]) -> None:
    """Checks that need several keys or the engine data (only when each key is valid)."""
    from models.errors import ModelError

    sensors, cosim = sections["sensors"], sections["cosim"]
    try:
        encoder = sensors.encoder_config()
    except ModelError as exc:
        problems.append(f"sensors.{exc}")
        encoder = None
    steps = cosim.record_interval_s / cosim.step_s
    if steps < 1 - 1e-9:
        problems.append(
            f"cosim.record_interval_s: must be >= cosim.step_s = {cosim.step_s}, "
            f"got {cosim.record_interval_s}"
        )
    elif abs(steps - round(steps)) > 1e-9 * steps:
        problems.append(
            f"cosim.record_interval_s: must be a whole multiple of cosim.step_s = "
            f"{cosim.step_s}, got {cosim.record_interval_s} ({steps:.6g} steps)"
        )
    try:
        engine = sections["engine"].engine_data()
    except ModelError as exc:
        problems.append(f"engine.data: {exc}")
        return
    if encoder is not None:
        try:
            encoder.check_timer(engine.omega_rad_s)
        except ModelError as exc:
            problems.append(f"sensors.{exc}")
    n = engine.n_cyl
    inj = sections["injectors"]
    for key in ("gain", "offset_kg"):
        values = getattr(inj, key)
        if values is not None and len(values) != n:
            problems.append(
                f"injectors.{key}: has {len(values)} values; engine {engine.name} has {n} cylinders"
            )
    controller = sections["controller"]
    for i, o in enumerate(controller.orders or ()):
        if abs(2 * o - round(2 * o)) > 1e-9 or o >= n / 2:
            problems.append(
                f"controller.orders[{i}]: must be a multiple of 0.5 below the "
                f"ignition order {n / 2:g}, got {o:g}"
            )
    _check_plant_fmu(sections["plant_fmu"], n, problems)
    _check_faults(sections["faults"], n, problems)


def _check_faults(faults: FaultsSection, n_cyl: int, problems: list[str]) -> None:
    if faults.cylinder > n_cyl:
        problems.append(
            f"faults.cylinder: must be 0 (none) or a cylinder 1..{n_cyl}, got {faults.cylinder}"
        )
    for start, end in (("start_s", "end_s"), ("sensor_start_s", "sensor_end_s")):
        if getattr(faults, end) is not None and getattr(faults, end) <= getattr(faults, start):
            problems.append(
                f"faults.{end}: must be after faults.{start} = "
                f"{getattr(faults, start):g} s, got {getattr(faults, end):g}"
            )


def _check_plant_fmu(plant: PlantFmuSection, n_cyl: int, problems: list[str]) -> None:
    from fmus.ports import check_ports, plant_contract

    contract = [p.name for p in plant_contract(n_cyl)] + plant_analysis_ports(n_cyl)
    for port in plant.ports:
        if port not in contract:
            problems.append(
                f"plant_fmu.ports.{port}: not a plant port of the contract"
                f"{_did_you_mean(port, contract)}"
            )
    if plant.path is None:
        if plant.ports:
            problems.append("plant_fmu.ports: given without plant_fmu.path")
        return
    from fmpy import read_model_description

    from orchestrator.cosim.system import read_fmu_info

    info, unusable = read_fmu_info(Path(plant.path))  # not a zip, not FMI 2.0 CS, no binary
    if info is None:
        problems += [f"plant_fmu.path: {p}" for p in unusable]
        return
    try:
        variables = read_model_description(plant.path).modelVariables
    except Exception as exc:  # fmpy raises several types for a broken archive
        problems.append(f"plant_fmu.path: not a readable FMU ({exc})")
        return
    required = {k: v for k, v in plant.ports.items() if k in contract}
    unitless = [dataclasses.replace(p, unit="") for p in plant_contract(n_cyl)]
    problems += [
        f"plant_fmu: {p}"
        for p in check_ports(unitless, variables, required)
        if not p.startswith("port_map:")
    ]
    # units are converted on the connections: they need only measure the same quantity
    from orchestrator.cosim.system import unit_conversion

    by_name = {v.name: v for v in variables}
    for port in plant_contract(n_cyl):
        v = by_name.get(required.get(port.name, port.name))
        if v is not None and v.unit:
            try:
                unit_conversion(v.unit, port.unit)
            except InputError as exc:
                problems.append(f"plant_fmu.ports.{port.name}: {v.name!r} [{v.unit}]: {exc}")


def _check_range(path: str, value, meta, problems: list[str]) -> None:
    lo, hi = meta["lo"], meta["hi"]
    if not math.isfinite(value):
        problems.append(f"{path}: must be finite, got {value}")
        return
    below = lo is not None and (value <= lo if meta["lo_open"] else value < lo)
    above = hi is not None and (value >= hi if meta["hi_open"] else value > hi)
    if below or above:
        if hi is None:
            allowed = f"{'>' if meta['lo_open'] else '>='} {lo:g}"
        else:
            allowed = (
                f"in {'(' if meta['lo_open'] else '['}{lo:g}, {hi:g}"
                f"{')' if meta['hi_open'] else ']'}"
            )
        problems.append(f"{path}: must be {allowed}, got {value:g}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _show(value) -> str:
    return f"{value!r} ({type(value).__name__})"


def _did_you_mean(word: str, candidates) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


# ---------------------------------------------------------------------------- showing


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario with every key spelled out, as TOML with a comment per key."""
    lines = [f"name = {_toml(scenario.name)}", f"description = {_toml(scenario.description)}"]
    for sec_name, cls in SECTIONS.items():
        section = getattr(scenario, sec_name)
        lines += ["", f"[{sec_name}]"]
        idle = _no_effect(sec_name, section)
        for f in dataclasses.fields(cls):
            value = getattr(section, f.name)
            text = f"{f.name} = {_toml(value)}" if value not in (None, {}) else f"# {f.name} ="
            if f.name in idle:
                text = f"# {text}"
            doc = f.metadata["doc"]
            if f.metadata["choices"]:
                doc += ": " + " | ".join(f.metadata["choices"])
            lines.append(f"{text:<44} # {doc}")
    return "\n".join(lines) + "\n"


def _no_effect(sec_name: str, section) -> set[str]:
    """Keys shown commented out because they have no effect (and the loader refuses them
    beside the keys in effect): injectors.seed without injectors.spread."""
    if sec_name == "injectors" and section.spread is None:
        return {"seed"}
    return set()


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f'"{k}" = {_toml(v)}' for k, v in value.items()) + " }"
    return repr(value)


def describe(scenario: Scenario) -> str:
    """One line: name and description."""
    return f"{scenario.name:<18} {scenario.description}"
