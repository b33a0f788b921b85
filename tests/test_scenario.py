"""Scenario loading and validation: defaults, shipped files, every class of input error."""

import dataclasses
import json

import numpy as np
import pytest

from orchestrator.errors import InputError
from orchestrator.scenario import (
    PAPER_INJECTOR_GAIN,
    SCENARIO_DIR,
    Scenario,
    load_scenario,
    scenario_from_dict,
    scenario_names,
    scenario_to_toml,
)

SHIPPED = {"paper", "paper-full-A", "frequency-domain", "rigid-shaft", "ideal-sensors", "w6l32"}


def problems(data: dict, tmp_path=None) -> list[str]:
    """The lines of the InputError raised for `data` (fails if nothing is raised)."""
    with pytest.raises(InputError) as info:
        scenario_from_dict(data, base_dir=tmp_path)
    lines = str(info.value).splitlines()
    return [line.strip() for line in lines[1:]] if len(lines) > 1 else lines


def test_empty_file_is_the_paper_case():
    s = scenario_from_dict({})
    assert s == dataclasses.replace(Scenario(), name="paper")
    assert s.engine.data == "w7l32" and s.engine.load == 0.5
    assert s.controller.method == "diagonal" and s.controller.iterations == 4
    assert s.injectors.gain is None  # the default: the paper's gains for seven cylinders
    np.testing.assert_array_equal(s.injectors.gains(7), PAPER_INJECTOR_GAIN)


def test_default_injector_gains_fit_any_cylinder_count():
    s = scenario_from_dict({"engine": {"data": "w6l32"}})  # no [injectors]: accepted
    g = s.injectors.gains(6)
    assert g.shape == (6,) and abs(g.mean() - 1) < 1e-12 and np.std(g) == pytest.approx(0.07)


def test_paper_injector_errors_leave_the_total_fuel_unchanged():
    dev = np.asarray(PAPER_INJECTOR_GAIN) - 1.0
    assert abs(dev.mean()) < 1e-4 and np.all(np.abs(dev) < 0.15)


def test_shipped_scenarios_all_load_and_differ_from_paper_only_where_they_say():
    assert SHIPPED <= set(scenario_names())
    paper = load_scenario("paper")
    assert dataclasses.replace(
        paper, source="", description=Scenario().description
    ) == dataclasses.replace(Scenario(), name="paper")
    assert load_scenario("paper-full-A").controller.method == "full-A"
    assert load_scenario("frequency-domain").controller.method == "frequency"
    assert load_scenario("ideal-sensors").sensors.ideal is True
    assert load_scenario("rigid-shaft").engine.crankshaft_stiffness_factor == 100.0
    w6 = load_scenario("w6l32")
    assert w6.engine.data == "w6l32" and len(w6.injectors.gain) == 6
    for name in SHIPPED:
        s = load_scenario(name)
        assert s.name == name and s.description


