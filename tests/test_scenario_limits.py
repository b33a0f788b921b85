"""Validation derives its limits from what the models accept (issue 17, item 7): the
values that used to pass validation and fail after the run started are refused up front
naming their keys, and values at the limits run."""

import json

import pytest

from orchestrator.cli import main
from orchestrator.errors import InputError
from orchestrator.scenario import scenario_from_dict

SHORT = {"controller": {"iterations": 1, "settle_cycles": 1, "average_cycles": 2}}


@pytest.mark.parametrize(
    "table, keys",
    [
        ({"cosim": {"step_s": 1e-9}}, "cosim.step_s: the run would take"),
        ({"cosim": {"step_s": 1e-5, "record_interval_s": 0.02}}, "cosim.step_s: the run would"),
        ({"cosim": {"step_s": 0.01, "record_interval_s": 0.02}}, "sensors.generator_pulses"),
        ({"cosim": {"step_s": 0.048, "record_interval_s": 0.048}}, "plant's block"),
        ({"sensors": {"holes": 240, "every": 1}}, "sensors.holes, sensors.every"),
        ({"sensors": {"jitter_s": 1e-3}}, "sensors.jitter_s: must be <="),
        ({"faults": {"sensor": "noise", "sensor_noise_s": 1e-3}}, "faults.sensor_noise_s"),
        ({"engine": {"crankshaft_stiffness_factor": 1e4}}, "crankshaft_stiffness_factor"),
        ({"engine": {"speed_rpm": 900}}, "engine.speed_rpm: must be <= 750 rpm"),
        ({"engine": {"speed_rpm": 1}}, "engine.speed_rpm, engine.load"),
        ({"engine": {"speed_rpm": 1e-3}}, "engine.speed_rpm"),
        ({"controller": {"iterations": 100, "average_cycles": 10000}}, "at most 1000000"),
    ],
)
def test_values_that_would_fail_after_the_start_are_refused_naming_their_keys(table, keys):
    with pytest.raises(InputError, match="problem") as info:
        scenario_from_dict(table)
    assert keys in str(info.value)


@pytest.mark.parametrize(
    "table",
    [
        {"engine": {"speed_rpm": 750.0}},
        {"engine": {"speed_rpm": 400.0, "load": 0.3}},
        {"sensors": {"jitter_s": 6e-5}},
        {
            "cosim": {"step_s": 0.002, "record_interval_s": 0.02},
            "sensors": {"holes": 240, "every": 1},
        },
        {"engine": {"crankshaft_stiffness_factor": 5000.0}},
    ],
)
def test_values_within_the_limits_are_accepted(table):
    scenario_from_dict(table)


@pytest.mark.slow
@pytest.mark.parametrize(
    "extra",
    [
        "[sensors]\njitter_s = 6e-5\n",
        "[engine]\nspeed_rpm = 400.0\nload = 0.3\n",
        "[engine]\ncrankshaft_stiffness_factor = 5000.0\n",
        "[cosim]\nstep_s = 0.004\n[sensors]\nholes = 120\nevery = 1\n",
    ],
)
def test_values_at_the_limits_run(extra, tmp_path):
    text = "[controller]\niterations = 1\nsettle_cycles = 1\naverage_cycles = 2\n" + extra
    (tmp_path / "s.toml").write_text(text)
    out = tmp_path / "out"
    code = main(
        [
            "run",
            str(tmp_path / "s.toml"),
            "--out",
            str(out),
            "--master",
            "monolithic",
            "--quiet",
            "--no-figures",
        ]
    )
    assert code == 0
    assert len(json.loads((out / "summary.json").read_text())["iterations"]) == 2


@pytest.mark.slow
def test_a_misfire_with_short_windows_finishes_in_the_fmpy_master(tmp_path):
    """The co-simulation's stop time allows for discarded windows as the monolithic master
    does (the misfire's first windows are not steady and are measured again)."""
    (tmp_path / "m.toml").write_text(
        "[controller]\niterations = 2\nsettle_cycles = 2\naverage_cycles = 10\n"
        "[faults]\ncylinder = 4\nfactor = 0.0\n"
    )
    out = tmp_path / "out"
    assert (
        main(["run", str(tmp_path / "m.toml"), "--out", str(out), "--quiet", "--no-figures"]) == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["iterations"]) == 3 and 4 in summary["faults"]["saturated_cylinders"]
