"""Bring your own plant (issue 14): a vendor-style six-cylinder pythonfmu plant
(tests/vendor_six: fuel index inputs, degrees, rpm, true work in kJ, no declared units)
balanced from a scenario file alone, in fmpy and in libcosim."""

import json
import math
import tomllib
import zipfile

import numpy as np
import pytest

from models.cylinder import cylinder_tables
from models.engine_data import load_engine
from orchestrator.cli import main
from orchestrator.cosim.ssp import read_ssp
from tests.vendor_six import GAINS, HERE, build_vendor_six

SCENARIO = HERE / "vendor_six.toml"
#: shorter windows than the defaults (120 cycles), as the CLI tests do
SHORT = "\n[controller]\naverage_cycles = 30\n"


def _scenario(folder, fmu, text=None, stiff=True, controller=""):
    """The shipped test scenario beside `fmu` in `folder` (stiff: the crankshaft of the
    plant's own build, crankshaft_stiffness_factor = 100)."""
    text = SCENARIO.read_text(encoding="utf-8") if text is None else text
    if stiff:
        text = text.replace('data = "w6l32"', 'data = "w6l32"\ncrankshaft_stiffness_factor = 100.0')
    path = folder / "vendor_six.toml"
    path.write_text(text.replace('path = "VendorSix.fmu"', f'path = "{fmu}"') + SHORT + controller)
    return path


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    """VendorSix.fmu with a stiff crankshaft (x100) and with the flexible W6L32 shaft."""
    tmp = tmp_path_factory.mktemp("vendor_six")
    return {
        "stiff": build_vendor_six(tmp / "stiff", stiffness_factor=100.0),
        "flexible": build_vendor_six(tmp / "flexible"),
    }


def _spread(values):
    v = np.asarray(values)
    return float(np.std(v) / np.mean(v))


def test_the_plant_looks_like_another_makers(plants):
    from fmpy import read_model_description

    md = read_model_description(str(plants["stiff"]))
    names = {v.name: v for v in md.modelVariables}
    assert {f"fuel_index_{n}" for n in range(1, 7)} <= set(names)
    assert {"FW_angle_deg", "FW_speed_rpm", "GEN_angle_deg", "GEN_speed_rpm"} <= set(names)
    assert all(v.unit is None for v in md.modelVariables)  # pythonfmu declares none
    assert names["fuel_index_1"].start == "0.5" or float(names["fuel_index_1"].start) == 0.5
    with zipfile.ZipFile(plants["stiff"]) as zf:
        assert "resources/vendor_six.json" in zf.namelist()


