"""Inputs that gave tracebacks are refused with exit 2 naming the key or the file (issue
17, items 5, 6 and 9): deep TOML nesting, non-UTF-8 files, vendor FMUs with unsafe entries
or a binary of another class, huge sweeps, overflowing distributions, a corrupt row.json on
resume, `compare` of an incomplete summary or of a run without initial unbalance; and
summary.json never holds NaN."""

import json
import re
import zipfile

import numpy as np
import pytest

from models.engine_data import ENGINE_DIR
from orchestrator.cli import main
from orchestrator.fmu_archive import binary_problems, entry_problems
from orchestrator.results import IterationResult, RunResult, write_results
from orchestrator.sweep_store import is_complete, stored_row
from tests.fmus_faulty import build_faulty_fmu

W7L32_TEXT = (ENGINE_DIR / "w7l32.toml").read_text()


def _err(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("kind", ["scenario", "engine", "sweep"])
@pytest.mark.parametrize("text", [b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n", b"name = '\xff'\n"])
def test_deep_nesting_and_non_utf8_files_are_refused(kind, text, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(text)
    if kind == "scenario":
        args = ["scenarios", "--show", str(bad)]
    elif kind == "engine":
        (tmp_path / "s.toml").write_text('[engine]\ndata = "bad.toml"\n')
        args = ["scenarios", "--show", str(tmp_path / "s.toml")]
    else:
        args = ["sweep", str(bad), "--workers", "0"]
    assert main(args) == 2
    assert "bad.toml" in _err(capsys)


@pytest.mark.parametrize(
    "name", ["/etc/passwd", "../x.py", "a\\b.so", "C:/x", "ok/../../x", "a\x01b"]
)
def test_archive_entries_that_leave_the_unpack_folder_are_named(name):
    assert entry_problems(["modelDescription.xml", name])


@pytest.mark.parametrize(
    "head, phrase",
    [
        (b"MZ\x90\x00" + bytes(60), "not an ELF"),
        (b"\x7fELF\x01\x01" + bytes(58), "32-bit"),
        (b"\x7fELF\x02\x01" + bytes(12) + (40).to_bytes(2, "little") + bytes(44), "machine 40"),
    ],
)
def test_a_binary_of_another_class_is_named(head, phrase):
    assert phrase in " ".join(binary_problems(head, "binaries/linux64/x.so"))


@pytest.fixture(scope="module")
def unsafe_fmus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("unsafe")
    good = build_faulty_fmu(tmp / "good")
    out = {}
    for case, extra in {
        "absolute": ("/tmp/powerbalance-evil.txt", b"x"),
        "backslash": ("resources\\evil.txt", b"x"),
        "wrong class": ("binaries/linux64/FtFaulty.so", b"\x7fELF\x01\x01" + bytes(58)),
    }.items():
        dest = tmp / f"{case.replace(' ', '_')}.fmu"
        with zipfile.ZipFile(good) as zin, zipfile.ZipFile(dest, "w") as zout:
            for item in zin.infolist():
                if item.filename != extra[0]:
                    zout.writestr(item, zin.read(item.filename))
            zout.writestr(extra[0], extra[1])
        out[case] = dest
    return out


@pytest.mark.parametrize("case", ["absolute", "backslash", "wrong class"])
def test_validate_and_run_refuse_an_unsafe_vendor_fmu(unsafe_fmus, case, tmp_path, capsys):
    path = unsafe_fmus[case]
    assert main(["validate", str(path)]) == 2
    out = capsys.readouterr().out
    assert "problem(s)" in out and ("entry" in out or "32-bit" in out)
    (tmp_path / "v.toml").write_text(f'[plant_fmu]\npath = "{path}"\n')
    assert main(["run", str(tmp_path / "v.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "plant_fmu.path" in _err(capsys)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "body, phrase",
    [
        (
            "draws = 1000000\nseed = 1\n[random]\ninjectors.spread = "
            '{ distribution = "uniform", low = 0.0, high = 0.1 }\n',
            "at most 100000",
        ),
        (
            "[grid]\ncontroller.mu = ["
            + ", ".join(["0.5"] * 400)
            + "]\ncontroller.iterations = ["
            + ", ".join(["1"] * 400)
            + "]\n",
            "at most 100000",
        ),
        (
            "draws = 2\nseed = 1\n[random]\ninjectors.spread = "
            '{ distribution = "uniform", low = -1.7e308, high = 1.7e308 }\n',
            "overflows",
        ),
        (
            "draws = 2\nseed = 1\n[random]\nsensors.seed = "
            '{ distribution = "integers", low = 0, high = 100000000000000000000 }\n',
            "64-bit",
        ),
        ("run_time_limit_s = -1\n", "run_time_limit_s"),
    ],
)
def test_sweeps_beyond_their_limits_are_refused_before_anything_runs(
    body, phrase, tmp_path, capsys
):
    head, _, rest = body.partition("[")
    rest = "[" + rest if rest else ""
    (tmp_path / "w.toml").write_text(f'[sweep]\nscenario = "paper"\n{head}{rest}')
    assert main(["sweep", str(tmp_path / "w.toml"), "--workers", "0"]) == 2
    assert phrase in _err(capsys)


@pytest.mark.parametrize(
    "text", ["[1, 2", "[1, 2]", '{"status": "ok"}', '{"status": "ok", "run_key": "k"}']
)
def test_a_corrupt_row_json_is_run_again_not_a_traceback(text, tmp_path):
    folder = tmp_path / "runs" / "k"
    folder.mkdir(parents=True)
    (folder / "row.json").write_text(text)
    (folder / "summary.json").write_text("{}")
    assert not is_complete(tmp_path, "k")
    run = type("Run", (), {"key": "k", "index": 3, "params": {"controller.mu": 0.5}})()
    row = stored_row(tmp_path, run)
    assert row["index"] == 3 and row["controller.mu"] == 0.5


def _result(E0, E1):
    its = tuple(
        IterationResult(k, np.asarray(E, float), None, np.full(len(E), 1e-3))
        for k, E in enumerate((E0, E1))
    )
    return RunResult(
        "one",
        "monolithic",
        "e1",
        tuple(range(1, len(E0) + 1)),
        750.0,
        "diagonal",
        1.0,
        its,
        None,
        1.0,
        0.0,
    )


def test_a_run_without_initial_unbalance_writes_json_without_nan_and_compares(tmp_path, capsys):
    write_results(_result([40e3], [40e3]), tmp_path / "one")
    text = (tmp_path / "one" / "summary.json").read_text()
    summary = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in summary.json"))
    assert summary["std_reduction"] is None and summary["real_time_factor"] is None
    assert main(["compare", str(tmp_path / "one"), "--out", str(tmp_path / "c.png")]) == 0
    assert "n/a" in capsys.readouterr().out


@pytest.mark.parametrize("damage", ["not utf-8", "no iterations keys", "not a table"])
def test_compare_refuses_an_unreadable_or_incomplete_summary(damage, tmp_path, capsys):
    write_results(_result([40e3, 41e3], [40.5e3, 40.6e3]), tmp_path / "r")
    path = tmp_path / "r" / "summary.json"
    s = json.loads(path.read_text())
    if damage == "not utf-8":
        path.write_bytes(b'{"scenario": "\xff"}')
    elif damage == "no iterations keys":
        s["iterations"] = [{"k": 0}]
        path.write_text(json.dumps(s))
    else:
        path.write_text("[1]")
    assert main(["compare", str(tmp_path / "r"), "--out", str(tmp_path / "c.png")]) == 2
    assert "summary.json" in _err(capsys)


@pytest.mark.parametrize("speed", ["0.0", "-0.0", "nan", "inf"])
def test_an_engine_speed_of_zero_is_refused_not_a_division_by_zero(speed, tmp_path, capsys):
    # found by studies/hostile_inputs.py (engine case 365): the coupling damping divided by it
    text = re.sub(r"^speed_rpm = .*$", f"speed_rpm = {speed}", W7L32_TEXT, count=1, flags=re.M)
    (tmp_path / "e.toml").write_text(text)
    (tmp_path / "s.toml").write_text('[engine]\ndata = "e.toml"\n')
    assert main(["scenarios", "--show", str(tmp_path / "s.toml")]) == 2
    assert "engine.speed_rpm" in _err(capsys)
