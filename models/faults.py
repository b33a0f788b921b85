"""Plant-side and sensor-side faults on a schedule, for the fault scenarios.

Engine faults act on the fuel each injector delivers, between the controller's command and
the plant: an injector that delivers ``f`` times its fuel sees the command
``u' = u_dead + f (u - u_dead)`` (the plant's injector law m_f = gain k (u - u_dead) + offset,
models.cylinder.delivered_fuel_kg, so the fuel above the offset is scaled by ``f``), clipped
to the engine's injection range.

- :class:`InjectorFault`: from ``start_s`` cylinder ``cylinder`` delivers ``factor`` times
  its fuel (0: fuel cut, a misfiring cylinder; 0.1: a weak one, beyond what the injection
  limits can correct), drifting by ``drift_per_s`` per second after that until ``end_s``
  (injector drift), then staying where it drifted to.
- :class:`LoadStep`: from ``start_s`` every cylinder's fuel changes by ``fraction`` (the
  governor's answer to a load step on the generator).

Sensor faults act on the encoder events:

- :class:`SensorFault` ``missing_ticks`` (every ``every``-th flywheel tick is lost),
  ``stuck_timer`` (the capture timer stops: every event reports the last time captured),
  ``noise`` (Gaussian timing noise of ``amount`` [s] RMS on the flywheel ticks), each
  between ``start_s`` and ``end_s``. Tooth-spacing errors are a property of the encoder
  (models.sensors.EncoderConfig.flywheel_mark_error_rad).

:class:`FaultyPlant` and :class:`FaultyEncoder` wrap a Plant and an Encoder with the same
stepping interface (docs/architecture.md), so models.closed_loop runs them unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.errors import ModelError
from models.sensors import Events
from models.stepping import PLANT_OUTPUTS, forwards

SENSOR_FAULTS = ("missing_ticks", "stuck_timer", "noise")


#: "never" for every end time of a fault [s]; the scenario writes it as an absent key, the
#: FMUs as 0.0 (fmus.ports.fmi_time / model_time map it across the FMI boundary)
NEVER_S = np.inf


def _check_time(name: str, value: float) -> None:
    if not (np.isfinite(value) and value >= 0.0):
        raise ModelError(f"{name}: must be a finite time >= 0 s, got {value!r}")


@dataclass(frozen=True)
class InjectorFault:
    """Cylinder ``cylinder`` (1..N) delivers ``factor + drift_per_s (min(t, end_s) - start_s)``
    times its fuel from ``start_s`` [s] (never below 0)."""

    cylinder: int
    start_s: float = 0.0
    factor: float = 1.0
    drift_per_s: float = 0.0
    end_s: float = NEVER_S

    def __post_init__(self):
        if not isinstance(self.cylinder, (int, np.integer)) or self.cylinder < 1:
            raise ModelError(f"cylinder: must be a cylinder number >= 1, got {self.cylinder!r}")
        _check_time("start_s", self.start_s)
        if not (np.isfinite(self.factor) and self.factor >= 0.0):
            raise ModelError(f"factor: must be finite and >= 0 (0 = fuel cut), got {self.factor!r}")
        if not np.isfinite(self.drift_per_s):
            raise ModelError(f"drift_per_s: must be finite [1/s], got {self.drift_per_s!r}")
        if not self.end_s > self.start_s:
            raise ModelError(f"end_s: must be after start_s = {self.start_s}, got {self.end_s!r}")


@dataclass(frozen=True)
class LoadStep:
    """Every cylinder's fuel changes by ``fraction`` (e.g. 0.2: +20 %) from ``start_s`` [s]."""

    start_s: float
    fraction: float

    def __post_init__(self):
        _check_time("start_s", self.start_s)
        if not (np.isfinite(self.fraction) and self.fraction > -1.0):
            raise ModelError(f"fraction: must be finite and > -1, got {self.fraction!r}")


@dataclass(frozen=True)
class SensorFault:
    """A fault of the flywheel encoder between ``start_s`` and ``end_s`` [s]; see the module."""

    kind: str
    start_s: float = 0.0
    end_s: float = NEVER_S
    every: int = 10
    amount: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if self.kind not in SENSOR_FAULTS:
            raise ModelError(f"kind: must be one of {SENSOR_FAULTS}, got {self.kind!r}")
        _check_time("start_s", self.start_s)
        if not self.end_s > self.start_s:
            raise ModelError(f"end_s: must be after start_s = {self.start_s}, got {self.end_s!r}")
        if not isinstance(self.every, (int, np.integer)) or self.every < 2:
            raise ModelError(f"every: must be an integer >= 2, got {self.every!r}")
        if self.kind == "noise" and not (np.isfinite(self.amount) and self.amount > 0.0):
            raise ModelError(f"amount: noise needs an RMS > 0 s, got {self.amount!r}")


