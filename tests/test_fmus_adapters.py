"""The FMU adapters constructed directly (no build): ports, glue, errors, state, XML."""

import numpy as np
import pytest

from fmus.ports import CHANNELS, check_ports, event_ports, plant_contract, slot_times
from fmus.PowerBalanceBalancer import PowerBalanceBalancer
from fmus.PowerBalanceEncoders import PowerBalanceEncoders
from fmus.PowerBalancePlant import PowerBalancePlant
from models.errors import ModelError, SimulationError
from models.plant import Plant
from models.sensors import Encoder, EncoderConfig
from tests.fmu_helpers import shaft_trajectory

SHAFT = ["flywheel_angle", "flywheel_speed", "generator_angle", "generator_speed"]


def vrs(adapter, names):
    """Value references of `names`, from pythonfmu's public variable table."""
    by_name = {v.name: vr for vr, v in adapter.vars.items()}
    return [by_name[n] for n in names]


def initialised(adapter, reals=None, ints=None, strings=None):
    adapter.setup_experiment(0.0)
    for name, v in (reals or {}).items():
        adapter.set_real(vrs(adapter, [name]), [v])
    for name, v in (ints or {}).items():
        adapter.set_integer(vrs(adapter, [name]), [v])
    for name, v in (strings or {}).items():
        adapter.vars[vrs(adapter, [name])[0]].setter(v)
    adapter.enter_initialization_mode()
    adapter.exit_initialization_mode()
    return adapter


def test_ports_follow_the_contract_and_the_engine():
    plant = PowerBalancePlant(instance_name="p")
    assert check_ports(plant_contract(7), plant.specs) == []
    names = [s.name for s in plant.specs]
    assert [n for n in names if n.startswith("u[")] == [f"u[{i}]" for i in range(1, 8)]
    assert {"E_true[7]", "mean_power", "u_nominal[7]", "injector_gain[7]"} <= set(names)
    enc, bal = PowerBalanceEncoders(instance_name="e"), PowerBalanceBalancer(instance_name="b")
    outs = [(s.name, s.type) for s in enc.specs if s.causality == "output"]
    ins = [(s.name, s.type) for s in bal.specs if s.causality == "input"]
    assert outs == ins == [(p.name, p.type) for p in event_ports(8, "input")]
    assert [s.name for s in enc.specs if s.causality == "input"] == SHAFT + ["shaft_time"]
    plant_outputs = [s.name for s in plant.specs if s.causality == "output"]
    assert plant_outputs[:5] == SHAFT + ["shaft_time"]
    assert [s.name for s in bal.specs if s.causality == "output"][-2:] == ["iteration", "state"]


def test_adapter_construction_is_cheap_and_builds_no_model():
    import time

    t0 = time.perf_counter()
    adapters = [
        cls(instance_name="dummyInstance")
        for cls in (PowerBalancePlant, PowerBalanceEncoders, PowerBalanceBalancer)
    ]
    assert time.perf_counter() - t0 < 0.5
    assert [a.plant if hasattr(a, "plant") else None for a in adapters[:1]] == [None]


@pytest.mark.slow
def test_plant_step_is_plant_advance():
    plant = initialised(
        PowerBalancePlant(instance_name="p"), {"load": 0.5, "injector_gain[3]": 1.05}
    )
    ref = Plant("w7l32", 0.5, injector_gain=[1, 1, 1.05, 1, 1, 1, 1])
    u = ref.u_nominal_s * np.linspace(0.98, 1.02, 7)
    t = 0.0
    for _ in range(5):
        plant.set_real(vrs(plant, [f"u[{i}]" for i in range(1, 8)]), u)
        plant.do_step(t, 0.002)
        ref.advance(0.002, u)
        t += 0.002
    got = plant.get_real(vrs(plant, SHAFT + ["shaft_time", "mean_power"]))
    assert got == [
        ref.flywheel_angle,
        ref.flywheel_speed,
        ref.generator_angle,
        ref.generator_speed,
        ref.t,
        ref.mean_power_W,
    ]
    assert ref.t == 5 * 0.002
    assert plant.get_real(vrs(plant, ["u_nominal[1]"])) == [ref.u_nominal_s[0]]


