"""A vendor-style plant in C (its own names and units) drops into the default system
through a port map, and the balancing converges on it."""

import math
import zipfile

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from models.cylinder import cylinder_tables, injection_for_fuel_s
from models.engine_data import load_engine
from orchestrator.cosim.execution import simulate
from orchestrator.cosim.system import Component, Connection, SystemError, build_system
from orchestrator.default_system import PortMap, default_system
from tests.c_build import compiler
from tests.vendor_plant.build import build_vendor_plant, plant_data, port_map

pytestmark = pytest.mark.skipif(compiler() is None, reason="no system C compiler (cc/gcc)")

GAINS = np.array([1.04, 0.97, 1.02, 0.98, 1.0, 1.03, 0.96])  # unequal cylinders
LOAD = 0.5


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from fmus.build import build_fmus

    tmp = tmp_path_factory.mktemp("vendor")
    engine = load_engine("w7l32")
    tables = cylinder_tables(engine, LOAD)
    u0_ms = 1e3 * float(injection_for_fuel_s(tables.fuel_ref_kg, engine))
    vendor = build_vendor_plant(tmp, plant_data(engine, LOAD, GAINS, u0_ms), engine.n_cyl, u0_ms)
    ours = build_fmus(tmp / "ours")
    fmus = {
        "plant": vendor,
        "encoders": ours["PowerBalanceEncoders"],
        "balancer": ours["PowerBalanceBalancer"],
    }
    return engine, tables, u0_ms, fmus


def test_vendor_fmu_is_valid_fmi2_cs_and_not_pythonfmu(setup):
    fmus = setup[3]
    assert validate_fmu(str(fmus["plant"])) == []
    with zipfile.ZipFile(fmus["plant"]) as zf:
        names = zf.namelist()
    assert "binaries/linux64/VendorPlant.so" in names and "resources/plant_data.txt" in names
    assert not any("pythonfmu" in n for n in names)


def test_alone_it_holds_synchronous_speed_and_reports_table_work(setup):
    engine, tables, u0_ms, fmus = setup
    system = build_system(
        "alone",
        [Component("plant", fmus["plant"], {"Substeps": 20})],
        [],
        0.002,
        16 * engine.cycle_s,
    )
    res = simulate(
        system,
        record=[
            ("plant", "FW_Angle"),
            ("plant", "FW_Speed"),
            ("plant", "GEN_Speed"),
            ("plant", "Cyl2_Wi"),
        ],
    )
    cycles = (res["plant.FW_Angle"][-1] - res["plant.FW_Angle"][0]) / 720.0
    assert cycles == pytest.approx(16.0, rel=1e-4)  # 750 rpm on the grid
    assert np.mean(res["plant.GEN_Speed"]) == pytest.approx(engine.speed_rpm, rel=1e-4)
    fuel = GAINS[1] * engine.injector_rate_kg_s * (u0_ms * 1e-3 - engine.injector_dead_time_s)
    expected_kJ = (tables.work_motored_J + fuel * tables.work_comb_J_per_kg) / 1e3
    assert res["plant.Cyl2_Wi"][-1] == pytest.approx(expected_kJ, rel=1e-12)


def test_port_map_converts_units_on_the_connections(setup):
    fmus = setup[3]
    system = default_system(fmus, 1.0, port_map=port_map(7))
    factors = {(c.start[1], c.end[1]): c.factor for c in system.connections}
    assert factors[("FW_Angle", "flywheel_angle")] == pytest.approx(math.pi / 180, rel=1e-15)
    assert factors[("GEN_Speed", "generator_speed")] == pytest.approx(math.pi / 30, rel=1e-15)
    assert factors[("u[3]", "Cyl3_InjDur")] == pytest.approx(1000.0, rel=1e-15)


def test_without_port_map_the_plant_is_refused_naming_each_port(setup):
    fmus = setup[3]
    with pytest.raises(SystemError) as info:
        default_system(fmus, 1.0)
    text = str(info.value)
    for port in ("flywheel_angle", "flywheel_speed", "generator_angle", "generator_speed"):
        assert f"plant has no output {port!r}" in text
    assert "plant input 'Cyl1_InjDur' is not driven" in text
    with pytest.raises(SystemError, match="'speed' is not a contract port"):
        default_system(fmus, 1.0, port_map=PortMap({**port_map(7), "speed": "FW_Speed"}))


