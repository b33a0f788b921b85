"""Port names of the three FMUs and the port contract a plant FMU must meet.

Names follow docs/architecture.md: per-cylinder ports are FMI structured names
``u[1]`` .. ``u[N]`` (index = cylinder number), encoder events travel in fixed-size slots
per communication step: a count ``<ch>_n`` and times ``<ch>_t[1]`` .. ``<ch>_t[S]`` [s]
for each channel ``<ch>``.

This module imports nothing but the standard library, so that the orchestrator can check
a third-party plant FMU against `plant_contract` without loading our models.

Start-up contract of a plant (what it outputs before its first step): after
fmi2ExitInitializationMode the four shaft outputs should already be the state at the start
time (angles absolute, speeds near nominal), as our plant does. A plant that reports zero
(or any other placeholder) until its first doStep is allowed: the encoders take no event
from a sample before the first stepped one (they start from the sample after the first
step), so what a plant outputs before its first step never reaches the balancer. From the
first step on, every output must be the plant's state at the end of that step.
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

#: per-cylinder command kinds a plant may take on its inputs ``u[1..N]``: kind -> (SI units
#: the balancer may work in, description). The balancer's ``u`` is in the SI unit of the
#: vendor variable's unit (a port map converts, e.g. ms -> s, % -> fraction, mm -> m).
COMMANDS = {
    "injection_duration": (("s",), "injection duration per cylinder [s]"),
    "fuel_index": (("1",), "fuel index per cylinder, a fraction of full-load fuel [-]"),
    "load_fraction": (("1",), "fuel as a fraction of full load per cylinder [-]"),
    "rack_position": (("m", "1"), "fuel rack position per cylinder [m] or fraction of travel"),
}

#: optional plant analysis outputs (our plant's; a vendor plant's through a port map)
ANALYSIS_PORTS = (
    ("E_true", "J", "true indicated work of cylinder n's latest completed cycle"),
    ("mean_power", "W", "grid power averaged over the latest cycle"),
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


def plant_contract(n_cyl: int, command_unit: str = "s") -> list[Port]:
    """The ports a plant FMU must have to run in our system with ``n_cyl`` cylinders.

    Inputs ``u[1]..u[N]`` (the per-cylinder command in SI, ``command_unit``: an injection
    duration [s] by default, see `COMMANDS`) and the four angle and speed outputs.
    ``shaft_time`` (SHAFT_TIME_PORT) is optional: without it the encoders take the shaft
    outputs as values at the start of their step. ``E_true[n]`` and ``mean_power``
    (`plant_analysis_contract`) are optional.
    """
    if not (isinstance(n_cyl, int) and n_cyl >= 1):
        raise ValueError(f"n_cyl: must be a positive integer, got {n_cyl!r}")
    ports = [Port(name, "Real", "input", command_unit) for name in indexed("u", n_cyl)]
    ports += [Port(name, "Real", "output", unit) for name, unit, _ in ANGLE_SPEED_PORTS]
    return ports


def plant_analysis_contract(n_cyl: int) -> list[Port]:
    """The optional analysis outputs: ``E_true[1..N]`` [J] and ``mean_power`` [W]."""
    (e_true, e_unit, _), (power, p_unit, _) = ANALYSIS_PORTS
    ports = [Port(name, "Real", "output", e_unit) for name in indexed(e_true, n_cyl)]
    return ports + [Port(power, "Real", "output", p_unit)]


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