def test_encoder_reports_the_events_of_the_previous_sample_interval():
    enc = initialised(PowerBalanceEncoders(instance_name="e"), {"jitter": 2e-6})
    ref = Encoder(EncoderConfig(jitter_s=2e-6), 0.0, *shaft_trajectory(0.0))
    h, t, total = 0.002, 0.0, 0
    for k in range(200):
        enc.set_real(vrs(enc, SHAFT), shaft_trajectory(t))
        enc.do_step(t, h)
        if k:
            ev = ref.update(t, *shaft_trajectory(t))
            for ch, (field, _) in CHANNELS.items():
                n = enc.get_integer(vrs(enc, [f"{ch}_n"]))[0]
                times = enc.get_real(vrs(enc, slot_times(ch, 8)))
                assert times[:n] == getattr(ev, field).tolist()
                assert times[n:] == [0.0] * (8 - n)
                total += n
        t += h
    assert 780 < total < 830  # 5 revolutions: 200 ticks, 600 pulses, 2-3 cam, 5 index events


def test_encoder_takes_the_plants_shaft_time_as_the_sample_time():
    """What a Gauss-Seidel master that steps the plant first sets before doStep(t, h): the
    plant's outputs at t + h with shaft_time = t + h. The encoder starts from that first
    sample and then reports the events of (t, t + h] in the step itself."""
    enc = initialised(PowerBalanceEncoders(instance_name="e"))
    h = 0.002
    ref = Encoder(EncoderConfig(), h, *shaft_trajectory(h))
    for k, t in enumerate(np.arange(50) * h):
        enc.set_real(vrs(enc, SHAFT + ["shaft_time"]), [*shaft_trajectory(t + h), t + h])
        enc.do_step(t, h)
        n = enc.get_integer(vrs(enc, ["gen_n"]))[0]
        if k:
            ev = ref.update(t + h, *shaft_trajectory(t + h))
            assert n > 0
            assert enc.get_real(vrs(enc, slot_times("gen", 8)))[:n] == ev.generator_s.tolist()
        else:
            assert n == 0


def test_encoder_shaft_time_past_the_step_end_is_an_error():
    enc = initialised(PowerBalanceEncoders(instance_name="e"))
    enc.set_real(vrs(enc, SHAFT + ["shaft_time"]), [*shaft_trajectory(0.0), 4.0])  # ms, not s
    with pytest.raises(ModelError, match=r"shaft_time: 4.0 s lies past the end of the step"):
        enc.do_step(0.0, 0.004)


def test_encoder_slot_overflow_names_the_channel():
    enc = initialised(PowerBalanceEncoders(instance_name="e"))
    enc.set_real(vrs(enc, SHAFT), shaft_trajectory(0.0))
    enc.do_step(0.0, 0.02)
    enc.set_real(vrs(enc, SHAFT), shaft_trajectory(0.02))
    with pytest.raises(
        SimulationError, match=r"fw_n/fw_t \(flywheel_s\): 10 events .* only 8 slots"
    ):
        enc.do_step(0.02, 0.02)


def test_balancer_event_count_beyond_the_slots_names_the_port():
    bal = initialised(
        PowerBalanceBalancer(instance_name="b"), {"a": 1e7}, strings={"estimate": "flywheel"}
    )
    bal.set_integer(vrs(bal, ["gen_n"]), [9])
    with pytest.raises(ModelError, match=r"gen_n: 9 events but 8 slots gen_t\[1..8\]"):
        bal.do_step(0.0, 0.002)