@pytest.mark.slow
def test_balanced_from_the_scenario_alone_in_fmpy_and_libcosim(plants, tmp_path):
    """Four iterations reduce the true-work spread (and the estimate's) by >= 80 %; libcosim
    runs the same system.ssp to the same E within 0.5 % of E_bar, reusing the measured
    sensitivity (--sensitivity); the SSP converts deg, rpm on LinearTransformations."""
    extra = '\n[plant_fmu.analysis]\nspeed_check = { name = "GEN_speed_rpm", unit = "rpm" }\n'
    scenario = _scenario(tmp_path, plants["stiff"], controller=extra)
    assert (
        main(["run", str(scenario), "--out", str(tmp_path / "fmpy"), "--quiet", "--no-figures"])
        == 0
    )
    s = json.loads((tmp_path / "fmpy" / "summary.json").read_text())
    its = s["iterations"]
    assert s["engine"]["cylinders"] == 6 and len(its) == 5
    true = [_spread(it["E_true_J"]) for it in its]
    est = [_spread(it["E_J"]) for it in its]
    assert 1 - true[-1] / true[0] >= 0.80, true
    assert 1 - est[-1] / est[0] >= 0.80, est
    assert its[0]["u"] == [0.5] * 6  # the plant's own start values, not our injector model
    # the true work at k = 0 is the plant's, in J: W_mot + gain_n * 0.5 * full fuel * W_comb
    e = load_engine("w6l32").with_rigid_crankshaft(100.0)
    tab, full = cylinder_tables(e, 0.5), cylinder_tables(e, 1.0)
    expected = (
        tab.work_motored_J + np.asarray(GAINS) * 0.5 * full.fuel_ref_kg * tab.work_comb_J_per_kg
    )
    np.testing.assert_allclose(its[0]["E_true_J"], expected, rtol=1e-6)

    from fmpy.util import read_csv

    ts = read_csv(str(tmp_path / "fmpy" / "timeseries.csv"))  # a named vendor output, in SI
    assert np.mean(ts["plant.speed_check"]) == pytest.approx(e.omega_rad_s, rel=1e-3)
    np.testing.assert_allclose(ts["plant.E_true[2]"], 1e3 * ts["plant.cyl_work_kJ_2"], rtol=1e-15)

    sens = json.loads((tmp_path / "fmpy" / "sensitivity.json").read_text())
    assert sens["scheme"] == "common step" and sens["windows"] == 2
    # dE_true/du of a fuel index: mean gain x full-load fuel x W_comb (gains mean 1), exact
    assert sens["a_true_J_per_unit"] == pytest.approx(
        np.mean(GAINS) * full.fuel_ref_kg * tab.work_comb_J_per_kg, rel=1e-9
    )
    assert sens["a_J_per_unit"] == pytest.approx(sens["a_true_J_per_unit"], rel=0.03)

    system = read_ssp(tmp_path / "fmpy" / "system.ssp")
    factors = {(c.start[1], c.end[1]): (c.factor, c.offset) for c in system.connections}
    assert factors["FW_angle_deg", "flywheel_angle"] == pytest.approx((math.pi / 180, 0))
    assert factors["GEN_speed_rpm", "generator_speed"] == pytest.approx((math.pi / 30, 0))
    assert factors["u[4]", "fuel_index_4"] == (1.0, 0.0)

    code = main(
        ["run", str(scenario), "--master", "libcosim", "--out", str(tmp_path / "lc"), "--quiet",
         "--no-figures", "--sensitivity", str(tmp_path / "fmpy" / "sensitivity.json")]
    )  # fmt: skip
    assert code == 0
    lc = json.loads((tmp_path / "lc" / "summary.json").read_text())
    for a, b in zip(its, lc["iterations"]):
        E_bar = np.mean(a["E_true_J"])
        assert np.max(np.abs(np.subtract(a["E_true_J"], b["E_true_J"]))) <= 0.005 * E_bar
        assert np.max(np.abs(np.subtract(a["E_J"], b["E_J"]))) <= 0.005 * E_bar

    # the sensitivity the balancer used is in summary.json: what, how long, or reused
    for key in ("a_J_per_unit", "a_true_J_per_unit", "windows", "simulated_s", "wall_s"):
        assert s["sensitivity"][key] == sens[key] == lc["sensitivity"][key]
    assert s["sensitivity"]["measured"] == "a" and s["sensitivity"]["A_J_per_unit"] is None
    assert s["sensitivity"]["source"] == "measured on the plant"
    assert lc["sensitivity"]["source"] == f"reused from {tmp_path / 'fmpy' / 'sensitivity.json'}"
    assert s["sensitivity"]["simulated_s"] == pytest.approx(2 * (5 + 20 + 2) * e.cycle_s, abs=0.01)
    # the torque orders below ignition, estimated again from the vendor's recorded shaft
    # (degrees and rpm converted): the same first window in both masters, and balancing
    # the cylinders on the stiff shaft takes most of every order away
    for summary in (s, lc):
        orders = summary["orders"]
        assert orders["order"] == [0.5, 1.0, 1.5, 2.0, 2.5]
        assert "vendor plant's recorded FW_angle_deg, FW_speed_rpm" in summary["orders_note"]
        assert sum(orders["after_Nm"]) < 0.35 * sum(orders["before_Nm"])
        assert np.all(np.asarray(orders["after_Nm"]) < 0.85 * np.asarray(orders["before_Nm"]))
    np.testing.assert_allclose(lc["orders"]["before_Nm"], s["orders"]["before_Nm"], rtol=1e-6)


