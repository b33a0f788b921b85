"""Port names of the three FMUs and the port contract a plant FMU must meet.

Names follow docs/architecture.md: per-cylinder ports are FMI structured names
``u[1]`` .. ``u[N]`` (index = cylinder number), encoder events travel in fixed-size slots
per communication step: a count ``<ch>_n`` and times ``<ch>_t[1]`` .. ``<ch>_t[S]`` [s]
for each channel ``<ch>``.

This module imports nothing but the standard library, so that the orchestrator can check
a third-party plant FMU against `plant_contract` without loading our models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: an FMU time parameter of 0.0 means "never" (models.faults.NEVER_S, an absent scenario key)
FMI_NEVER = 0.0


def fmi_time(t_s: float | None) -> float:
    """A model or scenario end time [s] as an FMU parameter: never (None, inf) -> 0.0."""
    return FMI_NEVER if t_s is None or math.isinf(t_s) else float(t_s)


def model_time(value_s: float) -> float:
    """An FMU end-time parameter [s] as a model time: 0.0 -> never (inf, models.faults.NEVER_S)."""
    return math.inf if value_s == FMI_NEVER else value_s


#: plant outputs that any engine maker's plant FMU offers (and the encoder reads), with units
ANGLE_SPEED_PORTS = (
    (
        "flywheel_angle",
        "rad",
        "absolute flywheel angle phi_f; 0 (mod 4 pi) = cylinder 1 firing TDC",
    ),
    ("flywheel_speed", "rad/s", "flywheel speed d(phi_f)/dt"),
    ("generator_angle", "rad", "absolute generator rotor angle phi_g (same zero as phi_f)"),
    ("generator_speed", "rad/s", "generator rotor speed d(phi_g)/dt"),
)

#: the time the four outputs above belong to [s]: optional for a plant, read by the
#: encoder as its sample time (docs/architecture.md, co-simulation contract)
SHAFT_TIME_PORT = (
    "shaft_time",
    "s",
    "time of the flywheel and generator angles and speeds (the plant's time after its step)",
)

#: encoder channel prefix -> (models.sensors.Events field, description)
CHANNELS = {
    "fw": ("flywheel_s", "flywheel timer ticks"),
    "gen": ("generator_s", "generator encoder pulses"),
    "cam": ("cam_s", "cam (cycle reference) events, half a tick before cylinder 1 TDC"),
    "idx": ("generator_index_s", "generator once-per-revolution index events"),
}

#: default number of event slots per channel and step
DEFAULT_SLOTS = 8

#: balancer `state` output: Integer code -> models.balancer state name
BALANCER_STATE_CODES = {0: "settling", 1: "measuring", 2: "updating", 3: "done"}


@dataclass(frozen=True)
class Port:
    """One FMI variable of a port contract: name, FMI type, causality and unit ("" = none)."""

    name: str
    type: str
    causality: str
    unit: str = ""


def indexed(prefix: str, n: int) -> list[str]:
    """Structured names ``prefix[1]`` .. ``prefix[n]``."""
    return [f"{prefix}[{i}]" for i in range(1, n + 1)]


def slot_count(channel: str) -> str:
    """Name of the event count port of an encoder channel."""
    return f"{channel}_n"


def slot_times(channel: str, slots: int) -> list[str]:
    """Names of the event time slots ``<channel>_t[1..slots]`` of an encoder channel."""
    return indexed(f"{channel}_t", slots)


def event_ports(slots: int, causality: str) -> list[Port]:
    """The encoder event slots as outputs (encoder) or inputs (balancer)."""
    ports = []
    for ch in CHANNELS:
        ports.append(Port(slot_count(ch), "Integer", causality))
        ports += [Port(name, "Real", causality, "s") for name in slot_times(ch, slots)]
    return ports


def plant_contract(n_cyl: int) -> list[Port]:
    """The ports a plant FMU must have to run in our system with ``n_cyl`` cylinders.

    Inputs ``u[1]..u[N]`` (injection duration [s]) and the four angle and speed outputs.
    ``shaft_time`` (SHAFT_TIME_PORT) is optional: without it the encoders take the shaft
    outputs as values at the start of their step. ``E_true[n]`` and ``mean_power`` are
    analysis outputs of our own plant, not required.
    """
    if not (isinstance(n_cyl, int) and n_cyl >= 1):
        raise ValueError(f"n_cyl: must be a positive integer, got {n_cyl!r}")
    ports = [Port(name, "Real", "input", "s") for name in indexed("u", n_cyl)]
    ports += [Port(name, "Real", "output", unit) for name, unit, _ in ANGLE_SPEED_PORTS]
    return ports


def check_ports(contract, variables, port_map=None) -> list[str]:
    """Problems of an FMU's variables against a contract (empty list: it fits).

    Parameters
    ----------
    contract : iterable of `Port`, e.g. ``plant_contract(7)``.
    variables : iterable of objects with ``name``, ``type``, ``causality`` and ``unit``
        attributes (``fmpy.read_model_description(path).modelVariables`` fits).
    port_map : optional mapping contract name -> the FMU's own name (renamed ports).
    """
    port_map = dict(port_map or {})
    by_name = {v.name: v for v in variables}
    unknown = sorted(set(port_map) - {p.name for p in contract})
    problems = [f"port_map: {k!r} is not a contract port" for k in unknown]
    for p in contract:
        name = port_map.get(p.name, p.name)
        v = by_name.get(name)
        label = p.name if name == p.name else f"{p.name} (mapped to {name})"
        if v is None:
            problems.append(f"{label}: missing; expected a {p.type} {p.causality} [{p.unit}]")
            continue
        if v.type != p.type or v.causality != p.causality:
            problems.append(
                f"{label}: is a {v.type} {v.causality}; expected a {p.type} {p.causality}"
            )
        unit = getattr(v, "unit", None) or ""
        if unit and p.unit and unit != p.unit:
            problems.append(f"{label}: unit {unit!r}; expected {p.unit!r}")
    return problems
