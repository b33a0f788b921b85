"""The common part of the three pythonfmu adapters: ports, lifecycle, fast get/set, FMU state.

An adapter registers its ports with `Adapter.port` (name, type, causality, unit,
description), builds its model from the parameters in `_build` and, per communication
step, copies inputs in, calls the model and copies outputs out in `_step`. All port values
live in flat arrays indexed by value reference, so that `get_real` / `set_real` are one
numpy indexing each instead of one Python getter call per variable.

Lifecycle (FMI 2.0 co-simulation): instantiate -> (set parameters) -> setupExperiment ->
enterInitializationMode -> (set parameters and inputs, read initial outputs) ->
exitInitializationMode -> doStep(t, h) with t = previous t + h. The model is built from
the parameters when initial outputs are first read in initialisation mode and again at
exitInitializationMode if a parameter changed since; a bad parameter raises `ModelError`
naming the FMU variable (pythonfmu reports every Python exception as fmi2Fatal with the
message logged; our loader, fmus/fmi2_shim.c, turns it into fmi2Error when `_keep_alive`
says the interpreter is intact). Fixed parameters cannot be set after initialisation.

Outputs change only in `_build` and `_step`, never when an input is set: no output depends
directly on an input, which is what the generated ModelStructure declares.

`canGetAndSetFMUstate` is declared: `_get_fmu_state` returns a deep copy of every port
value, the clock and the model's complete state (`_save_model`), and `_set_fmu_state`
restores copies of it, so a state can be restored any number of times.
"""

from __future__ import annotations

import ctypes
import functools
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import (
    Boolean,
    Fmi2Causality,
    Fmi2Initial,
    Fmi2Slave,
    Fmi2Variability,
    Integer,
    Real,
    String,
)
from pythonfmu.default_experiment import DefaultExperiment

from models.closed_loop import DEFAULT_STEP_S  # the co-simulation contract's step [s]
from models.engine_data import DEFAULT_ENGINE, ENGINE_DIR, load_engine
from models.errors import ModelError

#: file in an FMU's resources/ written by fmus.build with the build-time choices
BUILD_CONFIG_FILE = "powerbalance_build.json"

#: the package fmus.build bundled this module into ("" when run from the source tree)
BUNDLE = __name__.removesuffix(".fmus.adapter") if __name__.endswith(".fmus.adapter") else ""

#: SI base-unit exponents of the units our ports use (FMI 2.0 UnitDefinitions)
UNITS = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "s": {"s": 1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "J/s": {"kg": 1, "m": 2, "s": -3},
    "kg": {"kg": 1},
    "Hz": {"s": -1},
}

_TYPES = {"Real": Real, "Integer": Integer, "String": String, "Boolean": Boolean}
_CAUSALITY = {c.name: c for c in Fmi2Causality}
_VARIABILITY = {v.name: v for v in Fmi2Variability}


@dataclass(frozen=True)
class PortSpec:
    """An FMU variable as the adapter declares it (value reference = position)."""

    name: str
    type: str
    causality: str
    variability: str
    unit: str
    description: str


def read_build_config(resources) -> dict:
    """The build-time choices stored in an FMU's resources (engine, slots, start values).

    Without a resources folder holding the file (an adapter constructed directly), the
    defaults are the shipped default engine and the contract's slot count.
    """
    if resources:
        path = Path(resources) / BUILD_CONFIG_FILE
        if path.is_file():
            return json.loads(path.read_text(encoding="utf-8"))
    return {"engine": DEFAULT_ENGINE}


def shipped_engine_dir(resources) -> Path:
    """The shipped engines of this instance: the copy in its own resources folder (not the
    folder of the first instance of this build in the process, which its host may have
    deleted), or models/data/engines when run from the source tree."""
    if BUNDLE and resources:
        return Path(resources) / BUNDLE / "models" / "data" / "engines"
    return ENGINE_DIR


