"""Scenario sections: the frozen dataclasses of a scenario, one per TOML table, with each
key's default (the paper case), allowed range or choices and documentation as field metadata
(read by :mod:`orchestrator.scenario_schema` and :mod:`orchestrator.scenario_toml`)."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models.closed_loop import DEFAULT_STEP_S, PAPER_INJECTOR_GAIN, injector_errors
from models.data_quality import QualityConfig
from models.engine_data import load_engine
from models.faults import NEVER_S, InjectorFault, LoadStep, SensorFault
from models.sensors import EncoderConfig, random_mark_errors
from orchestrator.engine_variant import write_engine_variant
from orchestrator.scenario_controller import ESTIMATES, METHOD_LAWS, METHODS, ControllerSection
from orchestrator.scenario_plant_fmu import PlantFmuSection
from orchestrator.scenario_schema import scenario_key as _opt

__all__ = ["ESTIMATES", "METHOD_LAWS", "METHODS", "ControllerSection"]  # beside the sections
FMI_INTEGER_MAX = 2**31 - 1  # largest fmi2Integer: a larger sensors.seed is refused, not mapped
#: orchestrator.cosim.algorithm.ALGORITHMS, spelled out: the master imports fmpy, which the
#: CLI does not load at start-up (tests/test_scenario.py checks that the two agree)
ALGORITHMS = ("gauss-seidel", "jacobi")


# Default injector errors of an engine of another cylinder count than the paper's seven:
# random gains of this std (that of the paper's gains, 0.070)
DEFAULT_GAIN_SPREAD = 0.07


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
        "multiply the crankshaft segment stiffnesses (100: rigid, section 4; the plant "
        "converges up to 5000, measured at loads 0.5 and 1.1)",
        lo=1.0,
        hi=5000.0,
    )

    @property
    def modified(self) -> bool:
        """True if the speed or the crankshaft stiffness differ from the engine file's."""
        return self.speed_rpm is not None or self.crankshaft_stiffness_factor != 1.0

    def engine_file(self, folder: Path) -> Path:
        """The engine TOML to run: the data file itself, or a variant written into `folder`
        with `speed_rpm` and the crankshaft stiffness applied (so that the FMUs, which
        bundle an engine file, and the monolithic run use the same data)."""
        source = Path(load_engine(self.data).source)
        if not self.modified:
            return source
        return write_engine_variant(
            source, self.speed_rpm, self.crankshaft_stiffness_factor, folder
        )

    def engine_data(self):
        """The models.engine_data.EngineData to run (speed and stiffness applied)."""
        if not self.modified:
            return load_engine(self.data)
        with tempfile.TemporaryDirectory(prefix="powerbalance-engine-") as tmp:
            return load_engine(self.engine_file(Path(tmp)))


@dataclass(frozen=True)
class InjectorSection:
    """Injector errors: explicit gains/offsets per cylinder 1..N, or a seeded random spread."""

    gain: tuple[float, ...] | None = _opt(
        None,
        "floats",
        "fuel mass gain per cylinder 1..N [-]; default the paper's (section 5.1) for seven "
        f"cylinders, for another count zero-mean random gains of std {DEFAULT_GAIN_SPREAD} "
        "(seed 0)",
        lo=0.5,
        hi=1.5,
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
            return injector_errors(n_cyl, self.seed, self.spread)
        if self.gain is None:  # the defaults: no key set
            if n_cyl == len(PAPER_INJECTOR_GAIN):
                return np.asarray(PAPER_INJECTOR_GAIN, float)
            return injector_errors(n_cyl, 0, DEFAULT_GAIN_SPREAD)
        return np.asarray(self.gain, float)

    def offsets_kg(self, n_cyl: int) -> np.ndarray:
        """Injector fuel offset per cylinder 1..N [kg]."""
        return np.asarray(self.offset_kg if self.offset_kg is not None else np.zeros(n_cyl), float)


@dataclass(frozen=True)
class SensorSection:
    """Speed sensors (section 5.2): flywheel holes timed by a counter, generator encoder.
    Keys are those of models.sensors.EncoderConfig."""

    ideal: bool = _opt(False, "bool", "exact event times (no timer quantisation, no jitter)")
    holes: int = _opt(EncoderConfig.holes, "int", "holes on the flywheel rim", lo=1, hi=10000)
    every: int = _opt(
        EncoderConfig.every, "int", "a timer tick every so many holes", lo=1, hi=10000
    )
    timer_hz: float = _opt(
        EncoderConfig.timer_hz,
        "float",
        "capture timer clock, nominal [Hz]",
        lo=0.0,
        hi=1e12,
        lo_open=True,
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
        EncoderConfig.generator_pulses, "int", "generator pulses per revolution", lo=1, hi=10**7
    )
    downsample: int = _opt(
        EncoderConfig.downsample, "int", "keep every so many generator pulses", lo=1, hi=10_000_000
    )
    jitter_s: float = _opt(
        EncoderConfig.jitter_s, "float", "RMS jitter before quantisation [s]", lo=0.0, hi=1e-3
    )
    mark_error_rms_rad: float = _opt(
        0.0,
        "float",
        "RMS angle error of the flywheel and generator marks, random with `seed` [rad]",
        lo=0.0,
        hi=0.1,
    )
    seed: int = _opt(0, "int", "seed of the jitter and mark errors", lo=0, hi=FMI_INTEGER_MAX)

    def encoder_config(self, **options):
        """The models.sensors.EncoderConfig of these sensors (ModelError if inconsistent)."""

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
class CosimSection:
    """Co-simulation master settings."""

    step_s: float = _opt(
        DEFAULT_STEP_S,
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
class FaultsSection:
    """Faults and disturbances (models.faults) and the balancer's window checks
    (models.data_quality): on whenever a fault is set. In every master (the FMUs'
    fault parameters, orchestrator.fmu_parameters)."""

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
        faults = []
        if self.cylinder > 0:
            faults.append(
                InjectorFault(
                    self.cylinder,
                    self.start_s,
                    self.factor,
                    self.drift_per_s,
                    NEVER_S if self.end_s is None else self.end_s,
                )
            )
        if self.load_step_s is not None:
            faults.append(LoadStep(self.load_step_s, self.load_step))
        return tuple(faults)

    def sensor_faults(self) -> tuple:
        """models.faults SensorFault of this section."""
        if self.sensor == "none":
            return ()
        return (
            SensorFault(
                self.sensor,
                self.sensor_start_s,
                NEVER_S if self.sensor_end_s is None else self.sensor_end_s,
                self.sensor_every,
                self.sensor_noise_s,
            ),
        )

    def quality(self):
        """The balancer's models.data_quality.QualityConfig, or None when inactive."""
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