@pytest.mark.slow
def test_on_the_flexible_shaft_the_corrected_estimate_balances_the_true_work(plants, tmp_path):
    """On the flexible W6L32 crankshaft the flywheel estimate is biased per cylinder
    (issue 13); the default corrected estimate removes the bias with the engine file's shaft
    model (here the plant's own) and a sensitivity measured in the plant's fuel-index units,
    so the true spread falls too, and the summary reports it."""
    scenario = _scenario(tmp_path, plants["flexible"], stiff=False)
    assert (
        main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet", "--no-figures"]) == 0
    )
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    its = summary["iterations"]
    assert all(len(it["E_true_J"]) == 6 for it in its)
    assert 1 - _spread(its[-1]["E_J"]) / _spread(its[0]["E_J"]) >= 0.8
    assert 1 - _spread(its[-1]["E_true_J"]) / _spread(its[0]["E_true_J"]) >= 0.8
    assert summary["true_spread_worse"] is False


@pytest.mark.slow
def test_validate_checks_the_plant_through_the_port_map(plants, tmp_path, capsys):
    fmu = plants["stiff"]
    good = _scenario(tmp_path, fmu)
    assert main(["validate", str(fmu), "--scenario", str(good)]) == 0
    out = capsys.readouterr().out
    assert ": ok" in out and "note: fmpy: the modelDescription has no InitialUnknowns" in out
    text = good.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('unit = "rpm"', 'unit = "rad/s"'))
    assert main(["validate", str(fmu), "--scenario", str(bad)]) == 2
    out = capsys.readouterr().out
    assert (
        "trial run: flywheel_speed (FW_speed_rpm): mean 750 rad/s; expected the nominal 78.54 rad/s"
        in out
    )
    bad.write_text(text.replace('{ name = "FW_angle_deg", unit = "deg" }', '"FW_angle_deg"'))
    assert main(["validate", str(fmu), "--scenario", str(bad)]) == 2
    out = capsys.readouterr().out
    assert (
        "ports.flywheel_angle (mapped to FW_angle_deg): the FMU declares no unit and the map gives none"
        in out
    )
    bad.write_text(text.replace('data = "w6l32"', 'data = "w7l32"'))
    assert main(["validate", str(fmu), "--scenario", str(bad)]) == 2
    assert "u[7] (mapped to fuel_index_7): missing" in capsys.readouterr().out


@pytest.mark.slow
def test_a_plant_reporting_zero_until_its_first_step(plants, tmp_path):
    """The start-up contract (fmus/ports.py): a plant may output 0 before its first step;
    the encoders start from the first stepped sample (issue 14 item 6, encoder side)."""
    from fmus.build import build_fmus
    from orchestrator.cosim.execution import simulate
    from orchestrator.default_system import default_system
    from orchestrator.fmu_parameters import ROLE_FMUS, fmu_parameters
    from orchestrator.run_case import build_case
    from orchestrator.scenario import load_scenario

    scenario = load_scenario(_scenario(tmp_path, plants["stiff"]))
    case = build_case(scenario, tmp_path)
    built = build_fmus(None, case.engine_file)
    fmus = {role: built[name] for role, name in ROLE_FMUS.items()} | {"plant": plants["stiff"]}
    for algorithm in ("jacobi", "gauss-seidel"):
        params = fmu_parameters(case, None)
        params["plant"] = {"zero_until_first_step": True}
        params["balancer"]["n_iterations"] = 0
        system = default_system(
            fmus, 30.0, params, port_map=case.vendor.port_map, algorithm=algorithm
        )
        res = simulate(system, record=[("balancer", "state"), ("balancer", "E[1]")],
                       stop_when=("balancer", "state", 3))  # fmt: skip
        assert res["balancer.state"][-1] == 3 and res["balancer.E[1]"][-1] > 0


