"""Results folder: summary.json fields, fmpy-readable CSV, SSP copy, figures, compare."""

import json
import zipfile

import numpy as np
import pytest
from fmpy.util import read_csv

from orchestrator.cli import main
from orchestrator.compare import compare
from orchestrator.errors import InputError
from orchestrator.figures import FIGURES, write_figures
from orchestrator.results import (
    SUMMARY_FIELDS,
    TRUE_FIELDS,
    IterationResult,
    OrderMagnitudes,
    RunResult,
    read_summary,
    write_results,
)

SUMMARY_KEYS = {
    "scenario",
    "engine",
    "controller",
    "master",
    "iterations",
    "std_reduction",
    "orders",
    "simulated_time_s",
    "wall_time_s",
    "real_time_factor",
    "true_std_reduction",
    "true_std_reduction_unsaturated",
    "orders_note",
    "true_spread_worse",
    "true_spread_verdict",
    "estimate_std_reduction",
}
ITERATION_KEYS = {
    "k",
    "E_J",
    "E_true_J",
    "u",
    "std_unbalance_J",
    "total_work_J",
    "true_std_unbalance_J",
    "true_spread",
}


def synthetic(
    tmp_path, name="synthetic", factor=0.5, timeseries=True, true_factor=None
) -> RunResult:
    """Four iterations whose estimate's spread shrinks by `factor` per iteration; the true
    work is the estimate x 1.01, or (with `true_factor`) has its own spread, 2 % of the mean
    at k = 0, scaled by `true_factor` per iteration."""
    """A 7-cylinder run whose unbalance shrinks by `factor` per iteration."""
    rng = np.random.default_rng(1)
    e0 = rng.standard_normal(7)
    e0 -= e0.mean()
    its = []
    for k in range(4):
        E = 40e3 * (1 + 0.04 * factor**k * e0)
        E_true = E * 1.01 if true_factor is None else 41e3 * (1 + 0.02 * true_factor**k * e0[::-1])
        its.append(IterationResult(k, E, E_true, np.full(7, 1e-3) * (1 - 0.01 * k)))
    t = np.arange(0, 1.0, 0.01)
    ts = None
    if timeseries:
        ts = np.zeros(
            t.size,
            dtype=[("time", float), ("plant.flywheel_speed", float), ("balancer.iteration", float)],
        )
        ts["time"] = t
        ts["plant.flywheel_speed"] = 78.54 + 0.1 * np.sin(2 * np.pi * 6.25 * t)
        ts["balancer.iteration"] = np.floor(4 * t)
    ssp = tmp_path / "made.ssp"
    with zipfile.ZipFile(ssp, "w") as z:
        z.writestr("SystemStructure.ssd", "<ssd/>")
    orders = OrderMagnitudes(
        np.arange(0.5, 3.5, 0.5), np.linspace(3e3, 1e3, 6), np.linspace(2e3, 0.5e3, 6)
    )
    return RunResult(
        name,
        "fmpy",
        "w7l32",
        (1, 3, 5, 7, 6, 4, 2),
        750.0,
        "diagonal",
        0.5,
        tuple(its),
        orders,
        12.0,
        4.0,
        ts,
        ssp,
    )


def test_summary_has_exactly_the_listed_fields(tmp_path):
    r = synthetic(tmp_path)
    write_results(r, tmp_path / "out")
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert set(s) == SUMMARY_KEYS == set(SUMMARY_FIELDS) | set(TRUE_FIELDS)
    assert s["engine"] == {
        "name": "w7l32",
        "cylinders": 7,
        "firing_order": [1, 3, 5, 7, 6, 4, 2],
        "speed_rpm": 750.0,
    }
    assert s["controller"] == {"method": "diagonal", "estimate": "corrected", "mu": 0.5}
    assert [set(it) for it in s["iterations"]] == [ITERATION_KEYS] * 4
    assert set(s["orders"]) == {"order", "before_Nm", "after_Nm"}
    assert s["real_time_factor"] == pytest.approx(3.0)
    # std from E_J, reduction 1 - 0.5**3 by construction
    E0 = np.array(s["iterations"][0]["E_J"])
    assert s["iterations"][0]["std_unbalance_J"] == pytest.approx(np.std(E0 - E0.mean()))
    assert s["iterations"][0]["total_work_J"] == pytest.approx(E0.sum())
    assert s["std_reduction"] == s["estimate_std_reduction"] == pytest.approx(1 - 0.5**3)
    # the true fields from E_true (the estimate x 1.01 here: the same reduction)
    T0 = np.array(s["iterations"][0]["E_true_J"])
    assert s["iterations"][0]["true_std_unbalance_J"] == pytest.approx(np.std(T0))
    assert s["iterations"][0]["true_spread"] == pytest.approx(np.std(T0) / T0.mean())
    assert s["true_std_reduction"] == pytest.approx(1 - 0.5**3)
    assert s["true_spread_worse"] is False
    assert s["true_spread_verdict"].startswith("true cylinder-work spread")
    assert not list((tmp_path / "out").glob(".*tmp"))


