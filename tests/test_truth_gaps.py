"""The truth where it was still missing: the true spread of fault scenarios judged over the
cylinders the balancer may move, the sweep's figures leading with the true reduction, and
the derived cut-off shown by `scenarios --show`."""

import json
import tomllib

import numpy as np
import pytest

from models.engine_data import load_engine
from models.engine_settings import default_cutoff_order, default_cutoff_reason
from orchestrator.cli import main
from orchestrator.results import IterationResult, RunResult
from orchestrator.run_case import build_case
from orchestrator.scenario import load_scenario, scenario_names
from orchestrator.sweep_results import plot_figures, report

E_BAR = 100e3


def _result(E_true_first, E_true_last, saturated=()):
    """A seven-cylinder RunResult of two iterations with the true work given [J]."""
    its = tuple(
        IterationResult(k, np.asarray(T, float), np.asarray(T, float), np.full(7, 1.6e-3))
        for k, T in enumerate((E_true_first, E_true_last))
    )
    faults = {"saturated_cylinders": list(saturated)} if saturated else None
    return RunResult(
        "case", "monolithic", "w7l32", (1, 4, 7, 6, 5, 2, 3), 750.0, "diagonal", 0.8, its,
        None, 10.0, 1.0, faults=faults,
    )  # fmt: skip


MISFIRE_0 = E_BAR * np.array([1.05, 0.96, 1.04, 0.10, 0.94, 1.04, 0.97])
MISFIRE_1 = E_BAR * np.array([1.10, 1.10, 1.10, 0.10, 1.10, 1.10, 1.10])


def test_a_saturated_cylinder_is_left_out_of_the_true_spread_that_judges_the_run():
    r = _result(MISFIRE_0, MISFIRE_1, saturated=[4])
    keep = np.arange(7) != 3
    assert r.true_std_reduction_unsaturated == 1.0  # the six others equal
    all7 = 1 - np.std(MISFIRE_1) / np.std(MISFIRE_0)
    assert r.true_std_reduction == pytest.approx(all7, rel=1e-12) and all7 < 0.1
    assert r.true_spread_movable(0) == pytest.approx(
        np.std(MISFIRE_0[keep]) / MISFIRE_0[keep].mean(), rel=1e-12
    )
    assert r.true_spread_worse is False
    s = r.summary()
    assert s["true_std_reduction_unsaturated"] == 1.0 and s["true_std_reduction"] == all7
    assert s["true_spread_verdict"].startswith(
        "true cylinder-work spread over the 6 unsaturated cylinders (4 saturated) "
        f"{r.true_spread_movable(0):.2%} -> 0.00% of their mean (reduction 100.0%; "
        f"all 7 cylinders: reduction {all7:.1%})"
    )
    # the six others spread further while the saturated one makes all seven look better
    worse = MISFIRE_1.copy()
    worse[[0, 1]] = E_BAR * np.array([0.90, 1.30])
    worse[3] = E_BAR * 0.9
    r = _result(MISFIRE_0, worse, saturated=[4])
    assert r.true_std_reduction > 0.5 and r.true_std_reduction_unsaturated < 0
    assert r.true_spread_worse is True
    assert r.true_spread_verdict().startswith("WORSE: the balancing left the true")
    # without saturated cylinders: the same as over all
    r = _result(MISFIRE_0, MISFIRE_1)
    assert r.true_std_reduction_unsaturated == r.true_std_reduction


@pytest.mark.parametrize("master", ["monolithic", "fmpy"])
@pytest.mark.slow
def test_misfire_reports_the_true_spread_of_the_unsaturated_cylinders(master, tmp_path, capsys):
    """The misfire scenario, windows shortened: cylinder 4 is held as saturated and the six
    others are balanced for real, which the summary, the table and the last line say."""
    text = load_scenario("misfire").source
    scenario = tmp_path / "misfire.toml"
    controller = "[controller]\niterations = 3\nsettle_cycles = 5\naverage_cycles = 10\n"
    scenario.write_text(open(text).read() + controller)
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--master", master, "--out", str(out), "--no-figures"]) == 0
    lines = capsys.readouterr().out.rstrip().splitlines()
    s = json.loads((out / "summary.json").read_text())
    assert s["faults"]["saturated_cylinders"] == [4]
    T0, T1 = (np.asarray(s["iterations"][k]["E_true_J"]) for k in (0, -1))
    keep = np.arange(7) != 3
    red = 1 - np.std(T1[keep]) / np.std(T0[keep])
    assert s["true_std_reduction_unsaturated"] == pytest.approx(red, rel=1e-12)
    assert red > 0.8 and s["true_std_reduction"] < 0.1  # all seven: cylinder 4 stays at 0
    assert s["true_spread_worse"] is False
    unsat = s["faults"]["true_std_unbalance_unsaturated_J"]
    assert unsat[-1] == pytest.approx(np.std(T1[keep]), rel=1e-12)
    assert lines[-1] == s["true_spread_verdict"]
    assert "over the 6 unsaturated cylinders (4 saturated)" in lines[-1]
    assert any(
        line.startswith(f"TRUE std reduction {red:.1%} over the unsaturated cylinders")
        for line in lines
    )


