"""Fault scenarios in the co-simulation masters: the FMUs apply models.faults (plant:
injector fault, load step; encoders: sensor faults) and the balancer's window checks
(``quality``), and the results, summary.json's ``faults`` entry included, are those of the
monolithic master (fmpy Gauss-Seidel: bit for bit)."""

import json
import re

import numpy as np
import pytest

from fmus.PowerBalanceBalancer import PowerBalanceBalancer
from fmus.PowerBalanceEncoders import PowerBalanceEncoders
from fmus.PowerBalancePlant import PowerBalancePlant
from models.errors import ModelError
from models.faults import FaultyEncoder, FaultyPlant, InjectorFault, LoadStep, SensorFault
from models.plant import Plant
from models.sensors import Encoder, EncoderConfig
from orchestrator.cli import main
from tests.test_fmus_adapters import initialised, vrs

SHAFT = ["flywheel_angle", "flywheel_speed", "generator_angle", "generator_speed"]
CONTROLLER = "[controller]\niterations = {}\nsettle_cycles = 5\naverage_cycles = 10\nmu = 0.8\n"
SCENARIOS = {
    "misfire": CONTROLLER.format(3) + "[faults]\ncylinder = 4\nfactor = 0.0\n",
    "load-step": CONTROLLER.format(2) + "[faults]\nload_step_s = 2.0\nload_step = 0.1\n",
    "sensor": (
        # the paper's estimate: on the corrected one (the default) the window after the
        # update is also discarded as not steady (3 settle cycles), in every master alike
        "[controller]\niterations = 1\nsettle_cycles = 3\naverage_cycles = 8\n"
        'estimate = "flywheel"\n[faults]\n'
        'sensor = "missing_ticks"\nsensor_every = 50\nsensor_start_s = 0.5\n'
        "sensor_end_s = 1.2\n"
    ),
}


def summary(tmp_path, name, master, algorithm=None):
    path = tmp_path / f"{name}.toml"
    path.write_text(
        SCENARIOS[name] + (f'[cosim]\nalgorithm = "{algorithm}"\n' if algorithm else "")
    )
    out = tmp_path / f"{name}-{master}{'-' + algorithm if algorithm else ''}"
    assert (
        main(["run", str(path), "--master", master, "--out", str(out), "--quiet", "--no-figures"])
        == 0
    )
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("name", ["misfire", "load-step"])
@pytest.mark.slow
def test_fault_scenarios_in_fmpy_give_the_monolithic_numbers(tmp_path, name):
    fmpy, mono = summary(tmp_path, name, "fmpy"), summary(tmp_path, name, "monolithic")
    assert fmpy["master"] == "fmpy" and fmpy["faults"] == mono["faults"]
    for a, b in zip(fmpy["iterations"], mono["iterations"], strict=True):
        for key in ("E_J", "E_true_J", "u"):
            np.testing.assert_array_equal(a[key], b[key])
    assert fmpy["std_reduction"] == mono["std_reduction"]
    faults = fmpy["faults"]
    if name == "misfire":  # cylinder 4 found saturated, the others balanced
        assert faults["saturated_cylinders"] == [4]
        std = faults["std_unbalance_unsaturated_J"]
        assert std[-1] < 0.3 * std[0]
    else:  # the window holding the step at 2 s discarded, then repeated
        assert faults["saturated_cylinders"] == []
        assert any(
            d["start_s"] < 2.0 < d["end_s"] and d["reason"].startswith("not steady")
            for d in faults["discarded"]
        )
        assert fmpy["std_reduction"] > 0.6


@pytest.mark.slow
def test_a_sensor_fault_scenario_runs_in_libcosim(tmp_path):
    """libcosim (Jacobi, encoders one step late) completes the scenario with missing ticks
    and reports the discarded window as the monolithic master does."""
    cosim, mono = summary(tmp_path, "sensor", "libcosim"), summary(tmp_path, "sensor", "monolithic")
    assert cosim["master"] == "libcosim"
    # k = 0 holds the missing ticks; with the shaft-corrected estimate (the default since
    # issue 13) the first update is larger and this short window (8 cycles, settle 3) after
    # it is also discarded as not steady, in both masters alike
    assert [d["k"] for d in cosim["faults"]["discarded"]][0] == 0
    assert [d["k"] for d in cosim["faults"]["discarded"]] == [
        d["k"] for d in mono["faults"]["discarded"]
    ]
    assert cosim["faults"]["discarded"][0]["reason"].startswith("missing ticks")
    assert [d["reason"] for d in cosim["faults"]["discarded"]] == [
        d["reason"] for d in mono["faults"]["discarded"]
    ]
    for a, b in zip(cosim["iterations"], mono["iterations"], strict=True):
        np.testing.assert_allclose(a["E_J"], b["E_J"], rtol=1e-9)


@pytest.mark.parametrize("name", ["misfire", "load-step"])
@pytest.mark.slow
def test_fault_scenarios_in_libcosim_give_the_fmpy_jacobi_numbers(tmp_path, name):
    """Both masters step the same SSP in Jacobi: bit for bit the same per iteration,
    although libcosim runs to the stop time (twice the expected length with faults) and
    reads discarded_windows from a last-value observer there, fmpy stops when done."""
    ours, theirs = summary(tmp_path, name, "fmpy", "jacobi"), summary(tmp_path, name, "libcosim")
    assert ours["faults"] == theirs["faults"] and len(ours["iterations"]) > 2
    for a, b in zip(ours["iterations"], theirs["iterations"], strict=True):
        for key in ("E_J", "E_true_J", "u"):
            np.testing.assert_array_equal(a[key], b[key])
    assert ours["simulated_time_s"] == theirs["simulated_time_s"]
    assert ours["faults"]["discarded" if name == "load-step" else "saturated_cylinders"]


