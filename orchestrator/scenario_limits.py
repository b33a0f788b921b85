"""Scenario limits derived from what the models accept, checked before anything runs, so
that a scenario the loader lets through runs (or fails for a reason of the simulation, not
of its keys); each problem names its keys.

- the plant (models.plant.Plant) solves blocks of `block_s` = 0.04 s, at least one step and
  at most a quarter cycle: cosim.step_s <= block_s, engine.speed_rpm <= 30 / block_s;
- the encoder FMU reports at most `slots` events per channel and step (fmus.ports
  DEFAULT_SLOTS): the events of a step at 10 % above the set speed must fit;
- jitter (and the noise sensor fault) must leave the event times in order: its RMS at most
  a tenth of the shortest event spacing (a reversal then needs a 7-sigma draw);
- the nominal injection at the set load and speed must lie within the engine's injector
  limits [u_min_s, u_max_s];
- a run has at most :data:`MAX_STEPS_PER_RUN` communication steps (time and memory: the
  master keeps every step's row).
"""

from __future__ import annotations

import inspect
import math

#: Most communication steps of one run (the fmpy master records each step: ~35 values, so
#: ~280 MB for a seven-cylinder engine at the limit; about 1 to 2 minutes of wall time).
MAX_STEPS_PER_RUN = 1_000_000
#: The highest speed the event slots and the jitter are sized for, x the set speed [-].
SPEED_MARGIN = 1.1
#: Jitter RMS at most this fraction of the shortest event spacing [-].
JITTER_FRACTION = 0.1


def plant_block_s() -> float:
    """The plant's block length [s] (its default, which the plant FMU uses)."""
    from models.plant import Plant

    return float(inspect.signature(Plant.__init__).parameters["block_s"].default)


def check_limits(sections: dict, engine, encoder, stop_s: float, problems: list[str]) -> None:
    """Append the problems of the limits above (`engine` with speed and stiffness applied,
    `encoder` the scenario's models.sensors.EncoderConfig or None, `stop_s` the run's
    stop time)."""
    from fmus.ports import DEFAULT_SLOTS

    eng, sensors, cosim, faults = (sections[k] for k in ("engine", "sensors", "cosim", "faults"))
    h, block = cosim.step_s, plant_block_s()
    speed_key = "engine.speed_rpm" if eng.speed_rpm is not None else "engine.data"
    if h > block:
        problems.append(f"cosim.step_s: must be <= the plant's block of {block:g} s, got {h:g}")
    if engine.speed_rpm > 30.0 / block + 1e-9:
        problems.append(
            f"{speed_key}: must be <= {30.0 / block:g} rpm (the plant solves blocks of "
            f"{block:g} s, at most a quarter cycle), got {engine.speed_rpm:g}"
        )
    steps = stop_s / h
    if steps > MAX_STEPS_PER_RUN:
        problems.append(
            f"cosim.step_s: the run would take {steps:.3g} steps of {h:g} s ({stop_s:.4g} s "
            f"simulated, from controller.iterations, settle_cycles, average_cycles"
            f"{', engine.speed_rpm' if eng.speed_rpm is not None else ''}); at most "
            f"{MAX_STEPS_PER_RUN} (step_s >= {stop_s / MAX_STEPS_PER_RUN:.3g} s)"
        )
    if encoder is None:
        return
    omega = SPEED_MARGIN * engine.omega_rad_s
    for channel, dphi, keys in (
        ("flywheel", encoder.dphi_f, "sensors.holes, sensors.every"),
        ("generator", encoder.dphi_g, "sensors.generator_pulses, sensors.downsample"),
    ):
        events = math.floor(h * omega / dphi) + 1
        if events > DEFAULT_SLOTS:
            h_max = (DEFAULT_SLOTS - 1) * dphi / omega
            problems.append(
                f"cosim.step_s, {keys}: up to {events} {channel} events in a step of {h:g} s "
                f"at {SPEED_MARGIN:g} x {engine.speed_rpm:g} rpm; the FMUs have "
                f"{DEFAULT_SLOTS} event slots (step_s <= {h_max:.3g} s, or fewer events)"
            )
    spacing = min(encoder.dphi_f, encoder.dphi_g) / omega
    limit = JITTER_FRACTION * spacing
    noise = [("faults.sensor_noise_s", faults.sensor_noise_s)] if faults.sensor == "noise" else []
    for key, value in [("sensors.jitter_s", sensors.jitter_s)] + noise:
        if value > limit:
            problems.append(
                f"{key}: must be <= {limit:.3g} s ({JITTER_FRACTION:g} x the shortest event "
                f"spacing, {spacing:.3g} s, so that event times stay in order), got {value:g}"
            )


def check_injection(sections: dict, engine, problems: list[str]) -> None:
    """The nominal injection at the set load and speed within the injector limits (for
    another speed or an engine file of the user's: at their own speed the shipped engines
    take every load up to 1.1, 0.0093 s of 0.012 s)."""
    from models.engine_data import list_engines

    eng = sections["engine"]
    if eng.speed_rpm is None and eng.data in list_engines():
        return
    from models.cylinder import cylinder_tables  # ~0.5 s: only for another speed
    from models.plant import nominal_injection_and_gain

    u0, _ = nominal_injection_and_gain(engine, cylinder_tables(engine, eng.load))
    u = float(u0[0])
    if not engine.u_min_s <= u <= engine.u_max_s:
        problems.append(
            f"engine.speed_rpm, engine.load: {eng.load:g} of rated power at "
            f"{engine.speed_rpm:g} rpm needs injections of {u:.4g} s, outside the injector "
            f"limits [{engine.u_min_s:g}, {engine.u_max_s:g}] s of {engine.name}"
        )
