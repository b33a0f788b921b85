"""The `powerbalance` command line: exit codes, messages, and a short run end to end."""

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy.util import read_csv

from orchestrator.cli import main

SHORT = """
description = "one iteration, few cycles (test)"
[controller]
iterations = 1
settle_cycles = 1
average_cycles = 2
[cosim]
record_interval_s = 0.02
"""


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    "command", [[], ["run"], ["scenarios"], ["build"], ["validate"], ["compare"]]
)
def test_help_everywhere(command, capsys):
    code, out, _ = run_cli(command + ["--help"], capsys)
    assert code == 0 and "usage: powerbalance" in out


@pytest.mark.parametrize(
    "args",
    [
        [],
        ["frobnicate"],
        ["run", "--master", "simulink"],
        ["run", "--bogus"],
        ["validate"],
        ["compare"],
    ],
)
def test_usage_errors_exit_2(args, capsys):
    code, _, err = run_cli(args, capsys)
    assert code == 2 and "usage:" in err


def test_scenarios_lists_one_line_each(capsys):
    code, out, _ = run_cli(["scenarios"], capsys)
    names = [line.split()[0] for line in out.splitlines()]
    assert code == 0
    assert {
        "paper",
        "paper-full-A",
        "frequency-domain",
        "rigid-shaft",
        "ideal-sensors",
        "w6l32",
    } <= set(names)
    code, out, _ = run_cli(["scenarios", "--show", "paper"], capsys)
    assert code == 0 and 'method = "diagonal"' in out


@pytest.mark.slow
def test_bad_scenario_is_exit_2_with_every_problem_and_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nmu = 2.5\nmethd = 'full-A'\n")
    proc = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "run", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "controller.mu: must be in (0, 2), got 2.5" in proc.stderr
    assert "controller.methd: unknown key; did you mean 'method'?" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "results").exists()


def test_unknown_scenario_name_is_exit_2(capsys):
    code, _, err = run_cli(["run", "papr"], capsys)
    assert code == 2 and "did you mean 'paper'" in err


def test_validate_refuses_a_file_that_is_no_fmu(tmp_path, capsys):
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    code, out, _ = run_cli(["validate", junk, tmp_path / "absent.fmu"], capsys)
    assert code == 2 and "not a readable FMU" in out and "file not found" in out


@pytest.mark.slow
def test_build_then_validate_the_fmus(tmp_path, capsys):
    code, out, _ = run_cli(["build", "--out", tmp_path], capsys)
    fmus = sorted(tmp_path.glob("*.fmu"))
    assert code == 0 and [p.name for p in fmus] == [
        "PowerBalanceBalancer.fmu",
        "PowerBalanceEncoders.fmu",
        "PowerBalancePlant.fmu",
    ]
    code, out, _ = run_cli(["validate", *fmus], capsys)
    assert code == 0 and out.count(": ok") == 3


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """`powerbalance run` of a one-iteration scenario through the real FMUs (fmpy master)."""
    folder = tmp_path_factory.mktemp("short")
    scenario = folder / "short.toml"
    scenario.write_text(SHORT)
    out = folder / "results"
    code = main(["run", str(scenario), "--out", str(out), "--quiet"])
    return code, out


def test_run_end_to_end_writes_results_that_read_back(short_run):
    code, out = short_run
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"] == "short" and s["master"] == "fmpy"
    assert s["engine"]["cylinders"] == 7 and s["engine"]["firing_order"] == [1, 3, 5, 7, 6, 4, 2]
    assert [it["k"] for it in s["iterations"]] == [0, 1]
    E0, E1 = (np.array(it["E_J"]) for it in s["iterations"])
    # 50 % load of 3.5 MW at 750 rpm: about 40 kJ per cylinder and cycle at the flywheel
    assert 25e3 < E0.mean() < 60e3
    # one update with mu = 1 must reduce the unbalance
    assert s["iterations"][1]["std_unbalance_J"] < s["iterations"][0]["std_unbalance_J"]
    T0, T1 = (np.array(it["E_true_J"]) for it in s["iterations"])
    assert np.std(T1) < np.std(T0)  # the true unbalance falls too
    u0, u1 = (np.array(it["u"]) for it in s["iterations"])
    assert not np.allclose(u0, u1)
    assert s["simulated_time_s"] > 0 and s["real_time_factor"] > 0

    ts = read_csv(out / "timeseries.csv")
    assert ts.dtype.names[0] == "time" and len(ts) > 50
    assert np.allclose(np.diff(ts["time"]), 0.02)
    with zipfile.ZipFile(out / "system.ssp") as z:
        names = z.namelist()
    assert "SystemStructure.ssd" in names and sum(n.endswith(".fmu") for n in names) == 3
    assert (out / "fig2_work.png").is_file() and (out / "fig5_std.png").is_file()


