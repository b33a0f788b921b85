"""Issue 13, orchestrator side: runs are judged by the true cylinder-work spread (the plant's
E_true), the estimate is chosen per scenario, and settings that cannot work on the engine
are refused before the first step, naming the scenario key."""

import json
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from fmus.ports import BALANCER_STATE_CODES
from models.errors import ModelError
from orchestrator.cli import main
from orchestrator.errors import InputError
from orchestrator.fmu_parameters import fmu_parameters
from orchestrator.run import run_scenario
from orchestrator.run_case import build_case
from orchestrator.scenario import load_scenario, scenario_from_dict

SHORT = {"iterations": 3, "settle_cycles": 1, "average_cycles": 4}
# the second engine balanced with the paper's flywheel estimate: the estimate's spread
# falls by 88 % while the true spread grows from 4.27 % to 5.44 % of the mean (monolithic)
W6_FLYWHEEL = f"""
[engine]
data = "w6l32"
[injectors]
gain = [1.05, 0.96, 1.04, 0.97, 0.94, 1.04]
[controller]
estimate = "flywheel"
iterations = {SHORT["iterations"]}
settle_cycles = {SHORT["settle_cycles"]}
average_cycles = {SHORT["average_cycles"]}
"""


def _run(tmp_path: Path, text: str, *args: str, name: str = "case"):
    """`powerbalance run` of the scenario `text`; (exit code, stdout lines, stderr, summary)."""
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(text)
    out = tmp_path / f"out-{name}"
    return main(["run", str(scenario), "--out", str(out), "--no-figures", *args]), out


@pytest.mark.slow
def test_a_run_that_leaves_the_true_spread_larger_says_so(tmp_path, capsys):
    code, out = _run(tmp_path, W6_FLYWHEEL, "--master", "monolithic", name="w6-flywheel")
    stdout, _ = capsys.readouterr()
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["controller"]["estimate"] == "flywheel"
    assert s["estimate_std_reduction"] == s["std_reduction"] > 0.8  # the estimate: a success
    assert s["true_std_reduction"] < -0.2  # the cylinders: 27 % worse
    assert s["true_spread_worse"] is True
    spread = [it["true_spread"] for it in s["iterations"]]
    assert spread[0] == pytest.approx(0.0427, abs=5e-5) and spread[-1] > 0.05
    last = stdout.rstrip().splitlines()[-1]
    assert last == s["true_spread_verdict"]
    assert last.startswith("WORSE: the balancing left the true cylinder-work spread larger")
    assert "4.27% -> 5.44% of the mean" in last

    # the same case on the corrected estimate (the default) is balanced for real
    code, out = _run(
        tmp_path, W6_FLYWHEEL.replace('"flywheel"', '"corrected"'), "--master", "monolithic"
    )
    capsys.readouterr()
    s = json.loads((out / "summary.json").read_text())
    assert code == 0 and s["true_spread_worse"] is False and s["true_std_reduction"] > 0.75


def test_quiet_run_still_says_the_true_spread_grew(tmp_path, capsys):
    code, out = _run(tmp_path, W6_FLYWHEEL, "--master", "monolithic", "--quiet")
    stdout, stderr = capsys.readouterr()
    assert code == 0 and stdout == ""
    s = json.loads((out / "summary.json").read_text())
    assert s["true_spread_worse"] is True and s["true_std_reduction"] < -0.2
    assert s["std_reduction"] > 0.8  # while the estimate reports success
    assert stderr.rstrip().splitlines()[-1].startswith("WORSE: the balancing left the true")


@pytest.mark.slow
@pytest.mark.parametrize("master", ["fmpy", "libcosim"])
def test_every_master_balances_the_estimate_the_scenario_names(master, tmp_path, capsys):
    """controller.estimate reaches the balancer FMU: the co-simulations give the monolithic
    numbers for the flywheel estimate (and so the same WORSE verdict)."""
    _, mono = _run(tmp_path, W6_FLYWHEEL, "--master", "monolithic", "--quiet", name="mono")
    code, out = _run(tmp_path, W6_FLYWHEEL, "--master", master, "--quiet", name=master)
    capsys.readouterr()
    a, b = (json.loads((d / "summary.json").read_text()) for d in (out, mono))
    assert code == 0 and a["controller"]["estimate"] == "flywheel"
    for x, y in zip(a["iterations"], b["iterations"]):
        np.testing.assert_allclose(x["E_J"], y["E_J"], rtol=1e-9)
        np.testing.assert_allclose(x["true_spread"], y["true_spread"], rtol=1e-9)
    assert a["true_spread_worse"] is b["true_spread_worse"] is True
    assert a["true_spread_verdict"] == b["true_spread_verdict"]


