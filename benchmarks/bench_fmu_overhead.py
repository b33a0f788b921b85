"""Benchmark: per-step cost of each FMU through FMI against the same models called directly.

For the plant, the encoders and the balancer (default engine and step) it prints, side
by side in one run, the cost of one communication step

- direct: the models/ call alone (Plant.advance, Encoder.update, Balancer.update),
- FMI raw: set inputs, doStep, get outputs with the bare ctypes fmi2SetReal/fmi2DoStep/
  fmi2GetReal on pre-built ctypes arrays (what orchestrator.cosim.algorithm does),
- FMI fmpy: the same through fmpy's FMU2Slave wrappers (ctypes arrays built per call),

and, inside the adapter, pythonfmu's per-variable get_real/set_real against the
adapters' array fast path for the same value references.

    python benchmarks/bench_fmu_overhead.py [--steps N] [--step H]
"""

from __future__ import annotations

import argparse
import time
from ctypes import c_double, c_int, c_uint

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from pythonfmu import Fmi2Slave

from fmus.build import build_fmus
from fmus.ports import ANGLE_SPEED_PORTS, CHANNELS
from fmus.PowerBalanceEncoders import PowerBalanceEncoders
from models.balancer import Balancer, BalancerConfig
from models.closed_loop import DEFAULT_STEP_S
from models.engine_data import load_engine
from models.estimator import EstimatorConfig
from models.plant import Plant
from models.sensors import Encoder, EncoderConfig, Events

H = DEFAULT_STEP_S  # communication step [s]; --step sets it
SHAFT = [n for n, _, _ in ANGLE_SPEED_PORTS]


def shaft(t, w=78.54):
    a = 0.5 * w
    return (
        w * t + 2e-3 * np.sin(a * t),
        w + 2e-3 * a * np.cos(a * t),
        w * t - 0.01 + 1e-3 * np.sin(a * t - 0.3),
        w + 1e-3 * a * np.cos(a * t - 0.3),
    )


class Raw:
    """An initialised FMU with pre-built ctypes buffers for one set of ports."""

    def __init__(self, path, parameters=None, instance_name="bench"):
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=extract(str(path)),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        for name, v in (parameters or {}).items():
            (self.fmu.setReal if isinstance(v, float) else self.fmu.setInteger)(
                [self.vr[name]], [v]
            )
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def ports(self, names):
        reals = [n for n in names if self.types[n] == "Real"]
        ints = [n for n in names if self.types[n] == "Integer"]
        return (
            (c_uint * len(reals))(*[self.vr[n] for n in reals]),
            (c_double * len(reals))(),
            (c_uint * len(ints))(*[self.vr[n] for n in ints]),
            (c_int * len(ints))(),
        )

    def step_raw(self, ins, in_values, outs):
        f, c = (
            self.fmu.dll,
            self.fmu.component,
        )  # the bare ctypes functions, as the master calls them
        vr_r, buf_r, vr_i, buf_i = ins
        buf_r[:] = in_values[: len(buf_r)]
        f.fmi2SetReal(c, vr_r, len(vr_r), buf_r)
        if len(vr_i):
            buf_i[:] = in_values[len(buf_r) :]
            f.fmi2SetInteger(c, vr_i, len(vr_i), buf_i)
        f.fmi2DoStep(c, self.t, H, 1)
        self.t += H
        vr_r, buf_r, vr_i, buf_i = outs
        f.fmi2GetReal(c, vr_r, len(vr_r), buf_r)
        if len(vr_i):
            f.fmi2GetInteger(c, vr_i, len(vr_i), buf_i)

    def step_fmpy(self, in_real, values_real, in_int, values_int, out_real, out_int):
        f = self.fmu
        f.setReal(in_real, values_real)
        if in_int:
            f.setInteger(in_int, values_int)
        f.doStep(self.t, H)
        self.t += H
        f.getReal(out_real)
        if out_int:
            f.getInteger(out_int)


WARM = 50


def per_step(fn, n):
    """Mean time of fn(k) for k = WARM .. WARM + n - 1, after WARM untimed calls."""
    return interleaved([fn], n)[0]


def interleaved(fns, n):
    """Mean time of each fn(k), the functions called in turn at every k (so that a change
    of machine load hits all alike), after WARM untimed rounds."""
    total = [0.0] * len(fns)
    for k in range(WARM + n):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn(k)
            if k >= WARM:
                total[i] += time.perf_counter() - t0
    return [x / n for x in total]