def resolve_engine(value: str, resources):
    """Load the engine named by the `engine` parameter: a file bundled in resources/, a
    shipped engine name or a path."""
    if resources and value and (Path(resources) / value).is_file():
        return load_engine(Path(resources) / value)
    return load_engine(value, shipped_engine_dir(resources))


def with_parameter_names(make, parameters: dict, *args, unknown: str | None = None):
    """``make(*args)``; a ModelError names the FMU parameter instead of the model's field.

    parameters : model field -> FMU parameter. A field not in it is kept, or replaced by
        ``unknown`` if given.
    """
    try:
        return make(*args)
    except ModelError as exc:
        field, _, rest = str(exc).partition(": ")
        name = parameters.get(field, field if unknown is None else unknown)
        raise ModelError(f"{name}: {rest}") from None


def fmi_entry(method):
    """Mark a method that pythonfmu's C layer calls: an exception it raises is kept from
    corrupting the interpreter.

    pythonfmu 0.7.0 releases its references to the instance, its class and its log queue
    when a Python exception reaches it (then reports fmi2Fatal), and releases them again
    when the instance is freed; that double release crashes the host later. One extra
    reference to each, taken per exception, makes the second release harmless.
    """

    @functools.wraps(method)
    def call(self, *args):
        if self._in_entry:  # an entry point called by another one
            return method(self, *args)
        self._in_entry = True
        try:
            return method(self, *args)
        except BaseException as exc:  # KeyboardInterrupt too (a second SIGINT/SIGTERM)
            _keep_alive(self, exc)
            raise
        finally:
            self._in_entry = False

    return call


def _keep_alive(adapter, exc):
    """The extra references of `fmi_entry` for the exception `exc` on its way to the C
    layer: once per exception, however many guarded frames it leaves. An `Exception`
    other than MemoryError leaves the interpreter intact: our loader is told so and the
    call returns fmi2Error (this instance failed), not fmi2Fatal (all are unusable)."""
    if adapter._hosted and not getattr(exc, "_powerbalance_kept", False):
        exc._powerbalance_kept = True
        for obj in (adapter, type(adapter), adapter.log_queue):
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
        if adapter._recoverable and isinstance(exc, Exception) and not isinstance(exc, MemoryError):
            adapter._recoverable()