@pytest.mark.slow
def test_default_run_reports_true_fields_that_agree_with_the_recorded_E_true(tmp_path, capsys):
    """The defaults (corrected estimate, the paper engine) through the FMUs: summary.json's
    true fields are those of its E_true_J, and E_true_J is the mean of the plant's E_true
    recorded in timeseries.csv over each measurement window."""
    text = "[controller]\n" + "".join(f"{k} = {v}\n" for k, v in SHORT.items())
    text += "[cosim]\nrecord_interval_s = 0.004\n"  # every step: the window mean exactly
    code, out = _run(tmp_path, text, name="defaults")
    stdout, _ = capsys.readouterr()
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["controller"]["estimate"] == "corrected"
    ts = read_csv(out / "timeseries.csv")
    measuring = {n: c for c, n in BALANCER_STATE_CODES.items()}["measuring"]
    n = s["engine"]["cylinders"]
    for it in s["iterations"]:
        T = np.asarray(it["E_true_J"])
        assert it["true_std_unbalance_J"] == pytest.approx(np.std(T), rel=1e-12)
        assert it["true_spread"] == pytest.approx(np.std(T) / T.mean(), rel=1e-12)
        rows = (ts["balancer.iteration"] == it["k"]) & (ts["balancer.state"] == measuring)
        recorded = [ts[f"plant.E_true[{i}]"][rows].mean() for i in range(1, n + 1)]
        np.testing.assert_allclose(T, recorded, rtol=1e-12)
    T0, T3 = (np.asarray(s["iterations"][k]["E_true_J"]) for k in (0, -1))
    assert s["true_std_reduction"] == pytest.approx(1 - np.std(T3) / np.std(T0), rel=1e-12)
    # four-cycle windows: the true spread falls by about two thirds (98 % with the defaults)
    assert s["true_std_reduction"] > 0.5 and s["true_spread_worse"] is False
    lines = stdout.rstrip().splitlines()
    assert lines[-1] == s["true_spread_verdict"]
    assert lines[-1].startswith("true cylinder-work spread 6.72% -> ")
    header = next(i for i, line in enumerate(lines) if line.lstrip().startswith("k "))
    assert lines[header - 1].split("|")[0].strip() == "TRUE cylinder work E_true"


@pytest.mark.slow
def test_the_cut_off_is_derived_from_the_engine_and_reaches_the_balancer_fmu(tmp_path):
    for engine, cutoff in (("w7l32", 3.0), ("w6l32", 2.5), ("w9l32", 3.0)):
        sc = scenario_from_dict({"engine": {"data": engine}, "injectors": {"spread": 0.03}})
        case = build_case(sc, tmp_path)
        assert case.balancer.estimator.cutoff_order == cutoff
        params = fmu_parameters(case, None)["balancer"]
        assert params["cutoff_order"] == cutoff and params["estimate"] == "corrected"
    sc = scenario_from_dict({"controller": {"cutoff_order": 2.5, "estimate": "flywheel"}})
    params = fmu_parameters(build_case(sc, tmp_path), None)["balancer"]
    assert params["cutoff_order"] == 2.5 and params["estimate"] == "flywheel"


@pytest.mark.slow
def test_the_nine_cylinder_engine_runs_through_with_its_defaults(tmp_path, capsys):
    """The shipped w9l32 scenario (first crankshaft mode below ignition), windows shortened:
    it runs to its end and reduces the true spread."""
    text = load_scenario("w9l32").source
    scenario = Path(text).read_text() + "[controller]\n"
    scenario += "".join(f"{k} = {v}\n" for k, v in SHORT.items())
    code, out = _run(tmp_path, scenario, "--master", "monolithic", "--quiet", name="w9")
    assert code == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["engine"]["cylinders"] == 9 and len(s["iterations"]) == 4
    assert s["true_spread_worse"] is False and s["true_std_reduction"] > 0.5


