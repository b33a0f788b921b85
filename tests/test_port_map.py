"""Port maps that convert (orchestrator.port_map): the scenario's entries, the templates,
the conversions and their agreement with declared units."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from fmus.ports import Port, plant_contract
from orchestrator.errors import InputError
from orchestrator.port_map import (
    Conversion,
    PortMap,
    add_columns,
    check_entry,
    expand,
    port_map_of,
    resolve_conversion,
    unit_conversion,
)
from orchestrator.scenario import scenario_from_dict

SPEED = Port("flywheel_speed", "Real", "output", "rad/s")
FUEL = Port("u[1]", "Real", "input", "1")


def var(name, unit=None):
    return SimpleNamespace(name=name, unit=unit)


@pytest.mark.parametrize(
    "unit, vendor, si",
    [
        ("deg", 180.0, math.pi),
        ("rpm", 750.0, 25 * math.pi),
        ("ms", 2.5, 2.5e-3),
        ("us", 40.0, 4e-5),
        ("kJ", 45.0, 45e3),
        ("kW", 500.0, 5e5),
        ("%", 50.0, 0.5),
        ("fraction", 0.5, 0.5),
        ("mm", 12.0, 0.012),
        ("degC", 0.0, 273.15),
    ],
)
def test_units_convert_to_si_and_back(unit, vendor, si):
    c = unit_conversion(unit)
    assert c.to_si(vendor) == pytest.approx(si, rel=1e-15)
    assert c.from_si(si) == pytest.approx(vendor, rel=1e-15, abs=1e-12)


def test_templates_expand_for_any_cylinder_count_and_explicit_keys_win():
    ports = {
        "u[n]": {"name": "fuel_index_{n}", "unit": "%"},
        "E_true[n]": "cyl_work_{n}",
        "u[2]": {"name": "special", "scale": 0.02},
    }
    e = expand(ports, 6)
    assert e["u[6]"] == {"name": "fuel_index_6", "unit": "%"} and "u[7]" not in e
    assert e["E_true[3]"] == "cyl_work_3" and e["u[2]"]["name"] == "special"
    pm = port_map_of(ports, 6)
    assert (
        pm.plant_name("u[5]") == "fuel_index_5"
        and pm.plant_name("flywheel_angle") == "flywheel_angle"
    )
    assert pm.conversions["u[1]"].factor == 0.01 and pm.conversions["u[2]"].factor == 0.02
    assert "E_true[1]" not in pm.conversions  # a name only: the declared unit decides


def test_bad_entries_are_named():
    problems = []
    for key, value in (
        ("a", 3),
        ("b", {"name": "x", "unit": "furlong"}),
        ("c", {"name": "x", "unit": "deg", "scale": 2.0}),
        ("d", {"unit": "deg"}),
        ("e", {"name": "x", "scale": 0}),
        ("f", {"name": "x", "factor": 2}),
    ):
        assert check_entry(f"plant_fmu.ports.{key}", value, problems) is None
    text = "\n".join(problems)
    assert 'plant_fmu.ports.a: must be "vendor name" or' in text
    assert "plant_fmu.ports.b.unit: unknown unit 'furlong'; known: rad, deg" in text
    assert "plant_fmu.ports.c: give either unit or scale and offset, not both" in text
    assert "plant_fmu.ports.d.name: must be the vendor variable's name" in text
    assert "plant_fmu.ports.e.scale: must not be 0" in text
    assert "plant_fmu.ports.f.factor: unknown key; allowed: name, unit, scale, offset" in text


def test_a_declared_unit_must_agree_with_the_map():
    pm = port_map_of({"flywheel_speed": {"name": "n", "unit": "rpm"}}, 1)
    assert resolve_conversion(SPEED, var("n", "rpm"), pm)[0] == unit_conversion("rpm")
    conv, problem = resolve_conversion(SPEED, var("n", "rad/s"), pm)
    assert conv is None
    assert (
        problem
        == "flywheel_speed (mapped to n): declares unit 'rad/s', which contradicts the map's rpm"
    )
    pm = port_map_of({"flywheel_speed": {"name": "n", "scale": math.pi / 30}}, 1)
    assert resolve_conversion(SPEED, var("n", "rpm"), pm)[1] == ""  # the same factor
    pm = port_map_of({"flywheel_speed": {"name": "n", "unit": "kJ"}}, 1)
    assert (
        "unit 'kJ' measures 'J'; expected a unit of 'rad/s'"
        in resolve_conversion(SPEED, var("n"), pm)[1]
    )


def test_without_a_map_unit_the_declared_one_converts_and_none_is_identity():
    pm = port_map_of({"flywheel_speed": "n", "u[1]": "idx"}, 1)
    assert resolve_conversion(SPEED, var("n", "rpm"), pm) == (unit_conversion("rpm"), "")
    assert resolve_conversion(FUEL, var("idx", "%"), pm)[0].factor == 0.01
    assert resolve_conversion(SPEED, var("n"), pm) == (None, "")
    assert "declares unit 'ms'" in resolve_conversion(FUEL, var("idx", "ms"), pm)[1]


def test_default_system_writes_the_map_conversions_on_both_directions():
    from orchestrator.default_system import _transformed

    pm = PortMap(
        conversions={"u[1]": Conversion(0.01, 0.0, "%"), "flywheel_speed": Conversion(2.0, 1.0)}
    )
    up = _transformed(
        ("balancer", "u[1]"), ("plant", "idx"), var("u[1]", "s"), var("idx"), pm, False
    )
    assert (up.factor, up.offset) == (100.0, 0.0)  # fraction -> %
    down = _transformed(
        ("plant", "n"), ("encoders", "flywheel_speed"), var("n"), var("x"), pm, True
    )
    assert (down.factor, down.offset) == (2.0, 1.0)


def test_recorded_analysis_outputs_get_contract_columns_in_si():
    data = np.zeros(3, dtype=[("time", "f8"), ("plant.w_kJ", "f8")])
    data["plant.w_kJ"] = [40.0, 41.0, 42.0]
    out = add_columns(data, {"plant.E_true[1]": ("plant.w_kJ", unit_conversion("kJ"))})
    np.testing.assert_array_equal(out["plant.E_true[1]"], [40e3, 41e3, 42e3])
    assert out.dtype.names == ("time", "plant.w_kJ", "plant.E_true[1]")


def test_scenario_keys_of_a_vendor_plant(tmp_path):
    with pytest.raises(InputError) as info:
        scenario_from_dict({"plant_fmu": {"command": "fuel_idx"}}, base_dir=tmp_path)
    text = str(info.value)
    assert "plant_fmu.command: must be one of 'injection_duration', 'fuel_index'" in text
    with pytest.raises(InputError) as info:
        scenario_from_dict(
            {
                "plant_fmu": {
                    "ports": {"u[n]": {"name": "f{n}", "unit": "%"}, "E_tru[1]": "w"},
                    "command": "fuel_index",
                    "nominal": [0.5, 0.5],
                    "command_range": [1.0, 0.0],
                }
            },
            base_dir=tmp_path,
        )
    text = str(info.value)
    assert (
        "plant_fmu.ports.E_tru[1]: not a plant port of the contract; did you mean 'E_true[1]'?"
        in text
    )
    assert "plant_fmu.nominal: has 2 values; expected 1 or 7 (engine cylinders)" in text
    assert "plant_fmu.command_range: must be [min, max] with min < max, got [1.0, 0.0]" in text
    assert "plant_fmu.ports: given without plant_fmu.path" in text


def test_the_command_fixes_the_unit_of_the_contract_input():
    assert plant_contract(2)[0].unit == "s"
    assert plant_contract(2, "1")[1] == Port("u[2]", "Real", "input", "1")
    s = scenario_from_dict({}).plant_fmu
    assert s.command == "injection_duration" and s.command_si_unit() == "s"


@pytest.mark.parametrize(
    "command, unit, si",
    [
        ("rack_position", "mm", "m"),
        ("rack_position", "%", "1"),
        ("fuel_index", "%", "1"),
        ("load_fraction", "fraction", "1"),
        ("injection_duration", "ms", "s"),
        ("injection_duration", None, "s"),
    ],
)
def test_the_balancer_works_in_the_si_unit_of_the_command(command, unit, si):
    from orchestrator.scenario_plant_fmu import PlantFmuSection

    entry = {"name": "x{n}"} | ({} if unit is None else {"unit": unit})
    assert PlantFmuSection(command=command, ports={"u[n]": entry}).command_si_unit() == si


def test_a_vendor_output_of_the_contract_name_is_converted_in_place():
    data = np.zeros(2, dtype=[("time", "f8"), ("plant.E_true[1]", "f8")])
    data["plant.E_true[1]"] = [40.0, 41.0]  # the vendor's own E_true[1], in kJ
    out = add_columns(data, {"plant.E_true[1]": ("plant.E_true[1]", unit_conversion("kJ"))})
    assert out.dtype.names == data.dtype.names
    np.testing.assert_array_equal(out["plant.E_true[1]"], [40e3, 41e3])
