"""FMU adapter of the measurement chain (models.sensors.Encoder): shaft angles in, events out.

Inputs: the plant's ``flywheel_angle``, ``flywheel_speed``, ``generator_angle``,
``generator_speed`` and ``shaft_time`` [s], the time those four belong to (the plant's
output of that name; 0 where no plant drives it). Outputs per channel ``fw`` (flywheel ticks), ``gen`` (generator
pulses), ``cam`` (cycle reference) and ``idx`` (generator index): the count ``<ch>_n`` of
events found in the step and their times ``<ch>_t[1..S]`` [s] (unused slots 0). More
events than S slots in one step is an error naming the channel.

Timing (FMI 2.0: inputs set before doStep(t, h) are values at t): each doStep takes the
four shaft inputs as one sample of the shaft at the time ``shaft_time`` says, or at t
where ``shaft_time`` is below t (no plant publishes it); a ``shaft_time`` past t + h is an
error. Every master then gives the encoder true sample times: a Jacobi master (libcosim)
hands it the plant's outputs at t with shaft_time = t, a Gauss-Seidel one that steps the
plant first those at t + h with shaft_time = t + h. The encoder starts from the sample of
its first doStep, which reports no events; every later doStep reports the events crossed
between the previous sample and this one (`models.sensors.Encoder.update`). A sample at
zero or negative speed gives no events (a plant that reports zero until its first step).

Flywheel sensor faults (models.faults `FaultyEncoder`): ``sensor_fault`` ("none",
"missing_ticks", "stuck_timer", "noise") between ``sensor_fault_start`` and
``sensor_fault_end`` [s] (0: never), every ``sensor_fault_every``-th tick lost, noise of
``sensor_fault_noise`` [s] RMS drawn with ``sensor_fault_seed``.
"""

import numpy as np

from fmus.adapter import Adapter, with_parameter_names
from fmus.ports import (
    ANGLE_SPEED_PORTS,
    CHANNELS,
    DEFAULT_SLOTS,
    SHAFT_TIME_PORT,
    model_time,
    slot_count,
    slot_times,
)
from models.errors import ModelError, SimulationError
from models.faults import SENSOR_FAULTS, FaultyEncoder, SensorFault
from models.sensors import Encoder, EncoderConfig, random_mark_errors

#: models.faults.SensorFault field -> encoder FMU parameter
_FAULT_PARAMETERS = {
    "kind": "sensor_fault",
    "start_s": "sensor_fault_start",
    "end_s": "sensor_fault_end",
    "every": "sensor_fault_every",
    "amount": "sensor_fault_noise",
}