def slot_names(prefix_type):
    return [f"{ch}_{prefix_type}" for ch in CHANNELS]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="communication steps per case")
    parser.add_argument("--step", type=float, default=DEFAULT_STEP_S, help="communication step [s]")
    args = parser.parse_args(argv)
    global H
    n, H = args.steps, args.step
    paths = build_fmus()
    engine = load_engine("w7l32")
    rows = []

    # ---- plant
    plant_ref = Plant(engine, 0.5)
    u = plant_ref.u_nominal_s.copy()
    u_names = [f"u[{i}]" for i in range(1, 8)]
    outs = SHAFT + [f"E_true[{i}]" for i in range(1, 8)] + ["mean_power"]
    raw, wrapped = Raw(paths["PowerBalancePlant"]), Raw(paths["PowerBalancePlant"])
    ins_p, outs_p = raw.ports(u_names), raw.ports(outs)
    vr_u, vr_o = [raw.vr[x] for x in u_names], [raw.vr[x] for x in outs]
    direct, fmi_raw, fmi_fmpy = interleaved(
        [
            lambda k: (
                plant_ref.advance(H, u),
                plant_ref.flywheel_angle,
                plant_ref.flywheel_speed,
                plant_ref.generator_angle,
                plant_ref.generator_speed,
                plant_ref.indicated_work_J,
                plant_ref.mean_power_W,
            ),
            lambda k: raw.step_raw(ins_p, list(u), outs_p),
            lambda k: wrapped.step_fmpy(vr_u, list(u), [], [], vr_o, []),
        ],
        n,
    )
    rows.append(("plant", direct, fmi_raw, fmi_fmpy, len(u_names), len(outs)))

    # ---- encoders: samples of a smooth shaft motion
    samples = [shaft(k * H) for k in range(n + WARM + 1)]
    enc_ref = Encoder(EncoderConfig(), 0.0, *samples[0])
    slot_outs = [f"{ch}_n" for ch in CHANNELS] + [
        f"{ch}_t[{i}]" for ch in CHANNELS for i in range(1, 9)
    ]
    raw, wrapped = Raw(paths["PowerBalanceEncoders"]), Raw(paths["PowerBalanceEncoders"])
    ins_e, outs_e = raw.ports(SHAFT), raw.ports(slot_outs)
    vr_s = [raw.vr[x] for x in SHAFT]
    vr_r = [raw.vr[x] for x in slot_outs if raw.types[x] == "Real"]
    vr_i = [raw.vr[x] for x in slot_outs if raw.types[x] == "Integer"]
    direct, fmi_raw, fmi_fmpy = interleaved(
        [
            lambda k: enc_ref.update((k + 1) * H, *samples[k + 1]),
            lambda k: raw.step_raw(ins_e, list(samples[k]), outs_e),
            lambda k: wrapped.step_fmpy(vr_s, list(samples[k]), [], [], vr_r, vr_i),
        ],
        n,
    )
    rows.append(("encoders", direct, fmi_raw, fmi_fmpy, len(SHAFT), len(slot_outs)))

    # ---- balancer: the encoder's events of the same motion (defaults: 3 + 120 cycles per iteration)
    events = [Encoder(EncoderConfig(), 0.0, *samples[0])]
    events = [events[0].update((k + 1) * H, *samples[k + 1]) for k in range(n + WARM)]
    fields = [f for f, _ in CHANNELS.values()]
    a = 1.0e7
    bal_ref = Balancer(
        engine,
        BalancerConfig(
            a_J_per_s=a,
            u_min_s=engine.u_min_s,
            u_max_s=engine.u_max_s,
            estimator=EstimatorConfig(encoder=EncoderConfig()),
        ),
        u,
    )

    def slot_values(ev):
        times = [np.resize(np.append(getattr(ev, f), np.zeros(8)), 8) for f in fields]
        return list(np.concatenate(times)) + [getattr(ev, f).size for f in fields]

    slot_ins = [f"{ch}_t[{i}]" for ch in CHANNELS for i in range(1, 9)] + [
        f"{ch}_n" for ch in CHANNELS
    ]
    bal_outs = u_names + [f"E[{i}]" for i in range(1, 8)] + ["iteration", "state"]
    values = [slot_values(ev) for ev in events]
    raw, wrapped = (
        Raw(paths["PowerBalanceBalancer"], {"a": a}),
        Raw(paths["PowerBalanceBalancer"], {"a": a}),
    )
    ins_b, outs_b = raw.ports(slot_ins), raw.ports(bal_outs)
    vin_r, vin_i = [raw.vr[x] for x in slot_ins[:32]], [raw.vr[x] for x in slot_ins[32:]]
    vout_r, vout_i = [raw.vr[x] for x in bal_outs[:14]], [raw.vr[x] for x in bal_outs[14:]]
    direct, fmi_raw, fmi_fmpy = interleaved(
        [
            lambda k: bal_ref.update(k * H, Events(*(getattr(events[k], f) for f in fields))),
            lambda k: raw.step_raw(ins_b, values[k], outs_b),
            lambda k: wrapped.step_fmpy(
                vin_r, values[k][:32], vin_i, values[k][32:], vout_r, vout_i
            ),
        ],
        n,
    )
    rows.append(("balancer", direct, fmi_raw, fmi_fmpy, len(slot_ins), len(bal_outs)))

    print(f"per communication step of {H * 1e3:g} ms, {n} steps each (us)")
    print(
        f"{'FMU':<10} {'ins':>4} {'outs':>4} {'direct':>9} {'FMI raw':>9} {'FMI fmpy':>9} "
        f"{'raw - direct':>12} {'fmpy - direct':>13}"
    )
    for name, d, r, f, ni, no in rows:
        print(
            f"{name:<10} {ni:>4} {no:>4} {d * 1e6:>9.1f} {r * 1e6:>9.1f} {f * 1e6:>9.1f} "
            f"{(r - d) * 1e6:>12.1f} {(f - d) * 1e6:>13.1f}"
        )

    # ---- pythonfmu's per-variable get_real/set_real against the fast path (in-process)
    enc = PowerBalanceEncoders(instance_name="bench")
    enc.setup_experiment(0.0)
    enc.enter_initialization_mode()
    enc.exit_initialization_mode()  # the fast path serves initialised FMUs
    vrs = [enc._by_name[x] for x in slot_outs if x.endswith("]")]
    vin = [enc._by_name[x] for x in SHAFT]
    reps = 20000
    fast = per_step(lambda k: (enc.get_real(vrs), enc.set_real(vin, [1.0, 2.0, 3.0, 4.0])), reps)
    slow = per_step(
        lambda k: (
            Fmi2Slave.get_real(enc, vrs),
            Fmi2Slave.set_real(enc, vin, [1.0, 2.0, 3.0, 4.0]),
        ),
        reps,
    )
    print(
        f"\nadapter get_real(32) + set_real(4): fast path {fast * 1e6:.1f} us, "
        f"pythonfmu per-variable {slow * 1e6:.1f} us ({slow / fast:.1f} x)"
    )
    c_layer_floor(paths["PowerBalanceEncoders"], reps)


