"""The FMU build: validation, reproducibility, content-keyed cache, per-engine ports, bundle."""

import hashlib
import subprocess
import sys
import textwrap
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmus import build
from fmus.build import ADAPTERS, build_fmus


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_all_three_validate_without_any_message(built_fmus):
    assert list(built_fmus) == list(ADAPTERS)
    for name, path in built_fmus.items():
        assert validate_fmu(str(path)) == [], name


def test_model_description_declares_state_units_and_no_false_loops(built_fmus):
    md = read_model_description(str(built_fmus["PowerBalancePlant"]))
    assert md.coSimulation.canGetAndSetFMUstate and md.guid
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["flywheel_speed"].unit == "rad/s" and by_name["u[7]"].unit == "s"
    assert by_name["E_true[1]"].unit == "J" and by_name["mean_power"].unit == "W"
    # no output depends on an input in the same step: masters see no algebraic loop
    for md in (read_model_description(str(p)) for p in built_fmus.values()):
        assert md.outputs and all(u.dependencies == [] for u in md.outputs)
        assert {u.variable.name for u in md.initialUnknowns} >= {
            u.variable.name for u in md.outputs
        }


@pytest.mark.slow
def test_build_is_reproducible_byte_for_byte(built_fmus, tmp_path):
    again = build_fmus(cache_dir=tmp_path / "other-cache")
    for name in ADAPTERS:
        assert again[name] != built_fmus[name]
        assert digest(again[name]) == digest(built_fmus[name]), name
    with zipfile.ZipFile(again["PowerBalanceBalancer"]) as z:
        infos = z.infolist()
        assert [i.filename for i in infos] == sorted(i.filename for i in infos)
        assert {i.date_time for i in infos} == {build.ZIP_DATE}
        names = set(z.namelist())
        module = z.read("resources/slavemodule.txt").decode()
    package = f"powerbalance_{module.rpartition('_')[2]}"  # the build's own package
    assert module.startswith("PowerBalanceBalancer_") and len(package) == len("powerbalance_") + 16
    assert {
        f"resources/{package}/models/plant.py",
        f"resources/{package}/models/data/engines/w7l32.toml",
        f"resources/{package}/fmus/adapter.py",
        f"resources/{module}.py",
        "binaries/linux64/PowerBalanceBalancer.so",  # our loader (fmus/fmi2_shim.c)
        "binaries/linux64/PowerBalanceBalancer_pythonfmu.so",
    } <= names
    assert not any(n.startswith(("resources/models/", "resources/fmus/")) for n in names)
    assert not any("__pycache__" in n for n in names)


@pytest.mark.slow
def test_cache_is_reused_and_a_changed_source_rebuilds(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    first = build_fmus(cache_dir=cache)
    stamp = first["PowerBalancePlant"].stat().st_mtime_ns
    assert build_fmus(cache_dir=cache) == first
    assert first["PowerBalancePlant"].stat().st_mtime_ns == stamp  # not rebuilt
    extra = tmp_path / "note.py"
    extra.write_text("A = 1\n")
    sources = build._source_files()  # patched (private): a changed source without editing ours
    monkeypatch.setattr(build, "_source_files", lambda: sources + [("models/note.py", extra)])
    second = build_fmus(cache_dir=cache)
    assert second["PowerBalancePlant"].parent != first["PowerBalancePlant"].parent
    extra.write_text("A = 2\n")
    third = build_fmus(cache_dir=cache)
    assert third["PowerBalancePlant"].parent not in (
        first["PowerBalancePlant"].parent,
        second["PowerBalancePlant"].parent,
    )
    assert len([p for p in cache.iterdir() if p.is_dir()]) == 3


@pytest.mark.slow
def test_ports_follow_the_engine_and_slots(tmp_path):
    paths = build_fmus(tmp_path / "out", engine="w6l32", slots=3, cache_dir=tmp_path / "cache")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(
        f"{n}.fmu" for n in ADAPTERS
    )
    names = {
        n: [v.name for v in read_model_description(str(p)).modelVariables] for n, p in paths.items()
    }
    assert [v for v in names["PowerBalancePlant"] if v.startswith("u[")] == [
        f"u[{i}]" for i in range(1, 7)
    ]
    assert [v for v in names["PowerBalanceBalancer"] if v.startswith("E[")] == [
        f"E[{i}]" for i in range(1, 7)
    ]
    assert [v for v in names["PowerBalanceEncoders"] if v.startswith("cam_t")] == [
        "cam_t[1]",
        "cam_t[2]",
        "cam_t[3]",
    ]
    assert validate_fmu(str(paths["PowerBalanceEncoders"])) == []


def test_bad_build_choices_are_refused_before_building(tmp_path):
    with pytest.raises(ValueError, match="slots: must be an integer in"):
        build_fmus(cache_dir=tmp_path, slots=0)
    with pytest.raises(ValueError, match="no such engine file"):
        build_fmus(cache_dir=tmp_path, engine="w99")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_command_line_builds_into_a_folder(tmp_path):
    out = tmp_path / "fmus"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "fmus.build",
            "--out",
            str(out),
            "--cache-dir",
            str(tmp_path / "cache"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == [str(out / f"{n}.fmu") for n in ADAPTERS]
    bad = subprocess.run(
        [sys.executable, "-m", "fmus.build", "--out", str(out), "--engine", "nope"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "nope: no such engine file" in bad.stderr


@pytest.mark.slow
def test_fmu_runs_on_its_bundled_models_only(built_fmus, tmp_path):
    """In a fresh process that cannot import the repository's packages, the plant FMU
    imports its build's own package from its resources/, steps, and leaves the names
    `models` and `fmus` unused."""
    script = textwrap.dedent(f"""
        import sys
        sys.meta_path = [f for f in sys.meta_path if "editable" not in repr(f).lower()]
        sys.path = [p for p in sys.path if p not in ("", {str(build.FMUS_DIR.parent)!r})]
        from fmpy import simulate_fmu
        r = simulate_fmu({str(built_fmus["PowerBalancePlant"])!r}, stop_time=0.01, output_interval=0.002,
                         output=["flywheel_speed"])
        assert not {{"models", "fmus"}} & set(sys.modules), sorted(sys.modules)
        print(next(m.__file__ for n, m in sys.modules.items() if n.endswith(".models.plant")))
        print(len(r), r["flywheel_speed"][-1])
    """)
    run = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr
    where, result = run.stdout.splitlines()[-2:]
    assert "/resources/powerbalance_" in where and where.endswith("/models/plant.py")
    assert not where.startswith(str(build.FMUS_DIR.parent))
    n, speed = result.split()
    assert int(n) == 6 and 70 < float(speed) < 85