class PowerBalanceEncoders(Adapter):
    description = (
        "Flywheel timer ticks, generator pulses, cam and generator index events from "
        "continuous shaft angles and speeds (powerbalance models.sensors)"
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.slots = int(self.build_config.get("slots", DEFAULT_SLOTS))
        d = EncoderConfig()
        p = self.port
        p(
            "holes",
            "Integer",
            "parameter",
            start=d.holes,
            description="flywheel holes per revolution",
        )
        p(
            "every",
            "Integer",
            "parameter",
            start=d.every,
            description="a timer tick every `every`-th hole",
        )
        p(
            "timer_hz",
            "Real",
            "parameter",
            start=d.timer_hz,
            unit="Hz",
            description="nominal capture timer frequency that quantises the event times",
        )
        p(
            "timer_error_ppm",
            "Real",
            "parameter",
            start=d.timer_error_ppm,
            description="actual frequency error of the timer [ppm]",
        )
        p(
            "generator_pulses",
            "Integer",
            "parameter",
            start=d.generator_pulses,
            description="generator encoder pulses per revolution",
        )
        p(
            "downsample",
            "Integer",
            "parameter",
            start=d.downsample,
            description="generator pulses are down-sampled by this factor",
        )
        p(
            "jitter",
            "Real",
            "parameter",
            start=d.jitter_s,
            unit="s",
            description="RMS timing jitter",
        )
        p(
            "ideal",
            "Boolean",
            "parameter",
            start=d.ideal,
            description="exact event times: no quantisation, no jitter",
        )
        p("seed", "Integer", "parameter", start=d.seed, description="seed of the jitter noise")
        p(
            "flywheel_mark_error_rms",
            "Real",
            "parameter",
            start=0.0,
            unit="rad",
            description="RMS of random flywheel tick mark errors (repeat every revolution)",
        )
        p(
            "generator_mark_error_rms",
            "Real",
            "parameter",
            start=0.0,
            unit="rad",
            description="RMS of random generator mark errors (repeat every revolution)",
        )
        p("mark_seed", "Integer", "parameter", start=0, description="seed of the mark errors")
        f = SensorFault("noise", amount=1.0)
        p(
            "sensor_fault",
            "String",
            "parameter",
            start="none",
            description="flywheel sensor fault: none, " + ", ".join(SENSOR_FAULTS),
        )
        p(
            "sensor_fault_start",
            "Real",
            "parameter",
            start=f.start_s,
            unit="s",
            description="sensor fault from",
        )
        p(
            "sensor_fault_end",
            "Real",
            "parameter",
            start=0.0,
            unit="s",
            description="sensor fault until (0: never)",
        )
        p(
            "sensor_fault_every",
            "Integer",
            "parameter",
            start=f.every,
            description="missing_ticks: every so many-th flywheel tick is lost",
        )
        p(
            "sensor_fault_noise",
            "Real",
            "parameter",
            start=0.0,
            unit="s",
            description="noise: RMS timing noise on the flywheel ticks",
        )
        p(
            "sensor_fault_seed",
            "Integer",
            "parameter",
            start=f.seed,
            description="seed of that noise",
        )
        self._vr_in = np.array(
            [
                p(name, "Real", "input", unit=unit, description=desc)
                for name, unit, desc in (*ANGLE_SPEED_PORTS, SHAFT_TIME_PORT)
            ]
        )
        self._vr_n, self._vr_t = {}, {}
        for ch, (_, what) in CHANNELS.items():
            self._vr_n[ch] = p(
                slot_count(ch),
                "Integer",
                "output",
                description=f"number of {what} in the last step",
            )
            self._vr_t[ch] = self.ports(
                slot_times(ch, self.slots),
                "Real",
                "output",
                variability="discrete",
                unit="s",
                description=f"times of the {what} in the last step",
            )
        self.finish_ports()
        self._in = self.span(self._vr_in)
        # <ch>_n, <ch>_t[1..S] channel after channel: one block of value references
        self._block = self.span([vr for ch in CHANNELS for vr in (self._vr_n[ch], *self._vr_t[ch])])
        self._counts = slice(self._block.start, self._block.stop, self.slots + 1)
        self._starts = [
            1 + k * (self.slots + 1) for k in range(len(CHANNELS))
        ]  # first time in the block
        self._empty_block = [0.0] * (self._block.stop - self._block.start)
        self.encoder = None

    def _build(self):
        v = self.value
        cfg = dict(
            holes=v("holes"),
            every=v("every"),
            generator_pulses=v("generator_pulses"),
            downsample=v("downsample"),
        )
        marks = {}
        for shaft, per_rev in (
            ("flywheel", cfg["holes"] // max(cfg["every"], 1)),
            ("generator", cfg["generator_pulses"] // max(cfg["downsample"], 1)),
        ):
            rms = v(f"{shaft}_mark_error_rms")
            if rms != 0.0:
                marks[f"{shaft}_mark_error_rad"] = random_mark_errors(per_rev, rms, v("mark_seed"))
        self.config = EncoderConfig(
            **cfg,
            **marks,
            timer_hz=v("timer_hz"),
            timer_error_ppm=v("timer_error_ppm"),
            jitter_s=v("jitter"),
            ideal=v("ideal"),
            seed=v("seed"),
            slots=self.slots,
        )
        self.faults = self._faults()
        self.encoder = None
        self._publish(None)

    def _faults(self) -> tuple:
        """The models.faults SensorFault the sensor_fault parameters describe."""
        v = self.value
        if v("sensor_fault") == "none":
            return ()
        return (
            with_parameter_names(
                SensorFault,
                _FAULT_PARAMETERS,
                v("sensor_fault"),
                v("sensor_fault_start"),
                model_time(v("sensor_fault_end")),
                v("sensor_fault_every"),
                v("sensor_fault_noise"),
                v("sensor_fault_seed"),
                unknown="sensor_fault",
            ),
        )

    def _new_encoder(self, t, x):
        encoder = Encoder(self.config, t, *x)
        return FaultyEncoder(encoder, self.faults) if self.faults else encoder

    def _step(self, t, h):
        *x, ts = self._reals[self._in].tolist()
        if ts < t:
            ts = t  # no shaft_time: the inputs are values at t
        elif ts > t + h * (1.0 + 1e-9):
            raise ModelError(
                f"{type(self).__name__} '{self.instance_name}': shaft_time: "
                f"{ts!r} s lies past the end of the step ({t!r}, {t + h!r}] s; it must be "
                "the time [s] of the shaft inputs (the plant's shaft_time output)"
            )
        if self.encoder is None:
            self.encoder = self._new_encoder(ts, x)
            self._publish(None)
            return
        try:
            if self.faults:
                events = self.encoder.update(ts, *x)
                times = [getattr(events, field) for field, _ in CHANNELS.values()]
            else:
                times = self.encoder.update_times(ts, *x)
        except SimulationError as exc:
            raise SimulationError(
                f"{type(self).__name__} '{self.instance_name}': {_fmu_channel_names(str(exc))}"
            ) from None
        self._publish(times)

    def _publish(self, times):
        """Counts and slot times of the step (``times``: per channel, CHANNELS order;
        None: no events); unused slots 0. The ports of all channels are one block of value
        references, count first, so the block is written at once."""
        row = self._empty_block.copy()
        if times is not None:
            for start, x in zip(self._starts, times):
                if len(x):
                    row[start : start + len(x)] = x
        self._reals[self._block] = row
        self._ints[self._counts] = [0] * len(CHANNELS) if times is None else [len(x) for x in times]

    def _save_model(self):
        return None if self.encoder is None else self.encoder.get_state()

    def _restore_model(self, state):
        if state is None:
            self.encoder = None
            return
        if self.encoder is None:
            last = (state["encoder"] if self.faults else state)["last"]
            self.encoder = self._new_encoder(last[0], last[1:])
        self.encoder.set_state(state)


def _fmu_channel_names(message: str) -> str:
    """Prefix a models.sensors message about a channel with the FMU's port names."""
    for ch, (field, _) in CHANNELS.items():
        if message.startswith(f"{field}:"):
            return f"{slot_count(ch)}/{ch}_t ({field}){message[len(field) :]}"
    return message