def test_the_sweep_figures_draw_the_true_reduction_first(tmp_path, monkeypatch):
    drawn = []
    monkeypatch.setattr(
        "orchestrator.figures.save_png", lambda fig, path, dpi=0: drawn.append((fig, path)) or path
    )
    rows = [
        {"status": "ok", "controller.mu": mu, "true_std_reduction": t, "std_reduction": e}
        for mu, t, e in ((0.5, 0.61, 0.97), (0.8, 0.72, 0.98), (1.0, 0.55, 0.99))
    ] + [{"status": "failed", "controller.mu": 1.2}]
    files = plot_figures(rows, ["controller.mu"], tmp_path)
    assert [p.name for p in files] == [
        "reduction_distribution.png",
        "reduction_vs_controller.mu.png",
    ]
    (hist, _), (against, _) = drawn
    legend = [t.get_text() for t in hist.axes[0].get_legend().get_texts()]
    assert legend[0] == "TRUE cylinder work E_true" and legend[1] == "median 0.610"
    assert legend[2].startswith("estimate") and legend[3] == "median 0.980"
    true_ax, est_ax = against.axes
    assert "TRUE" in true_ax.get_ylabel() and "estimate" in est_ax.get_ylabel()
    np.testing.assert_array_equal(true_ax.lines[0].get_ydata(), [0.61, 0.72, 0.55])
    np.testing.assert_array_equal(est_ax.lines[0].get_ydata(), [0.97, 0.98, 0.99])

    # a sweep of a plant without true work: the estimate alone, labelled as such
    drawn.clear()
    for r in rows:
        r.pop("true_std_reduction", None)
    plot_figures(rows, ["controller.mu"], tmp_path)
    legend = [t.get_text() for t in drawn[0][0].axes[0].get_legend().get_texts()]
    assert legend[0].startswith("estimate") and len(drawn[1][0].axes) == 1


@pytest.mark.parametrize("name", scenario_names())
def test_scenarios_show_prints_the_derived_cut_off_in_valid_toml(name, tmp_path, capsys):
    assert main(["scenarios", "--show", name]) == 0
    text = capsys.readouterr().out
    scenario = load_scenario(name)
    cutoff = build_case(scenario, tmp_path).balancer.estimator.cutoff_order
    line = next(line for line in text.splitlines() if "cutoff_order =" in line)
    if scenario.controller.cutoff_order is None:
        engine = scenario.engine.engine_data()
        assert cutoff == default_cutoff_order(engine)
        assert line.startswith(f"# cutoff_order = {cutoff!r} ")
        assert (
            f"# low-pass cut-off of the torque estimate (stage 2) [order]; unset, derived from {engine.name}: the highest half order below "
            in line
        )
    else:
        assert line.startswith(f"cutoff_order = {cutoff!r} ")
    shown = tmp_path / "shown.toml"
    shown.write_text(text)
    assert (
        "cutoff_order" not in tomllib.loads(text)["controller"] or scenario.controller.cutoff_order
    )
    assert load_scenario(shown).controller.cutoff_order == scenario.controller.cutoff_order


def test_the_cut_off_reason_names_what_limits_it():
    for name, reason in (
        ("w7l32", "below its ignition order 3.5 (first crankshaft mode at order 4.73)"),
        ("w6l32", "below its ignition order 3 (first crankshaft mode at order 5.35)"),
        ("w9l32", "below 0.8 x its first crankshaft mode (order 3.94)"),
    ):
        assert default_cutoff_reason(load_engine(name)) == f"the highest half order {reason}"


def test_the_sweep_report_leads_with_the_truth_and_names_the_unsaturated_reduction(tmp_path):
    rows = [
        {"status": "ok", "index": i, "run_key": str(i), "std_reduction": e,
         "true_std_reduction": t, "true_std_reduction_unsaturated": u, "true_spread_worse": w}
        for i, (t, u, e, w) in enumerate(((0.016, 0.996, 0.016, False), (0.9, 0.9, 0.98, False)))
    ]  # fmt: skip
    lines = report(rows, ["0", "1"], [], tmp_path).splitlines()
    assert lines[1].startswith("TRUE std reduction: median 0.458, min 0.016, max 0.900; 0 of 2")
    assert lines[2] == (
        "TRUE std reduction over the unsaturated cylinders (what judges a run): median 0.948, "
        "min 0.900, max 0.996"
    )
    assert lines[3].startswith("std_reduction (estimate): median 0.498")
    for r in rows:
        r["true_std_reduction_unsaturated"] = r["true_std_reduction"]
    assert "unsaturated" not in report(rows, ["0", "1"], [], tmp_path)