@pytest.mark.parametrize(
    "params, message",
    [
        (
            {"strings": {"method": "newton"}},
            r"method: must be one of \('diagonal', 'full', 'orders'\)",
        ),
        (
            {"strings": {"engine": "w6l32"}},
            r"engine: 'w6l32' has 6 cylinders but this FMU was built with 7",
        ),
        (
            {"reals": {"a": 0.0}, "strings": {"estimate": "flywheel"}},
            r"a: the diagonal sensitivity must be > 0",
        ),
        ({"strings": {"estimate": "raw"}}, r"estimate: must be one of \('corrected', 'flywheel'\)"),
        ({"reals": {"a": 1e7}}, r"u0: mean injection 0 ms lies outside what loads"),
        ({"reals": {"a": 1e7, "mu": 2.5}}, r"mu: .*2.5"),
        (
            {"reals": {"a": 1e7}, "ints": {"average_cycles": 0}},
            r"average_cycles: must be an integer >= 1",
        ),
    ],
)
@pytest.mark.slow
def test_bad_balancer_parameters_name_the_variable(params, message):
    with pytest.raises(ModelError, match=message):
        initialised(PowerBalanceBalancer(instance_name="b"), **params)


def test_bad_engine_file_names_the_parameter_and_the_field(tmp_path):
    from models.engine_data import ENGINE_DIR

    text = (ENGINE_DIR / "w7l32.toml").read_text()
    bad = tmp_path / "bad.toml"
    start = text.index("inertia_kg_m2")
    bad.write_text(text[:start] + text[start:].replace("[", "[-", 1))
    with pytest.raises(ModelError, match=r"engine: '.*bad.toml': .*inertia_kg_m2"):
        initialised(PowerBalancePlant(instance_name="p"), strings={"engine": str(bad)})


def test_fixed_parameters_are_refused_after_initialisation_and_outputs_always():
    enc = initialised(PowerBalanceEncoders(instance_name="e"))
    with pytest.raises(ModelError, match="holes: is a fixed parameter"):
        enc.set_integer(vrs(enc, ["holes"]), [60])
    with pytest.raises(ModelError, match=r"fw_t\[1\]: is not an input or parameter"):
        enc.set_real(vrs(enc, ["fw_t[1]"]), [1.0])
    with pytest.raises(TypeError, match="not Real"):
        enc.get_real(vrs(enc, ["fw_n"]))


def test_fast_path_keeps_every_check_and_the_values():
    """A value-reference list cached by the fast get/set path gives the same values as
    the checked path, and a list that is not cached is still checked."""
    enc = initialised(PowerBalanceEncoders(instance_name="e"))
    shaft, slots = vrs(enc, SHAFT), vrs(enc, slot_times("gen", 8)) + vrs(enc, ["fw_t[3]"])
    for k in range(3):  # the first call checks, later ones are cached
        x = [float(v) for v in shaft_trajectory(0.002 * (k + 1))]
        enc.set_real(shaft, x)
        assert enc.get_real(shaft) == x
        enc.do_step(0.002 * k, 0.002)
        # against pythonfmu's own per-variable getters (the path the fast one replaces)
        assert enc.get_real(slots) == [enc.vars[vr].getter() for vr in slots]
        counts = vrs(enc, ["gen_n", "fw_n"])
        assert enc.get_integer(counts) == [enc.vars[vr].getter() for vr in counts]
    # private on purpose: that a list is cached is a speed property, invisible in the values
    assert tuple(shaft) in enc._set_index["Real"] and tuple(slots) in enc._get_index["Real"]
    with pytest.raises(TypeError, match="not Real"):
        enc.get_real(shaft + vrs(enc, ["fw_n"]))
    with pytest.raises(TypeError, match="not Integer"):
        enc.set_integer(shaft, [1, 2, 3, 4])
    with pytest.raises(ModelError, match=r"gen_t\[1\]: is not an input or parameter"):
        enc.set_real(slots, [0.0] * len(slots))
    with pytest.raises(ValueError, match="outside"):
        enc.get_real([len(enc.specs)])


