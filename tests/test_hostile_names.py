"""Names that become paths (engine, scenario, sweep names) are refused with exit 2 when they
could leave their folder or break a file name (issue 17, item 1), and nothing is written
outside the working folder, even by `scenarios --show` or a validation."""

import re

import pytest

from models.engine_data import ENGINE_DIR
from models.file_names import name_problem
from orchestrator.cli import main

BAD_NAMES = [
    "/abs/path/victim",
    "../../x",
    "..",
    ".hidden",
    "a/b",
    "a\\b",
    'a"b',
    "a\x00b",
    "a\nb",
    "a\x7fb",
    "x" * 101,
    "",
]


def _toml_string(text: str) -> str:
    return (
        '"' + "".join(c if c.isalnum() or c in "/._-" else f"\\u{ord(c):04x}" for c in text) + '"'
    )


def _tree(folder):
    return sorted(p.relative_to(folder) for p in folder.rglob("*"))


@pytest.mark.parametrize("name", BAD_NAMES)
def test_name_problem_refuses_every_unsafe_name(name):
    assert name_problem(name) is not None


@pytest.mark.parametrize("name", ["w7l32", "w7l32-700rpm-stiff100", "paper_1.2+x", "x" * 100])
def test_name_problem_accepts_safe_names(name):
    assert name_problem(name) is None


@pytest.mark.parametrize("name", BAD_NAMES[:9])
@pytest.mark.parametrize("command", ["scenarios", "run"])
def test_an_engine_name_that_is_no_file_name_is_refused_before_any_write(
    name, command, tmp_path, monkeypatch, capsys
):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    text = (ENGINE_DIR / "w7l32.toml").read_text()
    text = re.sub(
        r"^name = .*$", lambda m: f"name = {_toml_string(name)}", text, count=1, flags=re.M
    )
    (work / "engine.toml").write_text(text)
    (work / "s.toml").write_text('[engine]\ndata = "engine.toml"\nspeed_rpm = 700\n')
    before = _tree(tmp_path)
    args = (
        ["scenarios", "--show", "s.toml"]
        if command == "scenarios"
        else ["run", "s.toml", "--master", "monolithic", "--quiet"]
    )
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "engine.name" in err and "Traceback" not in err
    assert _tree(tmp_path) == before  # nothing written, inside or outside


@pytest.mark.parametrize("name", ["..", "../../x", "/tmp/x", "a\\\\b"])
def test_a_scenario_name_that_is_no_file_name_is_refused(name, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(f'name = "{name}"\n')
    assert main(["run", "s.toml", "--master", "monolithic", "--quiet"]) == 2
    assert "name: must be" in capsys.readouterr().err
    assert _tree(tmp_path) == [__import__("pathlib").Path("s.toml")]


@pytest.mark.parametrize("name", ["..", "../x", "a/b", "x" * 90])
def test_a_sweep_name_that_is_no_file_name_is_refused(name, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "w.toml").write_text(
        f'[sweep]\nscenario = "paper"\nname = "{name}"\n[grid]\ncontroller.mu = [0.5]\n'
    )
    assert main(["sweep", "w.toml", "--workers", "0"]) == 2
    assert "sweep.name" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["w.toml"]