@pytest.mark.parametrize("master", ["monolithic", "libcosim"])
@pytest.mark.slow
def test_every_master_gives_the_fmpy_result(master, short_run, tmp_path):
    """The FMU system in fmpy (Gauss-Seidel), in libcosim (Jacobi) and the models in one
    process follow the same communication step: the same work estimates and injections."""
    _, fmu_out = short_run
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    code = main(
        [
            "run",
            str(scenario),
            "--out",
            str(tmp_path / master),
            "--master",
            master,
            "--quiet",
            "--no-figures",
        ]
    )
    assert code == 0
    other = json.loads((tmp_path / master / "summary.json").read_text())
    fmu = json.loads((fmu_out / "summary.json").read_text())
    assert other["master"] == master
    for a, b in zip(other["iterations"], fmu["iterations"]):
        np.testing.assert_allclose(a["E_J"], b["E_J"], rtol=1e-9)
        np.testing.assert_allclose(a["u"], b["u"], rtol=1e-12)
        np.testing.assert_allclose(a["E_true_J"], b["E_true_J"], rtol=1e-9)
    np.testing.assert_allclose(other["orders"]["after_Nm"], fmu["orders"]["after_Nm"], rtol=1e-9)


@pytest.mark.slow
def test_a_vendor_plant_fmu_runs_through_its_port_map(tmp_path, capsys):
    """An engine maker's plant (C, own names and units: ms, deg, rpm) named in the scenario
    with its port map replaces ours; a wrong name in the map is refused before the run."""
    from models.cylinder import cylinder_tables, injection_for_fuel_s
    from models.engine_data import load_engine
    from tests.c_build import compiler
    from tests.vendor_plant.build import build_vendor_plant, plant_data, port_map

    if compiler() is None:
        pytest.skip("no system C compiler (cc/gcc)")
    engine = load_engine("w7l32")
    u0_ms = 1e3 * float(injection_for_fuel_s(cylinder_tables(engine, 0.5).fuel_ref_kg, engine))
    gains = [1.04, 0.97, 1.02, 0.98, 1.0, 1.03, 0.96]
    fmu = build_vendor_plant(tmp_path, plant_data(engine, 0.5, gains, u0_ms), 7, u0_ms)
    ports = ", ".join(f'"{k}" = "{v}"' for k, v in port_map(7).items())
    scenario = tmp_path / "vendor.toml"
    scenario.write_text(SHORT + f'[plant_fmu]\npath = "{fmu.name}"\nports = {{ {ports} }}\n')
    code = main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"])
    assert code == 0, capsys.readouterr().err
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [it["E_true_J"] for it in s["iterations"]] == [None, None]  # Cyl<n>_Wi not mapped
    # the torque orders are estimated again from the vendor's recorded shaft (deg, rpm)
    assert s["orders"]["order"] == [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    assert min(s["orders"]["before_Nm"]) > 0 and "vendor plant's recorded" in s["orders_note"]
    assert s["iterations"][1]["std_unbalance_J"] < s["iterations"][0]["std_unbalance_J"]

    scenario.write_text(
        SHORT + f'[plant_fmu]\npath = "{fmu.name}"\n'
        f"ports = {{ {ports.replace('FW_Speed', 'FW_Sped')} }}\n"
    )
    code, _, err = run_cli(["run", scenario, "--out", tmp_path / "bad"], capsys)
    assert code == 2 and "flywheel_speed (mapped to FW_Sped): missing" in err


@pytest.mark.slow
def test_the_paper_run_reduces_the_unbalance_by_at_least_82_percent(tmp_path):
    """The README's first command, `powerbalance run` (the paper scenario, fmpy master):
    the paper reports an 82 % reduction of std(E_n - E_bar) in simulation; the default
    corrected estimate reaches it in the cylinders' true work (issue 13: >= 90 %). The
    paper's 3 to 6 % initial unbalance of its flywheel estimate (section 5.1) is checked on
    `paper-flywheel` (tests/test_true_spread.py); the corrected estimate is the true work."""
    assert main(["run", "--out", str(tmp_path), "--quiet", "--no-figures"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["scenario"] == "paper" and len(s["iterations"]) == 5
    assert s["std_reduction"] >= 0.82
    assert s["true_std_reduction"] >= 0.9 and s["true_spread_worse"] is False
    T = [np.array(it["E_true_J"]) for it in s["iterations"]]
    # E is the shaft-corrected estimate by default (issue 13): it is the cylinders' true work
    # (the paper's 3 to 6 % of the flywheel estimate: tests/test_flexible_shaft.py)
    E0 = np.array(s["iterations"][0]["E_J"])
    np.testing.assert_allclose(E0, T[0], rtol=0, atol=0.003 * T[0].mean())
    assert abs(T[-1].sum() / T[0].sum() - 1) < 0.01  # decoupling: E_tot kept