def _recoverable_marker(resources, model_identifier: str):
    """``powerbalance_error_is_recoverable`` of our loader (fmus/fmi2_shim.c) in the FMU
    binary of this resources folder if the process has it loaded, else None (a Python
    host of pythonfmu's bare library, an adapter constructed directly)."""
    if not (resources and sys.platform.startswith("linux")):
        return None
    binary = Path(resources).parent / "binaries" / "linux64" / f"{model_identifier}.so"
    try:
        library = ctypes.CDLL(str(binary), mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        marker = library.powerbalance_error_is_recoverable
    except (OSError, AttributeError):
        return None
    marker.restype, marker.argtypes = None, []
    return marker


class Adapter(Fmi2Slave):
    """Base class of the FMU adapters (see the module docstring)."""

    author = "powerbalance"
    license = "MIT"
    version = "0.1.0"
    default_experiment = DefaultExperiment(start_time=0.0, step_size=DEFAULT_STEP_S)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._hosted = "logger" in kwargs  # constructed by pythonfmu's C layer, not by Python
        self._recoverable = _recoverable_marker(self.resources, type(self).__name__)
        self.build_config = read_build_config(self.resources)
        self.specs: list[PortSpec] = []
        self._values: list = []  # start values, by value reference
        self._t = 0.0
        self._initialised = False
        self._dirty = True  # parameters changed since the model was built

    # ------------------------------------------------------------------ ports
    def port(self, name, type_, causality, variability=None, start=None, unit="", description=""):
        """Register a port; returns its value reference. Values live in flat arrays."""
        if variability is None:
            variability = {
                "parameter": "fixed",
                "calculatedParameter": "fixed",
                "output": "discrete",
                "input": "continuous",
            }[causality]
            if type_ == "Real" and causality == "output":
                variability = "continuous"
        vr = len(self.specs)
        self.specs.append(PortSpec(name, type_, causality, variability, unit, description))
        self._values.append(
            start
            if start is not None
            else {"Real": 0.0, "Integer": 0, "String": "", "Boolean": False}[type_]
        )
        kw = dict(
            causality=_CAUSALITY[causality],
            variability=_VARIABILITY[variability],
            description=description or None,
            getter=lambda vr=vr: self._get_one(vr),
            setter=lambda v, vr=vr: self._set_one(vr, v),
        )
        if causality in ("parameter", "input"):
            kw["start"] = self._values[vr]
        elif causality == "calculatedParameter":
            kw["initial"] = Fmi2Initial.calculated
        self.register_variable(_TYPES[type_](name, **kw), nested=False)
        return vr

    def ports(self, names, type_, causality, **kw) -> np.ndarray:
        """Register several ports; returns their value references as an index array."""
        return np.array([self.port(n, type_, causality, **kw) for n in names], dtype=np.intp)

    @staticmethod
    def span(vrs) -> slice:
        """The value references ``vrs`` (consecutive, as `ports` registers them) as a slice."""
        vrs = np.asarray(vrs, dtype=np.intp)
        if not (vrs.size and np.array_equal(vrs, np.arange(vrs[0], vrs[0] + vrs.size))):
            raise ValueError(f"value references {vrs.tolist()} are not consecutive")
        return slice(int(vrs[0]), int(vrs[0]) + vrs.size)

    def finish_ports(self):
        """Create the flat value arrays; call once at the end of __init__, after every port."""
        n = len(self.specs)
        types = np.array([s.type for s in self.specs])
        self._reals = np.zeros(n)
        self._ints = np.zeros(n, dtype=np.int64)
        self._other = {}  # String and Boolean values by value reference
        for vr, (s, v) in enumerate(zip(self.specs, self._values)):
            if s.type == "Real":
                self._reals[vr] = v
            elif s.type == "Integer":
                self._ints[vr] = v
            else:
                self._other[vr] = v
        self._types = types
        self._get_index = {"Real": {}, "Integer": {}}  # checked value references -> index
        self._set_index = {"Real": {}, "Integer": {}}
        self._is_param = np.array([s.causality == "parameter" for s in self.specs])
        self._settable = np.array([s.causality in ("parameter", "input") for s in self.specs])
        self._by_name = {s.name: vr for vr, s in enumerate(self.specs)}

    def _get_one(self, vr):
        s = self.specs[vr]
        if s.type == "Real":
            return float(self._reals[vr])
        if s.type == "Integer":
            return int(self._ints[vr])
        return self._other[vr]

    def _set_one(self, vr, value):
        self._check_settable([vr])
        s = self.specs[vr]
        if s.type == "Real":
            self._reals[vr] = value
        elif s.type == "Integer":
            self._ints[vr] = value
        else:
            self._other[vr] = value

    def _check_settable(self, vrs):
        if not self._settable[vrs].all():
            name = self.specs[int(np.asarray(vrs)[~self._settable[vrs]][0])].name
            raise ModelError(
                f"{name}: is not an input or parameter of {type(self).__name__}; it cannot be set"
            )
        params = self._is_param[vrs]
        if params.any():
            if self._initialised:
                name = self.specs[int(np.asarray(vrs)[params][0])].name
                raise ModelError(
                    f"{name}: is a fixed parameter of {type(self).__name__}; "
                    "it can only be set before exitInitializationMode"
                )
            self._dirty = True

    def value(self, name):
        """Current value of the port `name` (parameters when building the model)."""
        return self._get_one(self._by_name[name])

    def values(self, vrs) -> np.ndarray:
        """Current Real values at the value references `vrs` (a copy)."""
        return self._reals[vrs]

    def engine_parameter(self, n_cyl: int):
        """The engine the `engine` parameter names, checked against the built port count."""
        value = self.value("engine")
        try:
            engine = resolve_engine(value, self.resources)
        except ModelError as exc:
            raise ModelError(f"engine: {value!r}: {exc}") from None
        if engine.n_cyl != n_cyl:
            raise ModelError(
                f"engine: {value!r} has {engine.n_cyl} cylinders but this FMU was built "
                f"with {n_cyl} (ports u[1]..u[{n_cyl}]); build the FMUs for that engine"
            )
        return engine

    # ------------------------------------------------------------------ fast get/set
    # After initialisation a value-reference list that passed the checks once is looked up
    # by its tuple: one dict lookup gives the index (a slice when the references are
    # consecutive) into the value array, no type or causality check and no numpy array
    # built per call. Any other call takes the checked path, which fills the cache.

    # (the `fmi_entry` guard written out: a try costs nothing until it catches; the four
    # are written out per type because a shared factory's getattr for the value array
    # cost ~0.1 us per call, ~1 us per communication step, benchmarks/bench_fmu_overhead.py)
    def get_real(self, vrs):
        try:
            index = self._get_index["Real"].get(tuple(vrs)) if self._initialised else None
            if index is None:
                return self._get_checked(vrs, "Real")
            return self._reals[index].tolist()
        except BaseException as exc:
            _keep_alive(self, exc)
            raise

    def set_real(self, vrs, values):
        try:
            index = self._set_index["Real"].get(tuple(vrs)) if self._initialised else None
            if index is None:
                self._set_checked(vrs, values, "Real")
            else:
                self._reals[index] = values
        except BaseException as exc:
            _keep_alive(self, exc)
            raise

    def get_integer(self, vrs):
        try:
            index = self._get_index["Integer"].get(tuple(vrs)) if self._initialised else None
            if index is None:
                return self._get_checked(vrs, "Integer")
            return self._ints[index].tolist()
        except BaseException as exc:
            _keep_alive(self, exc)
            raise

    def set_integer(self, vrs, values):
        try:
            index = self._set_index["Integer"].get(tuple(vrs)) if self._initialised else None
            if index is None:
                self._set_checked(vrs, values, "Integer")
            else:
                self._ints[index] = values
        except BaseException as exc:
            _keep_alive(self, exc)
            raise

    @fmi_entry
    def _get_checked(self, vrs, type_):
        index = self._checked_index(vrs, type_, "get")
        self._refresh()
        if self._initialised:
            self._cache(self._get_index[type_], vrs, index)
        return (self._reals if type_ == "Real" else self._ints)[index].tolist()

    @fmi_entry
    def _set_checked(self, vrs, values, type_):
        index = self._checked_index(vrs, type_, "set")
        self._check_settable(index)
        (self._reals if type_ == "Real" else self._ints)[index] = values
        if not self._is_param[index].any():  # inputs only: no parameter bookkeeping
            self._cache(self._set_index[type_], vrs, index)

    def _checked_index(self, vrs, type_, verb):
        index = np.asarray(vrs, dtype=np.intp)
        if index.size and not (0 <= index.min() and index.max() < len(self.specs)):
            raise ValueError(
                f"{verb}_{type_.lower()}: value references {index.tolist()} outside "
                f"0..{len(self.specs) - 1}"
            )
        wrong = index[self._types[index] != type_]
        if wrong.size:
            raise TypeError(
                f"{verb}_{type_.lower()}: value references {wrong.tolist()} are not {type_}"
            )
        return index

    _CACHE_SIZE = 64

    def _cache(self, cache, vrs, index):
        """Remember a checked value-reference list (a bounded number of them)."""
        if len(cache) < self._CACHE_SIZE:
            consecutive = index.size and np.array_equal(
                index, np.arange(index[0], index[0] + index.size)
            )
            cache[tuple(vrs)] = (
                slice(int(index[0]), int(index[0]) + index.size) if consecutive else index
            )

    @fmi_entry
    def set_boolean(self, vrs, values):
        super().set_boolean(vrs, values)

    @fmi_entry
    def set_string(self, vrs, values):
        super().set_string(vrs, values)

    def _refresh(self):
        """In initialisation mode, outputs follow the parameters set so far."""
        if self._dirty and not self._initialised and self._in_init:
            self._configure()

    # ------------------------------------------------------------------ lifecycle
    _in_init = False
    _in_entry = False

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t = float(start_time)

    def enter_initialization_mode(self):
        self._in_init = True

    @fmi_entry
    def exit_initialization_mode(self):
        if self._dirty:
            self._configure()
        self._in_init = False
        self._initialised = True

    def _configure(self):
        try:
            self._build()
        except ModelError as exc:
            raise ModelError(f"{type(self).__name__} '{self.instance_name}': {exc}") from None
        self._dirty = False

    def do_step(self, current_time, step_size):
        # an `fmi_entry` written out (once per step and FMU, the wrapper's call costs):
        # no adapter's _step calls another entry point
        try:
            if not self._initialised:
                raise ModelError(f"{type(self).__name__}: doStep before exitInitializationMode")
            if not (step_size > 0 and abs(current_time - self._t) <= 1e-6 * step_size):
                raise ModelError(
                    f"doStep: current_time = {current_time!r}, step_size = {step_size!r}; "
                    f"expected current_time = {self._t!r} (the end of the previous step) "
                    "and step_size > 0"
                )
            self._step(current_time, step_size)
        except BaseException as exc:
            _keep_alive(self, exc)
            raise
        self._t = current_time + step_size
        return True

    # ------------------------------------------------------------------ what adapters define
    def _build(self):
        """Build the model from the parameters and publish the initial outputs."""
        raise NotImplementedError

    def _step(self, t, h):
        """Copy inputs in, advance the model over [t, t + h], copy outputs out."""
        raise NotImplementedError

    def _save_model(self):
        """A copy of the model's complete state."""
        raise NotImplementedError

    def _restore_model(self, state):
        """Restore a state returned by `_save_model` (without consuming it)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self):
        return {
            "reals": self._reals.copy(),
            "ints": self._ints.copy(),
            "other": dict(self._other),
            "t": self._t,
            "flags": (self._initialised, self._dirty, self._in_init),
            "model": self._save_model() if not self._dirty else None,
        }

    @fmi_entry
    def _set_fmu_state(self, state):
        self._reals = state["reals"].copy()
        self._ints = state["ints"].copy()
        self._other = dict(state["other"])
        self._t = state["t"]
        self._initialised, self._dirty, self._in_init = state["flags"]
        if state["model"] is not None:
            self._restore_model(state["model"])

    # ------------------------------------------------------------------ model description
    def to_xml(self, model_options=None) -> Element:
        """pythonfmu's model description plus units, descriptions and a complete
        ModelStructure (outputs without direct feedthrough, InitialUnknowns)."""
        root = super().to_xml(model_options or {})
        root.attrib.pop("generationDateAndTime", None)  # reproducible builds
        used = []
        for sv, spec in zip(root.find("ModelVariables"), self.specs):
            if spec.unit:
                sv.find("Real").set("unit", spec.unit)
                if spec.unit not in used:
                    used.append(spec.unit)
        if used:
            units = Element("UnitDefinitions")
            for u in sorted(used):
                SubElement(
                    SubElement(units, "Unit", name=u),
                    "BaseUnit",
                    {k: str(v) for k, v in UNITS[u].items()},
                )
            root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        index = {s.name: i + 1 for i, s in enumerate(self.specs)}
        outputs = [s for s in self.specs if s.causality == "output"]
        initial = [s for s in self.specs if s.causality in ("output", "calculatedParameter")]
        params = " ".join(str(index[s.name]) for s in self.specs if s.causality == "parameter")
        if outputs:
            node = SubElement(structure, "Outputs")
            for s in outputs:
                SubElement(node, "Unknown", index=str(index[s.name]), dependencies="")
        if initial:
            node = SubElement(structure, "InitialUnknowns")
            for s in initial:
                attrib = {"index": str(index[s.name]), "dependencies": params}
                if params:
                    attrib["dependenciesKind"] = " ".join(["dependent"] * len(params.split()))
                SubElement(node, "Unknown", attrib)
        return root
