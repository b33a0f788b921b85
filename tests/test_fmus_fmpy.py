"""Each built FMU stepped alone in fmpy equals the models/ call bit for bit; FMU state;
bad parameters give an error status and a logged message, and the host lives on."""

import json
import zipfile

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fmus.ports import CHANNELS, slot_count, slot_times
from models.balancer import Balancer, BalancerConfig
from models.engine_data import load_engine
from models.estimator import EstimatorConfig
from models.plant import Plant
from models.sensors import Encoder, EncoderConfig, Events
from tests.fmu_helpers import Slave, names, shaft_trajectory

H = 0.002
SHAFT = ["flywheel_angle", "flywheel_speed", "generator_angle", "generator_speed"]


def build_config(path):
    with zipfile.ZipFile(path) as z:
        return json.loads(z.read("resources/powerbalance_build.json"))


@pytest.mark.slow
def test_plant_equals_plant_advance(built_fmus):
    gain = [1.0, 1.03, 1.0, 0.97, 1.0, 1.0, 1.02]
    s = Slave(built_fmus["PowerBalancePlant"], "plant")
    s.initialise(
        {"load": 0.5, **dict(zip(names("injector_gain", 7), gain)), "injector_offset[2]": 1e-6}
    )
    ref = Plant(
        load_engine("w7l32"), 0.5, injector_gain=gain, injector_offset_kg=[0, 1e-6, 0, 0, 0, 0, 0]
    )
    np.testing.assert_array_equal(s.real(names("u_nominal", 7)), ref.u_nominal_s)
    outputs = SHAFT + names("E_true", 7) + ["mean_power"]
    rng = np.random.default_rng(1)
    u = ref.u_nominal_s
    for k in range(120):
        u = ref.u_nominal_s * (1 + 0.02 * rng.standard_normal(7)) if k % 40 == 0 else u
        s.set_values(dict(zip(names("u", 7), u)))
        s.step(H)
        ref.advance(H, u)
        expected = [
            ref.flywheel_angle,
            ref.flywheel_speed,
            ref.generator_angle,
            ref.generator_speed,
            *ref.indicated_work_J,
            ref.mean_power_W,
        ]
        np.testing.assert_array_equal(s.real(outputs), expected)
    s.free()


def test_encoders_equal_encoder_update(built_fmus):
    s = Slave(built_fmus["PowerBalanceEncoders"], "enc")
    params = {"jitter": 1e-6, "seed": 7, "flywheel_mark_error_rms": 1e-3, "mark_seed": 3}
    s.initialise(params, dict(zip(SHAFT, shaft_trajectory(0.0))))
    from models.sensors import random_mark_errors

    cfg = EncoderConfig(
        jitter_s=1e-6, seed=7, flywheel_mark_error_rad=random_mark_errors(40, 1e-3, 3)
    )
    ref = Encoder(cfg, 0.0, *shaft_trajectory(0.0))
    count = 0
    for k in range(300):
        t = s.t
        s.set_values(dict(zip(SHAFT, shaft_trajectory(t))))
        s.step(H)
        if k == 0:
            continue
        events = ref.update(t, *shaft_trajectory(t))
        for ch, (field, _) in CHANNELS.items():
            n = s.integer([slot_count(ch)])[0]
            np.testing.assert_array_equal(s.real(slot_times(ch, 8))[:n], getattr(events, field))
            count += n
    assert count > 1000
    s.free()


def synthetic_events(n_steps):
    """Events of a smooth shaft motion, one Events per communication step (models encoder)."""
    enc = Encoder(EncoderConfig(), 0.0, *shaft_trajectory(0.0))
    return [enc.update(k * H, *shaft_trajectory(k * H)) for k in range(1, n_steps + 1)]


