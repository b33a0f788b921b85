"""Engine data files: both shipped engines load, conventions hold, bad files fail loudly."""

import dataclasses
import math
import re

import numpy as np
import pytest

from models.engine_data import ENGINE_DIR, EngineData, list_engines, load_engine
from models.errors import EngineDataError, ModelError


def test_shipped_engines_listed_and_default():
    assert {"w7l32", "w6l32"} <= set(list_engines())
    e = load_engine("w7l32")
    assert isinstance(e, EngineData) and e.n_cyl == 7
    assert load_engine(ENGINE_DIR / "w7l32.toml").n_cyl == 7


def test_nine_cylinder_engine_has_its_first_crankshaft_mode_below_ignition():
    """w9l32 (issue 13): nine cylinders, first crankshaft mode at order 3.9 to 4.2 < 4.5."""
    from models.shaft import first_crankshaft_mode_Hz

    e = load_engine("w9l32")
    assert e.n_cyl == 9 and e.firing_order == (1, 7, 4, 2, 8, 6, 3, 9, 5)
    assert e.crank_index == tuple(range(9, 0, -1)) and e.flywheel_index == e.n_mass - 2
    order = first_crankshaft_mode_Hz(e) / (e.speed_rpm / 60.0)
    assert 3.9 <= order <= 4.2 < e.n_cyl / 2
    assert math.isclose(e.rated_power_W / e.n_cyl, 500e3)


@pytest.mark.parametrize(
    "name, n_cyl, order", [("w7l32", 7, (1, 3, 5, 7, 6, 4, 2)), ("w6l32", 6, (1, 5, 3, 6, 2, 4))]
)
def test_engine_conventions(name, n_cyl, order):
    e = load_engine(name)
    assert e.n_cyl == n_cyl and e.firing_order == order
    assert math.isclose(e.omega_rad_s, 750 * math.pi / 30)
    assert e.mass_names[0] == "flange" and e.mass_names[-3:] == ("gear", "flywheel", "generator")
    # cranks from the free end: crank N first, crank 1 next to the gear
    assert e.crank_index == tuple(range(n_cyl, 0, -1))
    assert e.flywheel_index == e.n_mass - 2 and e.generator_index == e.n_mass - 1
    assert e.flywheel_inertia_kg_m2 == e.inertia_kg_m2[e.flywheel_index]
    # k-th cylinder in the firing order fires at k * 4 pi / N, cylinder 1 at 0
    for k, cyl in enumerate(order):
        assert math.isclose(e.tdc_rad[cyl - 1], k * 4 * math.pi / n_cyl)
    assert e.stiffness_Nm_rad.shape == (e.n_mass - 1,)
    assert e.stiffness_Nm_rad[-1] == e.coupling_stiffness_Nm_rad
    # equivalent viscous coupling damping c = psi K / (2 pi Omega), psi = 1.13 at the 1st order
    assert math.isclose(e.coupling_damping_Nms_rad, 1.13 * 262.5e3 / (2 * math.pi * e.omega_rad_s))
    assert math.isclose(e.displacement_m3, 32.17e-3, rel_tol=1e-3)  # engine-data.md: 32.17 L


def test_arrays_are_read_only_and_variants_validate():
    e = load_engine("w7l32")
    with pytest.raises(ValueError):
        e.inertia_kg_m2[0] = 1.0
    r = e.with_rigid_crankshaft(100.0)
    assert np.allclose(r.shaft_stiffness_Nm_rad, 100 * e.shaft_stiffness_Nm_rad)
    assert r.coupling_stiffness_Nm_rad == e.coupling_stiffness_Nm_rad and r.name == "w7l32-rigid"
    with pytest.raises(EngineDataError, match="inertia_kg_m2"):
        dataclasses.replace(e, inertia_kg_m2=-e.inertia_kg_m2)


def _write(tmp_path, old, new, count=1):
    text = (ENGINE_DIR / "w7l32.toml").read_text()
    assert old in text, old
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, count))
    return path


@pytest.mark.parametrize(
    "old, new, field, problem",
    [
        ("n_cyl = 7 ", "n_cyl = 7\nbogus = 1 ", "engine.bogus", "unknown field"),
        ("[grid]", "[extra]\nx = 1\n[grid]", "extra", "unknown section"),
        ("bore_m = 0.32", "", "cylinder.bore_m", "missing"),
        ("bore_m = 0.32", 'bore_m = "0.32"', "cylinder.bore_m", "wrong type"),
        ("n_cyl = 7 ", "n_cyl = 7.0 ", "engine.n_cyl", "wrong type"),
        ("inertia_kg_m2 = [20.0,", "inertia_kg_m2 = [0.0,", "inertia_kg_m2", "positive"),
        (
            "stiffness_Nm_rad = [150e6,",
            "stiffness_Nm_rad = [-150e6,",
            "shaft_stiffness_Nm_rad",
            "positive",
        ),
        (
            "stiffness_Nm_rad = 262.5e3",
            "stiffness_Nm_rad = 0.0",
            "coupling_stiffness_Nm_rad",
            "positive",
        ),
        (
            "[1, 3, 5, 7, 6, 4, 2]",
            "[1, 3, 5, 7, 6, 4, 4]",
            "engine.firing_order",
            "not a permutation",
        ),
        ("[1, 3, 5, 7, 6, 4, 2]", "[1, 3, 5, 7, 6, 4]", "engine.firing_order", "6 entries"),
        ("[20.0, 34.0, 34.0,", "[20.0, 34.0,", "inertia_kg_m2", "10 entries; expected 11"),
        ("[6500.0, 6500.0,", "[6500.0,", "shaft_damping_Nms_rad", "8 entries; expected 9"),
        ('"crank7", "crank6",', '"crank6",', "shaft.mass_names", "missing 'crank7'"),
        (
            "fraction = [0.12, 0.88]",
            "fraction = [0.12, 0.8]",
            "combustion.fraction",
            "summing to 1",
        ),
        ("shape_m = [2.0, 0.8]", "shape_m = [2.0]", "wiebe_shape", "1 entries"),
    ],
)
def test_bad_file_names_file_field_problem(tmp_path, old, new, field, problem):
    path = _write(tmp_path, old, new)
    with pytest.raises(EngineDataError) as info:
        load_engine(path)
    msg = str(info.value)
    assert str(path) in msg and field in msg and problem in msg, msg
    assert isinstance(info.value, ModelError) and isinstance(info.value, ValueError)


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(EngineDataError, match="no such engine file"):
        load_engine("w99l32")
    bad = tmp_path / "broken.toml"
    bad.write_text("[engine\nname = 1")
    with pytest.raises(EngineDataError, match=re.escape(str(bad))):
        load_engine(bad)