def test_connecting_rpm_to_rad_per_s_without_conversion_is_refused(setup):
    fmus = setup[3]
    with pytest.raises(SystemError, match=r"unit mismatch, 'rpm' -> 'rad/s'"):
        build_system(
            "raw",
            [Component("plant", fmus["plant"]), Component("encoders", fmus["encoders"])],
            [Connection(("plant", "FW_Speed"), ("encoders", "flywheel_speed"))],
            0.002,
            1.0,
        )


def test_balancing_converges_on_the_vendor_plant(setup):
    engine, tables, u0_ms, fmus = setup
    a = engine.injector_rate_kg_s * tables.work_comb_J_per_kg  # dE_n/du_n [J/s]
    params = {
        "balancer": {
            "settle_cycles": 2,
            "average_cycles": 6,
            "n_iterations": 4,
            "a": a,
            # this vendor plant lumps the cranks into one group (a rigid crankshaft): the
            # balancer's w7l32 shaft model, which the corrected default removes, is not its
            # shaft (corrected: true spread 2.77 % -> 2.42 %), the paper's estimate fits it
            "estimate": "flywheel",
            **{f"u0[{n}]": u0_ms * 1e-3 for n in range(1, 8)},
        }
    }
    system = default_system(fmus, 8.0, params, port_map=port_map(7))  # Gauss-Seidel
    # the vendor plant publishes no shaft_time: the encoders take its outputs as values at t
    assert ("encoders", "shaft_time") not in [c.end for c in system.connections]
    work = [("plant", f"Cyl{n}_Wi") for n in range(1, 8)]
    res = simulate(system, record=work + [("balancer", "state")], record_interval=0.02)
    W = np.column_stack([res[f"plant.Cyl{n}_Wi"] for n in range(1, 8)])
    spread = np.std(W, axis=1) / np.mean(W, axis=1)
    assert spread[0] == pytest.approx(
        np.std(GAINS)
        / np.mean(
            GAINS + (tables.work_motored_J / (tables.fuel_ref_kg * tables.work_comb_J_per_kg))
        ),
        rel=0.05,
    )
    assert res["balancer.state"][-1] == 3  # done: four updates applied
    assert spread[-1] < 0.35 * spread[0]  # true work spread down > 65 %


def test_an_fmu_error_names_fmu_call_time_and_the_fmu_log(setup):
    from orchestrator.cosim.execution import FMUCallError

    fmus = setup[3]
    system = build_system(
        "bad", [Component("plant", fmus["plant"], {"Substeps": 0})], [], 0.002, 1.0
    )
    with pytest.raises(FMUCallError) as info:
        simulate(system)
    text = str(info.value)
    assert info.value.status == "Error" and "plant: fmi2SetInteger('Substeps')" in text
    assert "t = 0 s" in text and "Substeps must be >= 1" in text


def test_python_fmus_are_called_holding_the_gil_and_c_fmus_releasing_it(setup):
    """pythonfmu takes the GIL back in every call, so the master keeps it (ctypes.PyDLL);
    a compiled FMU may run long and is called as fmpy does, releasing it (ctypes.CDLL)."""
    import ctypes

    from orchestrator.cosim.execution import Slave
    from orchestrator.cosim.system import read_fmu_info

    fmus = setup[3]
    for name, kind in (("plant", ctypes.CDLL), ("encoders", ctypes.PyDLL)):
        info, problems = read_fmu_info(fmus[name])
        assert not problems, problems
        slave = Slave(name, info)
        assert type(slave._dll) is kind, name  # private: GIL handling is not observable here
        assert type(slave.raw("fmi2DoStep")) is type(slave._dll.fmi2DoStep)


def test_a_map_unit_that_contradicts_the_declared_one_is_refused(setup):
    """The C plant declares rpm for FW_Speed: a map saying rad/s is an error, the same unit
    or a names-only entry is fine (the declared unit converts)."""
    from orchestrator.errors import InputError
    from orchestrator.scenario import scenario_from_dict

    fmus = setup[3]
    ports = dict(port_map(7))
    ok = {**ports, "flywheel_speed": {"name": "FW_Speed", "unit": "rpm"}}
    scenario_from_dict({"plant_fmu": {"path": str(fmus["plant"]), "ports": ok}})
    bad = {**ports, "flywheel_speed": {"name": "FW_Speed", "unit": "rad/s"}}
    with pytest.raises(InputError) as info:
        scenario_from_dict({"plant_fmu": {"path": str(fmus["plant"]), "ports": bad}})
    assert (
        "plant_fmu: ports.flywheel_speed (mapped to FW_Speed): declares unit 'rpm', which "
        "contradicts the map's rad/s" in str(info.value)
    )