@pytest.mark.slow
def test_balancer_equals_balancer_update(built_fmus):
    path = built_fmus["PowerBalanceBalancer"]
    cfg = build_config(path)
    s = Slave(path, "bal")
    s.initialise({"settle_cycles": 0, "average_cycles": 1, "n_iterations": 2, "mu": 0.5})
    engine = load_engine("w7l32")
    ref = Balancer(
        engine,
        BalancerConfig(
            law="diagonal",
            mu=0.5,
            n_iterations=2,
            settle_cycles=0,
            average_cycles=1,
            a_J_per_s=cfg["a_J_per_s"],
            u_min_s=engine.u_min_s,
            u_max_s=engine.u_max_s,
            estimator=EstimatorConfig(encoder=EncoderConfig()),
        ),
        np.array(cfg["u_nominal_s"]),
    )
    states = []
    for events in synthetic_events(520):  # done after 1.0 s
        slots = {}
        for ch, (field, _) in CHANNELS.items():
            times = getattr(events, field)
            slots[slot_count(ch)] = times.size
            slots.update(zip(slot_times(ch, 8), times))
        s.set_values(slots)
        t = s.t
        s.step(H)
        u = ref.update(t, Events(*(getattr(events, f) for f, _ in CHANNELS.values())))
        np.testing.assert_array_equal(s.real(names("u", 7)), u)
        np.testing.assert_array_equal(s.real(names("E", 7)), np.nan_to_num(ref.E_J, nan=0.0))
        it, state = s.integer(["iteration", "state"])
        assert (it, state) == (
            ref.iteration,
            ("settling", "measuring", "updating", "done").index(ref.state),
        )
        states.append(state)
    assert states[-1] == 3 and set(states) == {0, 1, 2, 3}  # through every state to done
    assert not np.array_equal(s.real(names("u", 7)), cfg["u_nominal_s"])
    s.free()


@pytest.mark.parametrize("name", ["PowerBalancePlant", "PowerBalanceEncoders"])
def test_get_set_fmu_state_repeats_the_steps_exactly(built_fmus, name):
    s = Slave(built_fmus[name], "state")
    s.initialise({"jitter": 1e-6} if name == "PowerBalanceEncoders" else {})
    ins = [v.name for v in s.md.modelVariables if v.causality == "input"]
    outs = [v.name for v in s.md.modelVariables if v.causality == "output" and v.type == "Real"]
    u = s.real(ins)

    def run(n):
        rows = []
        for _ in range(n):
            s.set_values(
                dict(zip(ins, shaft_trajectory(s.t) if name == "PowerBalanceEncoders" else u))
            )
            s.step(H)
            rows.append(s.real(outs))
        return np.array(rows)

    run(30)
    state, t = s.fmu.getFMUstate(), s.t
    first = run(25)
    for _ in range(2):
        s.fmu.setFMUstate(state)
        s.t = t
        np.testing.assert_array_equal(run(25), first)
    s.fmu.freeFMUstate(state)
    s.free()


@pytest.mark.parametrize(
    "fmu, params, message",
    [
        (
            "PowerBalancePlant",
            {"engine": "w6l32"},
            "engine: 'w6l32' has 6 cylinders but this FMU was built with 7",
        ),
        (
            "PowerBalancePlant",
            {"injector_gain[4]": -1.0},
            r"injector_gain\[4\] = .*-1.0.*; expected a positive",
        ),
        ("PowerBalanceBalancer", {"method": "newton"}, "method: must be one of"),
        ("PowerBalanceEncoders", {"holes": 0}, "holes: must be an integer >= 1"),
    ],
)
def test_bad_parameter_gives_error_status_and_a_message_naming_it(built_fmus, fmu, params, message):
    import re

    s = Slave(built_fmus[fmu], "bad")
    with pytest.raises(FMICallException) as err:
        s.initialise(params)
    assert "fmi2ExitInitializationMode" in str(err.value) and err.value.status >= 3
    assert any(status >= 3 and re.search(message, text) for status, text in s.messages), s.messages
    s.fmu.freeInstance()
    ok = Slave(built_fmus[fmu], "after")  # the host process and the FMU live on
    ok.initialise(
        inputs=dict(zip(SHAFT, shaft_trajectory(0.0))) if fmu == "PowerBalanceEncoders" else {}
    )
    ok.step(H)
    ok.free()