@pytest.mark.slow
def test_parameters_set_in_initialisation_mode_reach_the_initial_outputs():
    plant = PowerBalancePlant(instance_name="p")
    plant.setup_experiment(0.0)
    plant.enter_initialization_mode()
    plant.set_real(vrs(plant, ["load"]), [0.8])
    u08 = plant.get_real(vrs(plant, ["u_nominal[1]"]))[0]
    plant.set_real(vrs(plant, ["load"]), [0.5])
    plant.exit_initialization_mode()
    u05 = plant.get_real(vrs(plant, ["u_nominal[1]"]))[0]
    assert u08 > u05 and u05 == Plant("w7l32", 0.5).u_nominal_s[0]


@pytest.mark.parametrize("cls", [PowerBalancePlant, PowerBalanceEncoders])
def test_fmu_state_restores_exactly_any_number_of_times(cls):
    a = initialised(cls(instance_name="s"), {"jitter": 1e-6} if cls is PowerBalanceEncoders else {})
    ins = vrs(a, [s.name for s in a.specs if s.causality == "input"])
    outs = vrs(a, [s.name for s in a.specs if s.causality == "output" and s.type == "Real"])
    u = np.asarray(a.get_real(ins))
    t = 0.0

    def step():
        nonlocal t
        if cls is PowerBalanceEncoders:
            a.set_real(ins, [*shaft_trajectory(t), t])  # the shaft and its time
        else:
            a.set_real(ins, u)
        a.do_step(t, 0.002)
        t += 0.002
        return a.get_real(outs)

    for _ in range(20):
        step()
    saved, t_saved = a._get_fmu_state(), t
    first = [step() for _ in range(10)]
    for _ in range(2):
        a._set_fmu_state(saved)
        t = t_saved
        assert [step() for _ in range(10)] == first


def test_model_description_has_units_and_no_direct_feedthrough():
    xml = PowerBalancePlant(instance_name="p").to_xml()
    units = {u.get("name") for u in xml.find("UnitDefinitions")}
    assert units == {"rad", "rad/s", "s", "J", "W", "kg"}
    by_index = {i + 1: sv for i, sv in enumerate(xml.find("ModelVariables"))}
    outputs = xml.find("ModelStructure/Outputs")
    assert {by_index[int(u.get("index"))].get("name") for u in outputs} >= set(SHAFT)
    assert all(u.get("dependencies") == "" for u in outputs)
    speed = next(sv for sv in xml.find("ModelVariables") if sv.get("name") == "flywheel_speed")
    assert speed.find("Real").get("unit") == "rad/s" and speed.get("description")
    assert "generationDateAndTime" not in xml.attrib


def test_balancer_reads_the_full_sensitivity_from_a_file(tmp_path):
    A = 5e6 * np.eye(7) + 4e5
    good, bad = tmp_path / "A.npz", tmp_path / "bad.npz"
    np.savez(good, A_J_per_s=A)
    np.savez(bad, A_J_per_s=A[:6, :6])
    b = initialised(
        PowerBalanceBalancer(instance_name="b"),
        strings={"method": "full", "estimate": "flywheel", "sensitivity_file": str(good)},
    )
    assert b.balancer.config.law == "full"
    np.testing.assert_array_equal(b.balancer.config.A, A)
    with pytest.raises(
        ModelError, match=r"sensitivity_file: .*needs A_J_per_s of shape \(7, 7\), got \(6, 6\)"
    ):
        initialised(
            PowerBalanceBalancer(instance_name="b"),
            strings={"method": "full", "estimate": "flywheel", "sensitivity_file": str(bad)},
        )
    with pytest.raises(ModelError, match="sensitivity_file: cannot read"):
        initialised(
            PowerBalanceBalancer(instance_name="b"),
            strings={
                "method": "full",
                "estimate": "flywheel",
                "sensitivity_file": str(tmp_path / "missing.npz"),
            },
        )