@pytest.mark.slow
def test_full_a_measures_one_cylinder_at_a_time_and_a_reused_file_is_checked(
    plants, tmp_path, capsys
):
    scenario = _scenario(tmp_path, plants["stiff"], controller='method = "full-A"\n')
    assert (
        main(["run", str(scenario), "--out", str(tmp_path / "a"), "--quiet", "--no-figures"]) == 0
    )
    sens = json.loads((tmp_path / "a" / "sensitivity.json").read_text())
    A = np.asarray(sens["A_J_per_unit"])
    assert sens["scheme"] == "one cylinder at a time" and sens["windows"] == 7 and A.shape == (6, 6)
    # a cylinder's extra fuel shows in the estimate of its own interval most, and the
    # estimate keeps the total: column sums are its true dE/du (gain_n x full fuel x W_comb)
    assert np.all(np.argmax(A, axis=0) == np.arange(6))
    true = np.asarray(GAINS) / np.mean(GAINS) * sens["a_true_J_per_unit"]
    np.testing.assert_allclose(A.sum(axis=0), true, rtol=0.05)
    its = json.loads((tmp_path / "a" / "summary.json").read_text())["iterations"]
    assert 1 - _spread(its[-1]["E_true_J"]) / _spread(its[0]["E_true_J"]) >= 0.8

    diagonal = tmp_path / "diag.json"
    sens.update(scheme="common step", A_J_per_unit=None, S_orders_re=None, S_orders_im=None)
    diagonal.write_text(json.dumps(sens))
    code = main(
        [
            "run",
            str(scenario),
            "--out",
            str(tmp_path / "b"),
            "--quiet",
            "--sensitivity",
            str(diagonal),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and f"sensitivity file {diagonal}: scheme 'common step' has no A" in err


@pytest.mark.slow
def test_a_sensitivity_file_is_refused_for_our_own_plant(tmp_path, capsys):
    f = tmp_path / "s.json"
    f.write_text("{}")
    code = main(["run", "--out", str(tmp_path / "o"), "--quiet", "--sensitivity", str(f)])
    assert code == 2
    assert "--sensitivity: reuses a vendor plant's measured dE/du" in capsys.readouterr().err


def test_the_documented_scenario_is_the_tested_one():
    doc = (HERE.parent.parent / "docs" / "bring-your-own-plant.md").read_text(encoding="utf-8")
    block = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    shipped = SCENARIO.read_text(encoding="utf-8")
    assert tomllib.loads(block) == tomllib.loads(shipped)
    assert "[plant_fmu.ports]" in block


def test_sensitivity_file_round_trip_and_its_line(tmp_path):
    from orchestrator.errors import InputError
    from orchestrator.plant_sensitivity import PlantSensitivity, describe_file, read_sensitivity

    s = PlantSensitivity(
        "fuel_index", "1", "common step", 83000.0, None, None, None, 82400.0, [0.5] * 6,
        [0.05] * 6, 2, 5, 20, [[1.0] * 6] * 2, None, 8.64, 3.2,
    )  # fmt: skip
    path = s.write(tmp_path)
    assert read_sensitivity(path, "diagonal", 6, "fuel_index", "1") == s
    assert describe_file(tmp_path) == (
        "sensitivity dE/du = 83000 J per unit of fuel_index (true work: 82400), measured on "
        "the plant: common step, 2 windows of 5 + 20 cycles, 8.6 s simulated in 3.2 s"
    )
    with pytest.raises(
        InputError,
        match="command 'fuel_index' \\[1\\]; this run commands 'injection_duration' \\[s\\]",
    ):
        read_sensitivity(path, "diagonal", 6, "injection_duration", "s")
    with pytest.raises(InputError, match="u0 has 6 cylinders; the engine 7"):
        read_sensitivity(path, "diagonal", 7, "fuel_index", "1")
    path.write_text("[]")
    with pytest.raises(InputError, match="not a sensitivity.json of a run"):
        read_sensitivity(path, "diagonal", 6, "fuel_index", "1")
    path.write_text(json.dumps({**json.loads(s.write(tmp_path).read_text()), "a_J_per_unit": "x"}))
    with pytest.raises(InputError, match="not a sensitivity.json of a run"):
        read_sensitivity(path, "diagonal", 6, "fuel_index", "1")