def fuel_factors(faults, t: float, n_cyl: int) -> np.ndarray:
    """(n_cyl,) factor on each cylinder's fuel at time ``t`` [s] from InjectorFault/LoadStep."""
    f = np.ones(n_cyl)
    for fault in faults:
        if t < fault.start_s:
            continue
        if isinstance(fault, LoadStep):
            f *= 1.0 + fault.fraction
        elif isinstance(fault, InjectorFault):
            if fault.cylinder > n_cyl:
                raise ModelError(f"cylinder: {fault.cylinder} > the engine's {n_cyl} cylinders")
            drift = fault.drift_per_s * (min(t, fault.end_s) - fault.start_s)
            f[fault.cylinder - 1] *= max(fault.factor + drift, 0.0)
    return f


@forwards("plant", PLANT_OUTPUTS)
class FaultyPlant:
    """A Plant whose injectors deliver `fuel_factors` times their fuel (see the module).

    A `models.stepping.SteppablePlant`: advance() applies the faults, every other member is
    the wrapped plant's (``.plant``)."""

    def __init__(self, plant, faults):
        self.plant = plant
        self.faults = tuple(faults)
        bad = [f for f in self.faults if not isinstance(f, (InjectorFault, LoadStep))]
        if bad:
            raise ModelError(f"faults: {bad[0]!r} is not an InjectorFault or LoadStep")
        fuel_factors(self.faults, np.inf, plant.engine.n_cyl)  # cylinder numbers
        self.u_applied_s = None

    def advance(self, h: float, u_s) -> None:
        """Advance with the commands ``u_s`` as the faulty injectors see them."""
        e = self.plant.engine
        u = np.asarray(u_s, dtype=float)
        f = fuel_factors(self.faults, self.plant.t, e.n_cyl)
        dead = e.injector_dead_time_s
        applied = np.where(u > dead, dead + f * (u - dead), u)
        self.u_applied_s = np.clip(applied, e.u_min_s, e.u_max_s)
        self.plant.advance(h, self.u_applied_s)


@forwards("encoder", ("config",))
class FaultyEncoder:
    """An Encoder whose flywheel events suffer `SensorFault`s (see the module).

    A `models.stepping.EventEncoder` (update, get_state, set_state apply or keep the faults;
    ``config`` is the wrapped encoder's, ``.encoder``). It has no ``update_times``: the
    faults act on arrays of events."""

    def __init__(self, encoder, faults):
        self.encoder = encoder
        self.faults = tuple(faults)
        self._count = 0  # flywheel ticks seen (for missing_ticks)
        self._last = -np.inf  # last time the timer captured
        self._rng = {id(f): np.random.default_rng(f.seed) for f in self.faults}

    def get_state(self) -> dict:
        """The wrapped encoder's state (`Encoder.get_state`) and the faults' own (a copy)."""
        return {
            "encoder": self.encoder.get_state(),
            "count": self._count,
            "last": self._last,
            "rng": [self._rng[id(f)].bit_generator.state for f in self.faults],
        }

    def set_state(self, state: dict) -> None:
        """Restore a state returned by `get_state`."""
        self.encoder.set_state(state["encoder"])
        self._count, self._last = state["count"], state["last"]
        for f, rng in zip(self.faults, state["rng"]):
            self._rng[id(f)].bit_generator.state = rng

    def update(self, t, phi_f, w_f, phi_g, w_g) -> Events:
        """The encoder's events of (t_prev, t] with the faults applied."""
        ev = self.encoder.update(t, phi_f, w_f, phi_g, w_g)
        fw = np.asarray(ev.flywheel_s, dtype=float).copy()
        keep = np.ones(fw.size, dtype=bool)
        index = self._count + np.arange(fw.size)
        self._count += fw.size
        for fault in self.faults:
            on = (fw >= fault.start_s) & (fw < fault.end_s)
            if fault.kind == "missing_ticks":
                keep &= ~(on & (index % fault.every == 0))
            elif fault.kind == "noise":
                fw[on] += self._rng[id(fault)].normal(0.0, fault.amount, int(on.sum()))
        channels = [
            fw[keep],
            *(
                np.asarray(getattr(ev, c), dtype=float).copy()
                for c in ("generator_s", "cam_s", "generator_index_s")
            ),
        ]
        for fault in self.faults:
            if fault.kind == "stuck_timer":
                for x in channels:
                    on = (x >= fault.start_s) & (x < fault.end_s)
                    x[on] = max(self._last, fault.start_s)
        stamps = np.concatenate(channels)
        if stamps.size:
            self._last = max(self._last, float(stamps.max()))
        return Events(*channels)
