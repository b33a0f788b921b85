"""Engine data: one TOML file per engine, loaded and validated into a frozen `EngineData`.

Files hold readable units (degrees, names ending in the unit); `EngineData` is SI
(angles in rad). Every value in a shipped file carries a comment with its source: [S]
published figure, [C] computed from published figures, [E] engineering estimate
(../shared/engine-data.md). Derived quantities (speed in rad/s, TDC angles, mass
indices) are properties, so that `dataclasses.replace` variants stay consistent, and
`__post_init__` validates every instance, also the variants.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np

from models.errors import EngineDataError
from models.file_names import is_file, name_problem

ENGINE_DIR = Path(__file__).parent / "data" / "engines"
DEFAULT_ENGINE = "w7l32"

# Schema of an engine file: section -> field -> (type, EngineData field, factor to SI).
# Types: "str", "int", "float", "int[]", "float[]", "str[]".
_DEG = math.pi / 180.0
_SCHEMA: dict[str, dict[str, tuple[str, str, float]]] = {
    "engine": {
        "name": ("str", "name", 1.0),
        "description": ("str", "description", 1.0),
        "n_cyl": ("int", "n_cyl", 1.0),
        "firing_order": ("int[]", "firing_order", 1.0),
        "speed_rpm": ("float", "speed_rpm", 1.0),
        "rated_power_W": ("float", "rated_power_W", 1.0),
    },
    "cylinder": {
        "bore_m": ("float", "bore_m", 1.0),
        "stroke_m": ("float", "stroke_m", 1.0),
        "conrod_m": ("float", "conrod_m", 1.0),
        "compression_ratio": ("float", "compression_ratio", 1.0),
        "oscillating_mass_kg": ("float", "oscillating_mass_kg", 1.0),
        "crankcase_pressure_Pa": ("float", "crankcase_pressure_Pa", 1.0),
        "charge_pressure_idle_Pa": ("float", "charge_pressure_idle_Pa", 1.0),
        "charge_pressure_full_Pa": ("float", "charge_pressure_full_Pa", 1.0),
        "exhaust_pressure_idle_Pa": ("float", "exhaust_pressure_idle_Pa", 1.0),
        "exhaust_pressure_full_Pa": ("float", "exhaust_pressure_full_Pa", 1.0),
        "n_compression": ("float", "n_compression", 1.0),
        "n_expansion": ("float", "n_expansion", 1.0),
        "ivc_deg": ("float", "ivc_rad", _DEG),
        "evo_deg": ("float", "evo_rad", _DEG),
        "blowdown_deg": ("float", "blowdown_rad", _DEG),
        "friction_mep_Pa": ("float", "friction_mep_Pa", 1.0),
    },
    "combustion": {
        "lhv_J_kg": ("float", "lhv_J_kg", 1.0),
        "efficiency": ("float", "combustion_efficiency", 1.0),
        "wiebe_a": ("float", "wiebe_a", 1.0),
        "start_deg": ("float", "soc_rad", _DEG),
        "fraction": ("float[]", "wiebe_fraction", 1.0),
        "delay_deg": ("float[]", "wiebe_delay_rad", _DEG),
        "duration_deg": ("float[]", "wiebe_duration_rad", _DEG),
        "shape_m": ("float[]", "wiebe_shape", 1.0),
    },
    "injector": {
        "delivery_rate_kg_s": ("float", "injector_rate_kg_s", 1.0),
        "dead_time_s": ("float", "injector_dead_time_s", 1.0),
        "u_min_s": ("float", "u_min_s", 1.0),
        "u_max_s": ("float", "u_max_s", 1.0),
    },
    "shaft": {
        "mass_names": ("str[]", "mass_names", 1.0),
        "inertia_kg_m2": ("float[]", "inertia_kg_m2", 1.0),
        "stiffness_Nm_rad": ("float[]", "shaft_stiffness_Nm_rad", 1.0),
        "damping_Nms_rad": ("float[]", "shaft_damping_Nms_rad", 1.0),
        "crank_absolute_damping_Nms_rad": ("float", "crank_absolute_damping_Nms_rad", 1.0),
    },
    "coupling": {
        "stiffness_Nm_rad": ("float", "coupling_stiffness_Nm_rad", 1.0),
        "relative_damping": ("float", "_psi", 1.0),
        "damping_reference_order": ("float", "_psi_order", 1.0),
    },
    "grid": {
        "stiffness_Nm_rad": ("float", "grid_stiffness_Nm_rad", 1.0),
        "damping_Nms_rad": ("float", "grid_damping_Nms_rad", 1.0),
    },
}


@dataclasses.dataclass(frozen=True, eq=False)
class EngineData:
    """Data of one engine-generator set, SI units (angles [rad]).

    Shaft masses run from the free end to the generator (flange, crank N .. crank 1,
    gear, flywheel, generator; Fig. 1 of the paper); the flywheel is the last mass
    before the flexible coupling and the generator is the last mass. `inertia_kg_m2`
    is the constant (rotating) part; the cranks carry in addition the oscillating mass
    of their cylinder through J(theta) (eq. (1), models/cylinder.py).
    Crank angles are measured from firing TDC (0); `ivc_rad` < 0 < `evo_rad`.
    """

    name: str
    source: str
    description: str
    n_cyl: int
    firing_order: tuple[int, ...]
    speed_rpm: float
    rated_power_W: float
    # cylinder geometry and gas exchange
    bore_m: float
    stroke_m: float
    conrod_m: float
    compression_ratio: float
    oscillating_mass_kg: float
    crankcase_pressure_Pa: float
    charge_pressure_idle_Pa: float
    charge_pressure_full_Pa: float
    exhaust_pressure_idle_Pa: float
    exhaust_pressure_full_Pa: float
    n_compression: float
    n_expansion: float
    ivc_rad: float
    evo_rad: float
    blowdown_rad: float
    friction_mep_Pa: float
    # combustion (single or multiple Wiebe)
    lhv_J_kg: float
    combustion_efficiency: float
    wiebe_a: float
    soc_rad: float
    wiebe_fraction: tuple[float, ...]
    wiebe_delay_rad: tuple[float, ...]
    wiebe_duration_rad: tuple[float, ...]
    wiebe_shape: tuple[float, ...]
    # injector: m_f = k (u - u_dead) for an ideal injector
    injector_rate_kg_s: float
    injector_dead_time_s: float
    u_min_s: float
    u_max_s: float
    # shaft line
    mass_names: tuple[str, ...]
    inertia_kg_m2: np.ndarray
    shaft_stiffness_Nm_rad: np.ndarray
    shaft_damping_Nms_rad: np.ndarray
    crank_absolute_damping_Nms_rad: float
    coupling_stiffness_Nm_rad: float
    coupling_damping_Nms_rad: float
    grid_stiffness_Nm_rad: float
    grid_damping_Nms_rad: float

    def __post_init__(self):
        for f in ("inertia_kg_m2", "shaft_stiffness_Nm_rad", "shaft_damping_Nms_rad"):
            a = np.array(getattr(self, f), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, f, a)
        for f in (
            "firing_order",
            "mass_names",
            "wiebe_fraction",
            "wiebe_delay_rad",
            "wiebe_duration_rad",
            "wiebe_shape",
        ):
            object.__setattr__(self, f, tuple(getattr(self, f)))
        _validate(self)

    # ----- derived quantities (properties keep `replace` variants consistent) -----
    @property
    def omega_rad_s(self) -> float:
        """Nominal speed [rad/s] (also the grid's mechanical synchronous speed)."""
        return self.speed_rpm * math.pi / 30.0

    @property
    def cycle_s(self) -> float:
        """Duration of one four-stroke cycle (4 pi) at nominal speed [s]."""
        return 4.0 * math.pi / self.omega_rad_s

    @property
    def tdc_rad(self) -> np.ndarray:
        """Flywheel angle of each cylinder's firing TDC in [0, 4 pi), by cylinder number - 1."""
        tdc = np.empty(self.n_cyl)
        for k, cyl in enumerate(self.firing_order):
            tdc[cyl - 1] = k * 4.0 * math.pi / self.n_cyl
        return tdc

    @property
    def crank_index(self) -> tuple[int, ...]:
        """Mass index of cylinder n's crank at position n - 1."""
        return tuple(self.mass_names.index(f"crank{n}") for n in range(1, self.n_cyl + 1))

    @property
    def flywheel_index(self) -> int:
        return self.mass_names.index("flywheel")

    @property
    def generator_index(self) -> int:
        return self.mass_names.index("generator")

    @property
    def n_mass(self) -> int:
        return len(self.mass_names)

    @property
    def flywheel_inertia_kg_m2(self) -> float:
        """J_1 of eq. (2) [kg m^2]."""
        return float(self.inertia_kg_m2[self.flywheel_index])

    @property
    def crank_radius_m(self) -> float:
        return 0.5 * self.stroke_m

    @property
    def lambda_rod(self) -> float:
        """Crank radius over con-rod length."""
        return self.crank_radius_m / self.conrod_m

    @property
    def piston_area_m2(self) -> float:
        return 0.25 * math.pi * self.bore_m**2

    @property
    def displacement_m3(self) -> float:
        """Swept volume per cylinder [m^3]."""
        return self.piston_area_m2 * self.stroke_m

    @property
    def mean_inertia_kg_m2(self) -> np.ndarray:
        """Inertia per mass with the cycle-mean oscillating part m r^2 (1/2 + lambda^2/8) at the cranks."""
        j = self.inertia_kg_m2.copy()
        r, lam = self.crank_radius_m, self.lambda_rod
        j[list(self.crank_index)] += self.oscillating_mass_kg * r**2 * (0.5 + lam**2 / 8.0)
        return j

    @property
    def stiffness_Nm_rad(self) -> np.ndarray:
        """Stiffness between neighbouring masses (n_mass - 1), the coupling last [N m/rad]."""
        return np.append(self.shaft_stiffness_Nm_rad, self.coupling_stiffness_Nm_rad)

    @property
    def damping_Nms_rad(self) -> np.ndarray:
        """Damping between neighbouring masses (n_mass - 1), the coupling last [N m s/rad]."""
        return np.append(self.shaft_damping_Nms_rad, self.coupling_damping_Nms_rad)

    @property
    def friction_torque_Nm(self) -> float:
        """Mean friction torque per cylinder, fmep V_d / (4 pi) [N m]."""
        return self.friction_mep_Pa * self.displacement_m3 / (4.0 * math.pi)

    def charge_pressure_Pa(self, load: float) -> float:
        """Charge (inlet) pressure at `load` (fraction of rated power), linear idle..full [Pa]."""
        return self.charge_pressure_idle_Pa + load * (
            self.charge_pressure_full_Pa - self.charge_pressure_idle_Pa
        )

    def exhaust_pressure_Pa(self, load: float) -> float:
        """Exhaust back pressure at `load`, linear idle..full [Pa]."""
        return self.exhaust_pressure_idle_Pa + load * (
            self.exhaust_pressure_full_Pa - self.exhaust_pressure_idle_Pa
        )

    def with_rigid_crankshaft(self, factor: float = 100.0) -> EngineData:
        """Variant with the engine shaft segments (flange .. flywheel) `factor` times stiffer.

        Coupling, generator and grid are unchanged, the cylinders are identical as
        before. Used for section 4 of the paper (rigid crankshaft, identical cylinders).
        """
        if not factor >= 1.0:
            raise EngineDataError(
                f"{self.source}: with_rigid_crankshaft factor = {factor!r}; expected >= 1"
            )
        return dataclasses.replace(
            self,
            name=f"{self.name}-rigid",
            shaft_stiffness_Nm_rad=self.shaft_stiffness_Nm_rad * factor,
        )


def _fail(source, field, problem):
    raise EngineDataError(f"{source}: field '{field}': {problem}")


def _validate(e: EngineData) -> None:
    src = e.source
    problem = name_problem(e.name)  # the name becomes a file name (engine variants, FMUs)
    if problem:
        _fail(src, "engine.name", problem)
    if e.n_cyl < 1:
        _fail(src, "engine.n_cyl", f"{e.n_cyl}; expected a positive integer")
    if sorted(e.firing_order) != list(range(1, e.n_cyl + 1)):
        _fail(
            src,
            "engine.firing_order",
            f"{list(e.firing_order)} is not a permutation of cylinders 1..{e.n_cyl}",
        )
    if e.firing_order[0] != 1:
        _fail(
            src,
            "engine.firing_order",
            f"{list(e.firing_order)}; must start with cylinder 1 (TDC convention)",
        )
    positive = [
        "speed_rpm",
        "rated_power_W",
        "bore_m",
        "stroke_m",
        "conrod_m",
        "oscillating_mass_kg",
        "crankcase_pressure_Pa",
        "charge_pressure_idle_Pa",
        "charge_pressure_full_Pa",
        "exhaust_pressure_idle_Pa",
        "exhaust_pressure_full_Pa",
        "blowdown_rad",
        "lhv_J_kg",
        "combustion_efficiency",
        "wiebe_a",
        "injector_rate_kg_s",
        "u_max_s",
        "coupling_stiffness_Nm_rad",
        "grid_stiffness_Nm_rad",
    ]
    for f in positive:
        v = getattr(e, f)
        if not (math.isfinite(v) and v > 0):
            _fail(src, f, f"{v!r}; expected a positive finite number")
    for f in (
        "friction_mep_Pa",
        "injector_dead_time_s",
        "u_min_s",
        "crank_absolute_damping_Nms_rad",
        "coupling_damping_Nms_rad",
        "grid_damping_Nms_rad",
    ):
        v = getattr(e, f)
        if not (math.isfinite(v) and v >= 0):
            _fail(src, f, f"{v!r}; expected a non-negative finite number")
    if not e.compression_ratio > 1:
        _fail(src, "cylinder.compression_ratio", f"{e.compression_ratio}; expected > 1")
    if not e.lambda_rod < 1:
        _fail(
            src,
            "cylinder.conrod_m",
            f"{e.conrod_m}; must exceed the crank radius {e.crank_radius_m}",
        )
    for f in ("n_compression", "n_expansion"):
        if not 1.0 < getattr(e, f) < 1.67:
            _fail(
                src,
                f"cylinder.{f}",
                f"{getattr(e, f)}; expected a polytropic exponent in (1, 1.67)",
            )
    if not -math.pi < e.ivc_rad < e.soc_rad < e.evo_rad < e.evo_rad + e.blowdown_rad <= math.pi:
        _fail(
            src,
            "cylinder.ivc_deg/evo_deg/blowdown_deg, combustion.start_deg",
            "expected -180 < ivc < start of combustion < evo < evo + blowdown <= 180 deg",
        )
    if not e.combustion_efficiency <= 1:
        _fail(src, "combustion.efficiency", f"{e.combustion_efficiency}; expected <= 1")
    nw = len(e.wiebe_fraction)
    for f in ("wiebe_delay_rad", "wiebe_duration_rad", "wiebe_shape"):
        if len(getattr(e, f)) != nw:
            _fail(src, f, f"has {len(getattr(e, f))} entries; combustion.fraction has {nw}")
    if nw < 1 or abs(sum(e.wiebe_fraction) - 1.0) > 1e-9 or min(e.wiebe_fraction) <= 0:
        _fail(
            src,
            "combustion.fraction",
            f"{list(e.wiebe_fraction)}; expected positive values summing to 1",
        )
    if min(e.wiebe_duration_rad) <= 0 or min(e.wiebe_shape) < 0 or min(e.wiebe_delay_rad) < 0:
        _fail(
            src,
            "combustion.duration_deg/shape_m/delay_deg",
            "durations > 0, shapes >= 0, delays >= 0 expected",
        )
    end = e.soc_rad + max(d + w for d, w in zip(e.wiebe_delay_rad, e.wiebe_duration_rad))
    if end > e.evo_rad:
        _fail(
            src,
            "combustion.duration_deg",
            f"combustion ends at {end / _DEG:.1f} deg after EVO {e.evo_rad / _DEG:.1f} deg",
        )
    if not e.u_min_s < e.u_max_s:
        _fail(src, "injector.u_min_s", f"{e.u_min_s}; expected < u_max_s = {e.u_max_s}")
    n = len(e.mass_names)
    if len(set(e.mass_names)) != n:
        _fail(src, "shaft.mass_names", "names are not unique")
    expected = [f"crank{c}" for c in range(1, e.n_cyl + 1)] + ["flywheel", "generator"]
    for name in expected:
        if name not in e.mass_names:
            _fail(
                src,
                "shaft.mass_names",
                f"missing '{name}' (need crank1..crank{e.n_cyl}, flywheel, generator)",
            )
    if e.mass_names[-2:] != ("flywheel", "generator"):
        _fail(
            src, "shaft.mass_names", "must end with 'flywheel', 'generator' (coupling between them)"
        )
    extra = [m for m in e.mass_names if m.startswith("crank") and m not in expected]
    if extra:
        _fail(src, "shaft.mass_names", f"{extra} do not match n_cyl = {e.n_cyl}")
    for f, size in (
        ("inertia_kg_m2", n),
        ("shaft_stiffness_Nm_rad", n - 2),
        ("shaft_damping_Nms_rad", n - 2),
    ):
        a = getattr(e, f)
        if a.shape != (size,):
            _fail(src, f, f"has {a.size} entries; expected {size} for {n} masses")
        if not np.all(np.isfinite(a)):
            _fail(src, f, "contains non-finite values")
    for f in ("inertia_kg_m2", "shaft_stiffness_Nm_rad"):
        a = getattr(e, f)
        if np.any(a <= 0):
            i = int(np.argmin(a))
            _fail(src, f, f"entry {i} = {a[i]!r}; expected positive values")
    if np.any(e.shaft_damping_Nms_rad < 0):
        _fail(src, "shaft_damping_Nms_rad", "expected non-negative values")


def _check_type(kind, value):
    if kind == "str":
        return isinstance(value, str)
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "float":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if not isinstance(value, list):
        return False
    return all(_check_type(kind[:-2], v) for v in value)


def list_engines(engine_dir: Path = ENGINE_DIR) -> list[str]:
    """Names of the shipped engine data files (in `engine_dir`, default `ENGINE_DIR`)."""
    return sorted(p.stem for p in Path(engine_dir).glob("*.toml"))


def load_engine(
    name_or_path: str | Path = DEFAULT_ENGINE, engine_dir: Path = ENGINE_DIR
) -> EngineData:
    """Load and validate an engine: a shipped name (see `list_engines`) or a TOML path.

    The file is read as UTF-8 whatever the locale. `engine_dir` is the folder of the
    shipped engines (an FMU passes its own resources copy).

    Raises
    ------
    EngineDataError
        Unknown or missing sections and fields, wrong types, non-positive inertias or
        stiffnesses, a firing order that is not a permutation, disagreeing lengths.
    """
    text, shipped = str(name_or_path), list_engines(engine_dir)
    path = Path(engine_dir) / f"{text}.toml" if text in shipped else Path(text)
    if not is_file(path):
        raise EngineDataError(f"{path}: no such engine file; shipped engines: {shipped}")
    src = str(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise EngineDataError(f"{src}: not UTF-8 text: {exc}") from None
    except (tomllib.TOMLDecodeError, RecursionError) as exc:  # RecursionError: deep nesting
        raise EngineDataError(f"{src}: not valid TOML: {exc}") from None
    except (OSError, ValueError) as exc:  # ValueError: not UTF-8
        raise EngineDataError(f"{src}: cannot read (UTF-8 TOML expected): {exc}") from None
    unknown = sorted(set(raw) - set(_SCHEMA))
    if unknown:
        _fail(src, unknown[0], f"unknown section; allowed: {sorted(_SCHEMA)}")
    kw: dict = {"source": src}
    for section, fields in _SCHEMA.items():
        table = raw.get(section)
        if not isinstance(table, dict):
            _fail(src, section, "missing section")
        extra = sorted(set(table) - set(fields))
        if extra:
            _fail(src, f"{section}.{extra[0]}", f"unknown field; allowed: {sorted(fields)}")
        for key, (kind, attr, factor) in fields.items():
            if key not in table:
                _fail(src, f"{section}.{key}", "missing")
            value = table[key]
            if not _check_type(kind, value):
                _fail(src, f"{section}.{key}", f"{value!r} has the wrong type; expected {kind}")
            if kind == "float":
                value = float(value) * factor
            elif kind == "float[]":
                value = [float(v) * factor for v in value]
            kw[attr] = value
    psi, order = kw.pop("_psi"), kw.pop("_psi_order")
    if not (psi >= 0 and order > 0):
        _fail(
            src,
            "coupling.relative_damping/damping_reference_order",
            f"{psi}, {order}; expected >= 0 and > 0",
        )
    if not (math.isfinite(kw["speed_rpm"]) and kw["speed_rpm"] > 0):  # divides below
        _fail(src, "engine.speed_rpm", f"{kw['speed_rpm']}; expected a positive number")
    # equivalent viscous damping c = psi K / (2 pi Omega) at the reference order (engine-data.md)
    omega_ref = order * kw["speed_rpm"] * math.pi / 30.0
    kw["coupling_damping_Nms_rad"] = (
        psi * kw["coupling_stiffness_Nm_rad"] / (2.0 * math.pi * omega_ref)
    )
    if kw["n_cyl"] != len(kw["firing_order"]):
        _fail(
            src,
            "engine.firing_order",
            f"has {len(kw['firing_order'])} entries; n_cyl = {kw['n_cyl']}",
        )
    return EngineData(**kw)