def test_too_many_events_in_a_step_names_the_channel(built_fmus):
    s = Slave(built_fmus["PowerBalanceEncoders"], "overflow")
    s.initialise()
    s.set_values(dict(zip(SHAFT, shaft_trajectory(0.0))))
    s.step(0.02)
    s.set_values(dict(zip(SHAFT, shaft_trajectory(0.02))))
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        s.step(0.02)
    assert any(
        "fw_n/fw_t (flywheel_s): 10 events" in text and "only 8 slots" in text
        for _, text in s.messages
    ), s.messages
    s.fmu.freeInstance()


def _assert_host_survives(script: str) -> None:
    """Run `script` in a fresh process, then import more and collect garbage (a corrupted
    interpreter fails there); the process must exit cleanly."""
    import subprocess
    import sys

    from fmus.build import FMUS_DIR

    script += (
        "import hypothesis, scipy.optimize, email.mime.text  # imports after the failures\n"
        "gc.collect()\nprint('survived')\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=FMUS_DIR.parent,
        timeout=120,
    )
    assert run.returncode == 0 and run.stdout.strip().endswith("survived"), run.stderr[-2000:]


@pytest.mark.slow
def test_host_process_survives_failed_instances_and_frees_them(built_fmus):
    """pythonfmu releases the instance twice after an exception (see fmus.adapter.fmi_entry);
    a process that frees several failed instances and goes on must exit cleanly."""
    import textwrap

    script = textwrap.dedent(f"""
        import gc
        from fmpy.fmi1 import FMICallException
        from tests.fmu_helpers import Slave, shaft_trajectory
        for k in range(3):
            for name, params in (("PowerBalanceBalancer", {{"method": "x"}}),
                                 ("PowerBalancePlant", {{"engine": "w6l32"}})):
                s = Slave({str(built_fmus["PowerBalanceBalancer"].parent)!r} + f"/{{name}}.fmu", f"bad{{k}}")
                try:
                    s.initialise(params)
                except FMICallException:
                    s.fmu.freeInstance()
                gc.collect()
            s = Slave({str(built_fmus["PowerBalanceEncoders"])!r}, f"overflow{{k}}")   # fails in doStep
            s.initialise()
            for t in (0.0, 0.02):
                s.set_values(dict(zip({SHAFT!r}, shaft_trajectory(t))))
                try:
                    s.step(0.02)
                except FMICallException:
                    s.fmu.freeInstance()
            gc.collect()
        ok = Slave({str(built_fmus["PowerBalancePlant"])!r}, "ok")
        ok.initialise()
        ok.step(0.002)
        ok.free()
    """)
    _assert_host_survives(script)


@pytest.mark.slow
def test_host_survives_a_keyboard_interrupt_inside_an_fmu(built_fmus):
    """A second SIGINT/SIGTERM raises KeyboardInterrupt wherever Python runs, also inside a
    Python FMU's doStep or its getReal fast path (orchestrator.cosim.signals): pythonfmu turns it
    into fmi2Fatal and releases the instance twice, as after any exception; the guard must
    take its extra references for it too, or the host dies later."""
    import textwrap

    script = textwrap.dedent(f"""
        import gc
        from fmpy.fmi1 import FMICallException
        from tests.fmu_helpers import Slave

        class Interrupting:
            def __getitem__(self, index):
                raise KeyboardInterrupt("second signal")

        def interrupted(self, h, u):
            raise KeyboardInterrupt("second signal")

        for k in range(3):
            s = Slave({str(built_fmus["PowerBalancePlant"])!r}, f"get{{k}}")
            s.initialise()
            s.step(0.004)
            instance = next(o for o in gc.get_objects()
                            if type(o).__name__ == "PowerBalancePlant" and o.instance_name == f"get{{k}}")
            instance._reals = Interrupting()          # the getReal fast path raises (fault injection)
            try:
                s.real(["flywheel_angle"])
                raise SystemExit("getReal did not fail")
            except FMICallException:
                s.fmu.freeInstance()
            del instance
            gc.collect()
            s = Slave({str(built_fmus["PowerBalancePlant"])!r}, f"step{{k}}")
            s.initialise()
            instance = next(o for o in gc.get_objects()
                            if type(o).__name__ == "PowerBalancePlant" and o.instance_name == f"step{{k}}")
            plant = type(instance.core)  # the FMU's own (bundled) models.plant.Plant
            advance, plant.advance = plant.advance, interrupted
            try:
                s.step(0.004)
                raise SystemExit("doStep did not fail")
            except FMICallException:
                s.fmu.freeInstance()
            plant.advance = advance
            del instance
            gc.collect()
    """)
    _assert_host_survives(script)