@pytest.mark.slow
def test_plant_fmu_applies_the_fault_schedule_of_models_faults():
    plant = initialised(
        PowerBalancePlant(instance_name="p"),
        {"fault_factor": 0.0, "fault_start": 0.01, "load_step_time": 0.02, "load_step": 0.1},
        {"fault_cylinder": 4},
    )
    ref = FaultyPlant(Plant("w7l32", 0.5), (InjectorFault(4, 0.01, 0.0), LoadStep(0.02, 0.1)))
    u = ref.u_nominal_s
    for i in range(20):
        plant.set_real(vrs(plant, [f"u[{j}]" for j in range(1, 8)]), list(u))
        plant.do_step(i * 0.002, 0.002)
        ref.advance(0.002, u)
    assert plant.get_real(vrs(plant, SHAFT)) == [
        ref.flywheel_angle,
        ref.flywheel_speed,
        ref.generator_angle,
        ref.generator_speed,
    ]


@pytest.mark.parametrize(
    "reals, ints, message",
    [
        ({}, {"fault_cylinder": 9}, "fault_cylinder: must be 0 (none) or a cylinder 1..7, got 9"),
        ({"fault_factor": -1.0}, {"fault_cylinder": 2}, "fault_factor: must be finite and >= 0"),
        ({"fault_start": 2.0, "fault_end": 1.0}, {"fault_cylinder": 2}, "fault_end: must be after"),
        ({"load_step": -1.5}, {}, "load_step: must be finite and > -1"),
    ],
)
def test_bad_fault_parameters_name_the_plant_variable(reals, ints, message):
    with pytest.raises(ModelError, match=re.escape(message)):
        initialised(PowerBalancePlant(instance_name="p"), reals, ints)


def test_bad_sensor_fault_parameters_name_the_encoder_variable():
    with pytest.raises(ModelError, match="sensor_fault_noise: noise needs an RMS > 0 s"):
        initialised(PowerBalanceEncoders(instance_name="e"), strings={"sensor_fault": "noise"})
    with pytest.raises(ModelError, match="sensor_fault: must be one of"):
        initialised(PowerBalanceEncoders(instance_name="e"), strings={"sensor_fault": "gremlins"})


def test_encoder_fmu_with_a_sensor_fault_is_the_faulty_encoder_and_restores_its_state():
    """Noise on the ticks (random numbers: the generator's state is part of the FMU state)."""
    enc = initialised(
        PowerBalanceEncoders(instance_name="e"),
        {"sensor_fault_noise": 1e-5},
        strings={"sensor_fault": "noise"},
    )
    plant = Plant("w7l32", 0.5)
    start = (
        plant.t,
        plant.flywheel_angle,
        plant.flywheel_speed,
        plant.generator_angle,
        plant.generator_speed,
    )
    ref = FaultyEncoder(Encoder(EncoderConfig(), *start), (SensorFault("noise", amount=1e-5),))
    fw = [f"fw_t[{i}]" for i in range(1, 9)]
    shaft, got, want = [], [], []
    for i in range(30):
        x = [
            plant.flywheel_angle,
            plant.flywheel_speed,
            plant.generator_angle,
            plant.generator_speed,
        ]
        shaft.append(x)
        enc.set_real(vrs(enc, SHAFT), x)
        enc.do_step(i * 0.002, 0.002)
        got.append(enc.get_real(vrs(enc, fw))[: enc.get_integer(vrs(enc, ["fw_n"]))[0]])
        if i:  # the FMU reports a step late (Jacobi inputs)
            want.append(list(ref.update(plant.t, *x).flywheel_s))
        plant.advance(0.002, plant.u_nominal_s)
        if i == 14:
            state = enc._get_fmu_state()
    assert got[0] == [] and got[1:] == want and sum(map(len, got)) > 20
    enc._set_fmu_state(state)
    again = []
    for i in range(15, 30):
        enc.set_real(vrs(enc, SHAFT), shaft[i])
        enc.do_step(i * 0.002, 0.002)
        again.append(enc.get_real(vrs(enc, fw))[: enc.get_integer(vrs(enc, ["fw_n"]))[0]])
    assert again == got[15:]


def test_balancer_fmu_quality_outputs():
    bal = initialised(
        PowerBalanceBalancer(instance_name="b"), {"a": 1.0e6}, strings={"estimate": "flywheel"}
    )
    assert bal.balancer.quality is None
    names = [s.name for s in bal.specs if s.causality == "output"]
    assert {"discarded", "saturated[7]", "discarded_windows"} <= set(names)
    bal = PowerBalanceBalancer(instance_name="b")
    bal.set_boolean(vrs(bal, ["quality"]), [True])
    bal = initialised(bal, {"a": 1.0e6}, strings={"estimate": "flywheel"})
    assert bal.balancer.quality is not None
    assert bal.get_integer(vrs(bal, ["discarded"])) == [0]
    assert bal.value("discarded_windows") == "[]"