def best(fn, reps, rounds=10):
    """Least mean time of fn(k) over ``rounds`` blocks of reps / rounds calls, each block
    timed as a whole (a shared machine's load only adds time)."""
    m, times = max(1, reps // rounds), []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for k in range(m):
            fn(k)
        times.append((time.perf_counter() - t0) / m)
    return min(times)


def c_layer_floor(path, reps):
    """Cost of one FMI call through ctypes and pythonfmu's C layer alone: the same raw calls
    on an encoder FMU instance whose Python get_real/set_real/do_step do nothing (the part
    of a call that no adapter code can remove), beside the real adapter methods."""
    import gc

    raw = Raw(path, instance_name="floor")
    vr32 = [raw.vr[f"{ch}_t[{i}]"] for ch in CHANNELS for i in range(1, 9)]
    vr4 = [raw.vr[x] for x in SHAFT]
    f, c = raw.fmu.dll, raw.fmu.component
    b4 = (c_double * 4)(*shaft(0.0))
    vr1_c, b1 = (c_uint * 1)(vr32[0]), (c_double * 1)()
    calls = {
        "fmi2GetReal(1)": lambda k: f.fmi2GetReal(c, vr1_c, 1, b1),
        "fmi2GetReal(32)": lambda k: f.fmi2GetReal(c, vr32_c, 32, b32),
        "fmi2SetReal(4)": lambda k: f.fmi2SetReal(c, vr4_c, 4, b4),
        "fmi2SetReal(32)": lambda k: f.fmi2SetReal(c, vr32_c, 32, b32),
        "fmi2DoStep": lambda k: f.fmi2DoStep(c, 0.0, H, 1),
    }
    vr32_c, vr4_c, b32 = (c_uint * 32)(*vr32), (c_uint * 4)(*vr4), (c_double * 32)()
    with_adapter = {
        name: best(fn, reps)
        for name, fn in calls.items()
        if name not in ("fmi2DoStep", "fmi2SetReal(32)")
    }  # outputs cannot be set
    instance = next(
        o
        for o in gc.get_objects()  # its class comes from the FMU's resources/
        if type(o).__name__ == "PowerBalanceEncoders" and o.instance_name == "floor"
    )
    zeros = [0.0] * 32
    instance.get_real = lambda vrs: zeros
    instance.set_real = lambda vrs, values: None
    instance.do_step = lambda t, h: True
    floor = {name: best(fn, reps) for name, fn in calls.items()}
    print(
        "FMI call cost [us]: ctypes + pythonfmu C layer alone (Python methods no-ops), "
        "then with the adapter's methods"
    )
    for name in calls:
        adapter = with_adapter.get(name)
        print(
            f"  {name:<16} {floor[name] * 1e6:6.2f}"
            + ("" if adapter is None else f"   {adapter * 1e6:6.2f}")
        )


if __name__ == "__main__":
    main()
