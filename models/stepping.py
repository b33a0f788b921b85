"""The stepping interfaces of the closed loop (docs/architecture.md): a steppable plant and an
event encoder, as `typing.Protocol` classes.

One step of the monolithic loop and of the co-simulation is
``plant.advance(h, u)`` -> ``encoder.update(t + h, *plant outputs)`` -> the balancer.
`models.plant.Plant` and `models.sensors.Encoder` implement them; so do the wrappers that
change what they do (`models.faults.FaultyPlant`, `models.faults.FaultyEncoder`, the
monolithic master's recording plant), which forward exactly these members and nothing else.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    import numpy as np

    from models.engine_data import EngineData
    from models.sensors import EncoderConfig, Events

#: the members of SteppablePlant a wrapper forwards to the plant it wraps (all but advance)
PLANT_OUTPUTS = (
    "engine",
    "t",
    "u_nominal_s",
    "flywheel_angle",
    "flywheel_speed",
    "generator_angle",
    "generator_speed",
    "shaft_outputs",
    "indicated_work_J",
    "mean_power_W",
    "get_state",
    "set_state",
)


@runtime_checkable
class SteppablePlant(Protocol):
    """A plant advanced by communication steps with per-cylinder injections (SI units)."""

    engine: EngineData
    t: float  # simulated time [s]
    u_nominal_s: np.ndarray  # (N,) injection durations that give the load [s]
    flywheel_angle: float  # phi_f [rad], 0 (mod 4 pi) at cylinder 1's firing TDC
    flywheel_speed: float  # [rad/s]
    generator_angle: float  # phi_g [rad]
    generator_speed: float  # [rad/s]
    shaft_outputs: tuple  # the four above, in that order
    indicated_work_J: np.ndarray  # (N,) true work of each cylinder's latest cycle [J]
    mean_power_W: float  # grid power over the latest cycle [W]

    def advance(self, h: float, u_s) -> None:
        """t -> t + h [s] with injection durations u_s (N,) [s]."""

    def get_state(self) -> dict:
        """The complete state (for FMU get/set state)."""

    def set_state(self, state: dict) -> None:
        """Restore a state returned by get_state."""


@runtime_checkable
class EventEncoder(Protocol):
    """The measurement chain: plant samples one step apart in, event times out."""

    config: EncoderConfig

    def update(self, t: float, phi_f: float, w_f: float, phi_g: float, w_g: float) -> Events:
        """The events of (t_prev, t] [s]."""

    def get_state(self) -> dict:
        """The complete state (last sample, noise generators)."""

    def set_state(self, state: dict) -> None:
        """Restore a state returned by get_state."""


def forwards(attribute: str, names):
    """Class decorator: read-only properties that forward `names` to ``self.<attribute>``, the
    interface members a wrapper does not change (listed, so that nothing else leaks through)."""

    def decorate(cls):
        for name in names:
            getter = lambda self, n=name: getattr(getattr(self, attribute), n)  # noqa: E731
            setattr(cls, name, property(getter, doc=f"``self.{attribute}.{name}``"))
        return cls

    return decorate
