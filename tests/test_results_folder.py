"""A run's results appear all at once (issue 17, item 3): written into a sibling folder and
put in place in one step; a run that does not complete, whenever it stops (also while it
writes its results), leaves the previous results as they were with failure.json beside
them and no temporary folder; --out is checked before the simulation; the sensitivity file
travels inside system.ssp."""

import json
import os
import zipfile

import pytest

import orchestrator.results_folder as rf
from orchestrator.cli import main
from orchestrator.cosim.signals import Terminated

SHORT = """
[controller]
iterations = 1
settle_cycles = 1
average_cycles = 2
"""


def _run(tmp_path, out, *extra, scenario=SHORT, master="monolithic"):
    (tmp_path / "short.toml").write_text(scenario)
    return main(
        [
            "run",
            str(tmp_path / "short.toml"),
            "--out",
            str(out),
            "--master",
            master,
            "--quiet",
            *extra,
        ]
    )


def _siblings(out):
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


@pytest.mark.parametrize("exchange", [True, False])
def test_results_folder_is_replaced_whole(tmp_path, monkeypatch, exchange):
    if not exchange:  # the two-rename fallback of systems without renameat2
        monkeypatch.setattr(rf, "_exchange", lambda a, b: False)
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("old")
    (out / "fig3_orders.png").write_text("old figure")
    folder = rf.ResultsFolder(out)
    (folder.staging / "summary.json").write_text("new")
    assert (out / "summary.json").read_text() == "old"  # nothing new visible before commit
    folder.commit()
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert (out / "summary.json").read_text() == "new" and _siblings(out) == []


@pytest.mark.slow
def test_no_figures_leaves_no_figures_of_the_previous_run(tmp_path):
    out = tmp_path / "out"
    assert _run(tmp_path, out) == 0
    assert (out / "fig2_work.png").is_file()
    first = (out / "summary.json").read_text()
    assert _run(tmp_path, out, "--no-figures") == 0
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "timeseries.csv"]
    assert (out / "summary.json").read_text() != first  # a new run (its wall time differs)
    assert _siblings(out) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_is_refused_before_the_simulation(tmp_path, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        assert _run(tmp_path, out) == 2
    finally:
        out.chmod(0o700)
    assert "--out" in capsys.readouterr().err


def test_a_read_only_parent_is_refused_before_the_simulation(tmp_path, monkeypatch, capsys):
    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(rf.tempfile, "mkdtemp", refuse)
    started = []
    monkeypatch.setattr("orchestrator.run.run_monolithic", lambda *a: started.append(1))
    assert _run(tmp_path, tmp_path / "out") == 2
    assert "--out: cannot write results beside" in capsys.readouterr().err and not started


@pytest.mark.parametrize("what", ["file", "foreign"])
def test_an_out_that_is_not_a_results_folder_is_refused(tmp_path, capsys, what):
    out = tmp_path / "out"
    if what == "file":
        out.write_text("mine")
    else:
        out.mkdir()
        (out / "thesis.tex").write_text("mine")
    assert _run(tmp_path, out) == 2
    assert "--out" in capsys.readouterr().err
    assert (out if what == "file" else out / "thesis.tex").read_text() == "mine"


def test_a_previous_vendor_plant_run_folder_takes_a_new_run(tmp_path):
    """A vendor plant's results hold sensitivity.json: the folder is a run's, replaced whole."""
    out = tmp_path / "out"
    out.mkdir()
    for name in ("summary.json", "timeseries.csv", "system.ssp", "sensitivity.json"):
        (out / name).write_text("{}")
    folder = rf.ResultsFolder(out)
    (folder.staging / "summary.json").write_text('{"new": true}')
    folder.commit()
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert json.loads((out / "summary.json").read_text()) == {"new": True}


@pytest.mark.parametrize("moment", ["write_results", "write_figures", "commit"])
@pytest.mark.slow
def test_a_signal_while_results_are_written_keeps_the_old_ones_or_puts_the_new(
    tmp_path, monkeypatch, capsys, moment
):
    out = tmp_path / "out"
    assert _run(tmp_path, out, "--no-figures") == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def interrupted(*args, **kwargs):
        raise Terminated(15)

    if moment == "commit":  # a signal during the commit is noted: the new results go in
        real = rf.ResultsFolder.commit

        def commit(self):
            os.kill(os.getpid(), 15)
            return real(self)

        monkeypatch.setattr(rf.ResultsFolder, "commit", commit)
    elif moment == "write_results":
        monkeypatch.setattr("orchestrator.run.write_results", interrupted)
    else:
        monkeypatch.setattr("orchestrator.figures.write_figures", interrupted)
    assert _run(tmp_path, out) == 143
    assert "Traceback" not in capsys.readouterr().err
    names = {p.name for p in out.iterdir()}
    if moment == "commit":
        assert "failure.json" not in names and "fig2_work.png" in names
        assert (out / "summary.json").read_bytes() != before["summary.json"]
    else:
        assert names == set(before) | {"failure.json"}
        for name, data in before.items():
            assert (out / name).read_bytes() == data
        assert json.loads((out / "failure.json").read_text())["exit_status"] == 143
    assert _siblings(out) == []


@pytest.mark.slow
def test_the_sensitivity_file_is_inside_system_ssp_never_in_out(tmp_path):
    out = tmp_path / "out"
    scenario = SHORT.replace("[controller]\n", '[controller]\nmethod = "full-A"\n')
    assert _run(tmp_path, out, "--no-figures", scenario=scenario, master="fmpy") == 0
    assert not (out / "sensitivity.npz").exists()
    with zipfile.ZipFile(out / "system.ssp") as z:
        assert "resources/sensitivity.npz" in z.namelist()
        ssv = z.read("resources/balancer.ssv").decode()
    assert 'value="resources/sensitivity.npz"' in ssv and str(tmp_path) not in ssv