@pytest.mark.slow
def test_gauss_seidel_reproduces_the_monolithic_loop(built_fmus):
    """Plant, then encoders, then balancer, each fed its predecessor's outputs at t + h
    (the encoders also the plant's shaft_time = t + h), every FMU with its FMI 2.0 timing:
    the same per-step calls as models.closed_loop.run_closed_loop, so the same result to
    the last bit. The step is a binary fraction so that this loop's sum t + h equals the
    plant's time in integer nanoseconds exactly."""
    from models.closed_loop import injector_errors, run_closed_loop

    h = 2.0**-9  # 1.953125 ms
    gain = injector_errors(7, seed=3, gain_std=0.05)
    cfg = build_config(built_fmus["PowerBalanceBalancer"])
    engine = load_engine("w7l32")
    result = run_closed_loop(
        Plant(engine, 0.5, injector_gain=gain),
        EncoderConfig(),
        BalancerConfig(
            mu=0.5,
            n_iterations=1,
            settle_cycles=0,
            average_cycles=1,
            a_J_per_s=cfg["a_J_per_s"],
            u_min_s=engine.u_min_s,
            u_max_s=engine.u_max_s,
        ),
        h_s=h,
        reference=False,
    )

    plant = Slave(built_fmus["PowerBalancePlant"], "plant")
    enc = Slave(built_fmus["PowerBalanceEncoders"], "enc")
    bal = Slave(built_fmus["PowerBalanceBalancer"], "bal")
    plant.initialise(dict(zip(names("injector_gain", 7), gain)))
    enc.initialise()
    bal.initialise(
        {
            "settle_cycles": 0,
            "average_cycles": 1,
            "n_iterations": 1,
            "mu": 0.5,
        }
    )
    slots = [slot_count(ch) for ch in CHANNELS], [t for ch in CHANNELS for t in slot_times(ch, 8)]
    E_rows, u_rows, steps = [], [bal.real(names("u", 7))], 0
    while bal.integer(["state"])[0] != 3:
        plant.set_values(dict(zip(names("u", 7), bal.real(names("u", 7)))))
        plant.step(h)
        enc.set_values(dict(zip(SHAFT + ["shaft_time"], plant.real(SHAFT + ["shaft_time"]))))
        enc.step(h)
        bal.set_values(
            {
                **dict(zip(slots[0], enc.integer(slots[0]))),
                **dict(zip(slots[1], enc.real(slots[1]))),
            }
        )
        bal.step(h)
        steps += 1
        if bal.integer(["state"])[0] in (2, 3):  # a window closed in this step
            E_rows.append(bal.real(names("E", 7)))
            u_rows.append(bal.real(names("u", 7)))
    np.testing.assert_array_equal(np.array(E_rows), result.E_J)
    np.testing.assert_array_equal(np.array(u_rows[:-1]), result.u_s)
    assert steps * h == result.sim_time_s
    assert not np.array_equal(result.u_s[0], result.u_s[1])
    for s in (plant, enc, bal):
        s.free()