def test_a_file_sets_only_what_differs(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('[controller]\nmu = 0.3\n[cosim]\nalgorithm = "jacobi"\n')
    s = load_scenario(f)
    assert s.name == "mine" and s.source == str(f)
    assert s.controller.mu == 0.3 and s.cosim.algorithm == "jacobi"
    assert s.controller.iterations == 4 and s.engine == Scenario().engine


def test_random_spread_replaces_the_explicit_gains_and_is_seeded():
    s = scenario_from_dict({"injectors": {"spread": 0.04, "seed": 3}})
    assert s.injectors.gain is None
    g = s.injectors.gains(7)
    assert g.shape == (7,) and not np.allclose(g, 1.0)
    assert np.array_equal(
        g, scenario_from_dict({"injectors": {"spread": 0.04, "seed": 3}}).injectors.gains(7)
    )
    assert not np.array_equal(
        g, scenario_from_dict({"injectors": {"spread": 0.04, "seed": 4}}).injectors.gains(7)
    )
    assert np.array_equal(s.injectors.offsets_kg(7), np.zeros(7))


def test_unknown_keys_get_a_did_you_mean():
    lines = problems({"controler": {}, "controller": {"mux": 0.5}})
    assert "controler: unknown key; did you mean 'controller'?" in lines
    assert "controller.mux: unknown key; did you mean 'mu'?" in lines


def test_wrong_types_name_the_key_and_the_value():
    lines = problems(
        {
            "controller": {"mu": "half", "iterations": 2.5},
            "sensors": {"ideal": 1},
            "injectors": {"gain": [1.0, "x"]},
            "engine": "w7l32",
        }
    )
    assert "controller.mu: must be a number, got 'half' (str)" in lines
    assert "controller.iterations: must be an integer, got 2.5 (float)" in lines
    assert "sensors.ideal: must be true or false, got 1 (int)" in lines
    assert "injectors.gain[1]: must be a number, got 'x' (str)" in lines
    assert "engine: must be a table [engine], got 'w7l32' (str)" in lines


def test_out_of_range_values_say_what_is_allowed():
    lines = problems(
        {
            "controller": {"mu": 2.5, "average_cycles": 0},
            "engine": {"load": 0.0},
            "cosim": {"step_s": -1e-3},
        }
    )
    assert "controller.mu: must be in (0, 2), got 2.5" in lines
    assert "controller.average_cycles: must be in [1, 10000], got 0" in lines
    assert "engine.load: must be in (0, 1.1], got 0" in lines
    assert "cosim.step_s: must be in (0, 0.05], got -0.001" in lines


def test_bad_choices_suggest_the_closest():
    lines = problems({"controller": {"method": "full-a"}, "cosim": {"algorithm": "gauss"}})
    assert lines[0].startswith(
        "controller.method: must be one of 'diagonal', 'full-A', "
        "'frequency', got 'full-a'; did you mean 'full-A'?"
    )
    assert any(line.startswith("cosim.algorithm:") for line in lines)


def test_missing_files_are_reported_with_their_resolved_path(tmp_path):
    lines = problems(
        {"engine": {"data": "nowhere/engine.toml"}, "plant_fmu": {"path": "vendor.fmu"}}, tmp_path
    )
    assert f"engine.data: file not found: {tmp_path / 'nowhere/engine.toml'}" in lines
    assert f"plant_fmu.path: file not found: {tmp_path / 'vendor.fmu'}" in lines


def test_unknown_engine_name_lists_the_shipped_ones():
    (line,) = problems({"engine": {"data": "w7l23"}})
    assert line.startswith("engine.data: unknown engine 'w7l23'; did you mean 'w7l32'?")


def test_cross_checks_against_the_engine_and_between_keys():
    lines = problems(
        {
            "injectors": {"gain": [1.0] * 6},
            "sensors": {"holes": 100, "every": 3},
            "cosim": {"step_s": 0.01, "record_interval_s": 0.001},
        }
    )
    assert "injectors.gain: has 6 values; engine w7l32 has 7 cylinders" in lines
    assert any(line.startswith("sensors.every: 3 must divide holes = 100") for line in lines)
    assert "cosim.record_interval_s: must be >= cosim.step_s = 0.01, got 0.001" in lines
    assert (
        "cosim.record_interval_s: must be a whole multiple of cosim.step_s = 0.004, got 0.01 "
        "(2.5 steps)"
    ) in problems({"cosim": {"step_s": 0.004, "record_interval_s": 0.01}})


def test_frequency_orders_default_to_the_lowest_that_can_be_zeroed():
    c = scenario_from_dict({}).controller
    assert c.frequency_orders(7) == (0.5, 1.0, 1.5) and c.frequency_orders(6) == (0.5, 1.0)
    assert scenario_from_dict({"controller": {"orders": [1, 2.5]}}).controller.orders == (1, 2.5)
    (line,) = problems({"controller": {"orders": [0.75, 1]}})
    assert (
        line == "controller.orders[0]: must be a multiple of 0.5 below the ignition order "
        "3.5, got 0.75"
    )


def test_explicit_and_random_injectors_together_are_refused():
    (line,) = problems({"injectors": {"gain": [1.0] * 7, "spread": 0.02}})
    assert line.startswith("injectors: set either gain")
    assert problems({"injectors": {"seed": 3}}) == [
        "injectors.seed: has no effect without injectors.spread"
    ]


def test_injectors_cannot_be_set_for_a_vendor_plant(tmp_path):
    (tmp_path / "v.fmu").write_bytes(b"")
    lines = problems({"plant_fmu": {"path": "v.fmu"}, "injectors": {"spread": 0.02}}, tmp_path)
    assert lines[0].startswith("injectors: a plant FMU of another vendor")


def test_port_map_names_must_be_contract_ports():
    lines = problems({"plant_fmu": {"ports": {"flywheel_sped": "n_fw"}}})
    assert (
        "plant_fmu.ports.flywheel_sped: not a plant port of the contract; did you mean "
        "'flywheel_speed'?" in lines
    )
    assert "plant_fmu.ports: given without plant_fmu.path" in lines


def test_every_problem_is_reported_at_once(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[controller]\nmu = 3\nmethod = "x"\n[cosim]\nsteps = 1\n')
    with pytest.raises(InputError) as info:
        load_scenario(f)
    text = str(info.value)
    assert text.startswith(f"{f}: 3 problems:")
    assert "controller.mu" in text and "controller.method" in text and "cosim.steps" in text


def test_unreadable_toml_and_unknown_names(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("[controller\nmu = 1\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_scenario(f)
    with pytest.raises(InputError, match="unknown scenario 'papr'; did you mean 'paper'"):
        load_scenario("papr")
    with pytest.raises(InputError, match="scenario file not found"):
        load_scenario(tmp_path / "absent.toml")


def test_input_error_is_a_value_error():
    assert issubclass(InputError, ValueError)


def test_shown_toml_reloads_to_the_same_scenario(tmp_path):
    s = scenario_from_dict({"controller": {"mu": 0.7}, "injectors": {"spread": 0.03}})
    f = tmp_path / "paper.toml"
    f.write_text(scenario_to_toml(s))
    assert dataclasses.replace(load_scenario(f), source="") == s


@pytest.mark.parametrize("name", [p.stem for p in sorted(SCENARIO_DIR.glob("*.toml"))])
def test_every_shipped_scenario_shown_loads_back_as_a_scenario_file(tmp_path, name, capsys):
    """`powerbalance scenarios --show NAME` prints a file that loads to the same scenario
    (keys without effect, such as injectors.seed beside explicit gains, commented out)."""
    from orchestrator.cli import main

    assert main(["scenarios", "--show", name]) == 0
    f = tmp_path / f"{name}.toml"
    f.write_text(capsys.readouterr().out)
    assert dataclasses.replace(load_scenario(f), source="") == dataclasses.replace(
        load_scenario(name), source=""
    )


@pytest.mark.parametrize("settle", [0, 3])
@pytest.mark.slow
def test_a_one_cycle_window_runs_with_its_ideal_sensor_reference(tmp_path, settle):
    # the monolithic master also estimates E from ideal sensors over the balancer's window
    # (models.closed_loop): with one cycle per window that reference holds that one cycle
    from orchestrator.cli import main

    f = tmp_path / "one.toml"
    f.write_text(f"[controller]\nsettle_cycles = {settle}\naverage_cycles = 1\niterations = 1\n")
    out = tmp_path / "out"
    assert (
        main(
            ["run", str(f), "--out", str(out), "--master", "monolithic", "--quiet", "--no-figures"]
        )
        == 0
    )
    rows = json.loads((out / "summary.json").read_text())["iterations"]
    assert len(rows) == 2 and all(np.all(np.isfinite(r["E_J"])) for r in rows)


def test_scenario_defaults_are_the_models_defaults():
    """One default per setting: the scenario's paper case is the models' defaults."""
    from models.balancer import BalancerConfig
    from models.closed_loop import DEFAULT_STEP_S
    from models.estimator import EstimatorConfig
    from models.sensors import EncoderConfig
    from orchestrator.cosim.algorithm import ALGORITHMS as MASTER_ALGORITHMS
    from orchestrator.scenario_sections import ALGORITHMS

    s = Scenario()
    enc = EncoderConfig()
    for key in ("ideal", "holes", "every", "timer_hz", "timer_error_ppm", "generator_pulses"):
        assert getattr(s.sensors, key) == getattr(enc, key), key
    assert (s.sensors.downsample, s.sensors.jitter_s, s.sensors.seed) == (
        enc.downsample,
        enc.jitter_s,
        enc.seed,
    )
    bal = BalancerConfig(a_J_per_s=1.0)
    c = s.controller
    assert (c.mu, c.iterations, c.settle_cycles, c.average_cycles) == (
        bal.mu,
        bal.n_iterations,
        bal.settle_cycles,
        bal.average_cycles,
    )
    # unset: derived from the engine (models.engine_settings), the estimator's default on w7l32
    from models.engine_data import load_engine
    from models.engine_settings import default_cutoff_order

    assert c.cutoff_order is None
    assert default_cutoff_order(load_engine(s.engine.data)) == EstimatorConfig().cutoff_order
    assert s.cosim.step_s == DEFAULT_STEP_S
    assert ALGORITHMS == tuple(MASTER_ALGORITHMS)


def test_each_method_maps_to_a_law_of_the_models_once():
    from models.balancer import LAWS
    from orchestrator.scenario_sections import METHOD_LAWS, METHODS

    assert METHODS == tuple(METHOD_LAWS)
    assert sorted(METHOD_LAWS.values()) == sorted(LAWS)  # one to one, every law reachable


def test_fmu_parameters_carry_the_model_configs_values(tmp_path):
    """Scenario -> models once (run_case), models -> FMU parameter names once (fmu_parameters)."""
    from orchestrator.fmu_parameters import fmu_parameters
    from orchestrator.run_case import build_case

    s = scenario_from_dict(
        {
            "sensors": {"jitter_s": 2e-6, "seed": 3},
            "controller": {"iterations": 2, "mu": 0.5},
            "faults": {"cylinder": 2, "factor": 0.9, "sensor": "noise", "sensor_noise_s": 1e-6},
        }
    )
    case = build_case(s, tmp_path)
    p = fmu_parameters(case, None)
    enc, bal = p["encoders"], p["balancer"]
    assert (enc["jitter"], enc["seed"]) == (2e-6, 3) == (case.encoder.jitter_s, case.encoder.seed)
    assert (bal["method"], bal["mu"], bal["n_iterations"]) == ("diagonal", 0.5, 2)
    assert bal["n_iterations"] == case.balancer.n_iterations
    # "never": an absent end time is inf in the models and 0.0 in the FMUs
    assert s.faults.end_s is None and s.faults.plant_faults()[0].end_s == np.inf
    assert p["plant"]["fault_end"] == 0.0 and p["encoders"]["sensor_fault_end"] == 0.0


def test_never_crosses_the_fmi_boundary_both_ways():
    from fmus.ports import fmi_time, model_time
    from models.faults import NEVER_S

    assert fmi_time(None) == fmi_time(NEVER_S) == 0.0
    assert model_time(0.0) == NEVER_S and model_time(fmi_time(NEVER_S)) == NEVER_S
    assert fmi_time(12.5) == 12.5 and model_time(12.5) == 12.5