@pytest.mark.parametrize(
    "toml, message",
    [
        (
            '[engine]\ndata = "w9l32"\n[injectors]\nspread = 0.03\n[controller]\ncutoff_order = 4.0',
            "controller.cutoff_order: 4.0 does not fit engine w9l32; allowed: below the first "
            "crankshaft mode at order 3.94",
        ),
        (
            "[controller]\ncutoff_order = 1.0",
            "controller.cutoff_order: 1.0 does not fit engine w7l32; allowed: >= 1.5",
        ),
        (
            '[controller]\nestimate = "flywhel"',
            "controller.estimate: must be one of 'corrected', 'flywheel', got 'flywhel'; "
            "did you mean 'flywheel'?",
        ),
    ],
)
def test_a_setting_that_cannot_work_is_refused_before_the_run_naming_its_key(
    toml, message, tmp_path, capsys
):
    code, out = _run(tmp_path, toml)
    _, err = capsys.readouterr()
    assert code == 2 and message in err and "Traceback" not in err
    assert not out.exists()  # refused before anything ran: no results folder


def test_an_input_refused_after_the_run_started_writes_failure_json(tmp_path, monkeypatch):
    """A model that refuses an input once the run has started: exit 2 (InputError) and
    failure.json with the rows so far, as for a simulation failure."""
    rows = np.zeros(3, dtype=[("time", float), ("plant.flywheel_speed", float)])
    rows["time"] = [0.0, 0.004, 0.008]

    def refuse(*_):
        exc = ModelError("torque_orders: holds harmonics up to 6")
        exc.result = rows
        raise exc

    monkeypatch.setattr("orchestrator.run.run_monolithic", refuse)
    with pytest.raises(InputError, match="torque_orders"):
        run_scenario(load_scenario("paper"), tmp_path, master="monolithic", progress=False)
    failure = json.loads((tmp_path / "failure.json").read_text())
    assert failure["exit_status"] == 2 and failure["rows"] == 3
    assert failure["error"] == "torque_orders: holds harmonics up to 6"
    assert len(read_csv(tmp_path / "timeseries.partial.csv")) == 3


def test_scenarios_show_documents_the_estimate_and_ships_both_methods(capsys):
    assert main(["scenarios", "--show", "paper"]) == 0
    out = capsys.readouterr().out
    line = next(line for line in out.splitlines() if line.startswith("estimate = "))
    assert 'estimate = "corrected"' in line and "corrected | flywheel" in line
    assert "# cutoff_order =" in out and "derived from" in out
    assert load_scenario("paper-flywheel").controller.estimate == "flywheel"
    assert load_scenario("paper").controller.estimate == "corrected"
    w9 = load_scenario("w9l32")
    assert w9.engine.data == "w9l32" and w9.controller.cutoff_order is None


@pytest.mark.slow
def test_the_papers_flywheel_method_balances_its_estimate_better_than_the_cylinders(tmp_path):
    """`paper-flywheel` (section 5.1 as published, monolithic): the flywheel estimate starts
    3 to 6 % of E_bar off in every cylinder and its spread falls by more than the paper's
    82 %, while the true spread, biased by the flexible shaft, falls by about two thirds
    (issue 13: 6.72 % -> 2.31 %); the verdict names both."""
    sc = load_scenario("paper-flywheel")
    r = run_scenario(sc, tmp_path, master="monolithic", progress=False, figures=False)
    E0 = r.iterations[0].E_J
    dev = np.abs(E0 / E0.mean() - 1)
    assert np.all((dev > 0.03) & (dev < 0.06))  # section 5.1: 3 to 6 % of E_bar
    assert r.std_reduction > 0.95
    assert 0.6 < r.true_std_reduction < 0.7 and not r.true_spread_worse
    assert r.iterations[0].true_spread == pytest.approx(0.0672, abs=5e-5)
    assert r.iterations[-1].true_spread == pytest.approx(0.0231, abs=5e-4)
    assert r.true_spread_verdict().startswith("true cylinder-work spread 6.72% -> 2.31%")