def test_a_larger_true_spread_is_reported_although_the_estimate_fell(tmp_path):
    """The estimate's spread falls by 87.5 % while the true spread grows 1.5x per iteration:
    summary.json flags it, the verdict says WORSE, compare marks it."""
    r = synthetic(tmp_path, "worse", factor=0.5, true_factor=1.5)
    assert r.std_reduction == pytest.approx(1 - 0.5**3)
    assert r.true_std_reduction == pytest.approx(1 - 1.5**3)  # -237.5 %
    s = r.summary()
    assert s["true_spread_worse"] is True
    spreads = [it["true_spread"] for it in s["iterations"]]
    assert spreads[0] == pytest.approx(0.02 * np.std(np.random.default_rng(1).standard_normal(7)))
    assert np.all(np.diff(spreads) > 0)  # std/mean of E_true, 2 % x 1.5^k of std(e0)
    assert s["true_spread_verdict"].startswith("WORSE: the balancing left the true")
    assert "237.5% larger" in s["true_spread_verdict"]
    write_results(r, tmp_path / "worse")
    table = compare([tmp_path / "worse"], tmp_path / "cmp.png")
    assert "-237.5% WORSE" in table.splitlines()[2]


def test_a_plant_without_true_work_gives_null_true_fields(tmp_path):
    r = synthetic(tmp_path)
    its = tuple(IterationResult(it.k, it.E_J, None, it.u_s) for it in r.iterations)
    s = RunResult(
        *[
            getattr(r, f)
            for f in (
                "scenario",
                "master",
                "engine_name",
                "firing_order",
                "speed_rpm",
                "method",
                "mu",
            )
        ],
        its,
        None,
        1.0,
        1.0,
    ).summary()
    assert s["true_std_reduction"] is None and s["true_spread_worse"] is None
    assert s["iterations"][0]["true_spread"] is None
    assert "estimate only" in s["true_spread_verdict"]
    assert s["estimate_std_reduction"] == pytest.approx(1 - 0.5**3)


def test_csv_reads_back_with_fmpy_and_ssp_is_a_copy(tmp_path):
    r = synthetic(tmp_path)
    write_results(r, tmp_path / "out")
    back = read_csv(tmp_path / "out" / "timeseries.csv")
    assert back.dtype.names == r.timeseries.dtype.names
    for name in back.dtype.names:
        np.testing.assert_array_equal(back[name], r.timeseries[name])
    assert (tmp_path / "out" / "system.ssp").read_bytes() == r.system_ssp.read_bytes()


@pytest.mark.slow
def test_figures_are_drawn(tmp_path):
    r = synthetic(tmp_path)
    paths = write_figures(r.summary(), tmp_path)
    assert [p.name for p in paths] == list(FIGURES)
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_fig2_draws_the_true_work_beside_the_estimate(tmp_path, monkeypatch):
    """Fig. 2 shows the cylinders' true work (dashed) beside the estimate the balancer
    equalised (solid) where the plant gives it, and the estimate alone where it does not."""
    from orchestrator import figures

    drawn = []
    monkeypatch.setattr(figures, "save_png", lambda fig, path: drawn.append(fig.axes[0]))
    summary = synthetic(tmp_path).summary()
    figures.fig2_work(summary, tmp_path / "a.png")
    n_cyl = len(summary["iterations"][0]["E_J"])
    styles = [line.get_linestyle() for line in drawn[-1].lines]
    assert styles.count("--") == n_cyl and styles.count("-") == n_cyl + 1  # + the 1.0 line
    true = drawn[-1].lines[1].get_ydata()
    expected = [np.asarray(it["E_true_J"]) for it in summary["iterations"]]
    np.testing.assert_allclose(true, [e[0] / e.mean() for e in expected])
    for it in summary["iterations"]:
        it["E_true_J"] = None
    figures.fig2_work(summary, tmp_path / "b.png")
    assert [line.get_linestyle() for line in drawn[-1].lines].count("--") == 0
    assert "estimate" in drawn[-1].get_title()


@pytest.mark.slow
def test_compare_table_and_exit_codes(tmp_path, capsys):
    for name, factor in (("a", 0.5), ("b", 0.2)):
        write_results(synthetic(tmp_path, name, factor), tmp_path / name)
    table = compare([tmp_path / "a", tmp_path / "b"], tmp_path / "cmp.png")
    lines = table.splitlines()
    assert lines[0].split()[:3] == ["run", "scenario", "master"]
    assert "87.5%" in lines[2] and "99.2%" in lines[3]
    assert (tmp_path / "cmp.png").stat().st_size > 10_000
    assert (
        main(
            ["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "c.png")]
        )
        == 0
    )
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "nothing")]) == 2
    assert "not a results folder" in capsys.readouterr().err


def test_read_summary_refuses_a_folder_without_one(tmp_path):
    with pytest.raises(InputError, match="not a results folder"):
        read_summary(tmp_path)
    (tmp_path / "summary.json").write_text('{"scenario": "x"}')
    with pytest.raises(InputError, match="not a powerbalance summary .missing engine, "):
        read_summary(tmp_path)


@pytest.mark.slow
def test_a_failure_while_plotting_leaves_the_earlier_figures_intact(tmp_path, monkeypatch):
    """Figures are written under a temporary name and renamed: a run whose plotting fails
    half-way through writing a file leaves the earlier run's figure as it was, no stray file."""
    import matplotlib.figure

    first = [p.read_bytes() for p in write_figures(synthetic(tmp_path).summary(), tmp_path)]
    save = matplotlib.figure.Figure.savefig

    def failing(fig, fname, **kw):
        with open(fname, "wb") as f:  # a partial file, then the failure
            f.write(b"\x89PNG partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        write_figures(synthetic(tmp_path, factor=0.2).summary(), tmp_path)
    assert [(tmp_path / n).read_bytes() for n in FIGURES] == first
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".png") == sorted(FIGURES)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", save)
    second = write_figures(synthetic(tmp_path, factor=0.2).summary(), tmp_path)
    assert [p.read_bytes() for p in second] != first  # a good run replaces them
