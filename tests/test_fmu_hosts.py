"""Our FMUs in hosts other than this project's master: a plain C program, fmpy with a C-level
logger, several builds and another maker's Python FMU in one process (issue 15)."""

import math
import re
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from fmpy import calloc, extract, free, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Error,
)

from fmus import build
from fmus.bundle import rewrite_imports
from orchestrator.default_system import default_system
from tests.c_build import compiler
from tests.c_host.host import compile_host, fmpy_host, parse_output, write_plan

REPO = Path(build.FMUS_DIR).parent
N_CYL = 7
#: a C host's whole environment: no LD_PRELOAD, PYTHONHOME, PYTHONPATH or locale
BARE_ENV = {"PATH": "/usr/bin:/bin"}

needs_cc = pytest.mark.skipif(compiler() is None, reason="no system C compiler (cc/gcc)")


# ---------------------------------------------------------------- a plain C host


@pytest.fixture(scope="module")
def c_case(built_fmus, tmp_path_factory):
    """The paper case (default system, unequal injectors, diagonal law) over 3 s as a plan
    for tests/c_host, and the host compiled."""
    from models.closed_loop import DEFAULT_GAIN_STD, DEFAULT_SEED, injector_errors

    tmp = tmp_path_factory.mktemp("c_host")
    gains = injector_errors(N_CYL, DEFAULT_SEED, DEFAULT_GAIN_STD)
    fmus = {
        "plant": built_fmus["PowerBalancePlant"],
        "encoders": built_fmus["PowerBalanceEncoders"],
        "balancer": built_fmus["PowerBalanceBalancer"],
    }
    params = {
        "plant": {f"injector_gain[{i}]": float(g) for i, g in enumerate(gains, 1)},
        "balancer": {"settle_cycles": 1, "average_cycles": 4},
    }
    system = default_system(fmus, 3.0, params)
    outputs = [("plant", "flywheel_speed"), ("plant", "mean_power")]
    outputs += [("plant", f"E_true[{i}]") for i in range(1, N_CYL + 1)]
    outputs += [("balancer", f"E[{i}]") for i in range(1, N_CYL + 1)]
    outputs += [("balancer", f"u[{i}]") for i in range(1, N_CYL + 1)]
    plan = write_plan(system, tmp / "plan.txt", tmp / "unzipped", outputs)
    return compile_host(tmp), plan, outputs


def run_c_host(c_case, **env):
    exe, plan, _ = c_case
    return subprocess.run(
        [str(exe), str(plan)], capture_output=True, text=True, env={**BARE_ENV, **env}, timeout=300
    )


@needs_cc
@pytest.mark.slow
def test_c_host_runs_the_paper_case_with_no_setting_and_equals_fmpy(c_case):
    run = run_c_host(c_case)
    assert run.returncode == 0, run.stdout + run.stderr[-3000:]
    c_outs, _ = parse_output(run.stdout)
    py_outs, _ = fmpy_host(c_case[1])
    assert c_outs == {(k, vr): v for k, vr, v in py_outs}  # bit for bit
    names = [f"{comp}.{var}" for comp, var in c_case[2]]
    values = dict(zip(names, c_outs.values()))
    w = 750 * math.pi / 30
    assert values["plant.flywheel_speed"] == pytest.approx(w, rel=0.01)
    assert values["plant.mean_power"] == pytest.approx(0.5 * 3.5e6, rel=0.05)  # half load
    E_true = [values[f"plant.E_true[{i}]"] for i in range(1, N_CYL + 1)]
    E = [values[f"balancer.E[{i}]"] for i in range(1, N_CYL + 1)]
    assert min(E_true) > 0 and min(E) > 0  # a measurement completed within 3 s
    logs = [line for line in run.stderr.splitlines() if line.startswith("log ")]
    assert not any("(null)" in line for line in logs), logs


@needs_cc
@pytest.mark.slow
def test_c_host_exits_0_run_after_run(c_case):
    """pythonfmu 0.7.0 crashed a C host at exit in 12 of 12 runs; our loader's atexit
    handler resets its interpreter state first (benchmarks/bench_c_host.py: 20 runs)."""
    statuses = [run_c_host(c_case).returncode for _ in range(4)]
    assert statuses == [0] * 4


@needs_cc
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind")
def test_c_host_exit_reads_no_freed_memory(c_case, tmp_path):
    """Without the loader's atexit handler valgrind reports pythonfmu's library destructor
    reading the freed interpreter state, once per FMU (fmus/fmi2_shim.c)."""
    exe, plan, _ = c_case
    short = tmp_path / "short.txt"
    short.write_text(re.sub(r"^stop .*$", "stop 0.02", plan.read_text(), flags=re.M))
    run = subprocess.run(
        ["valgrind", "--num-callers=8", "--undef-value-errors=no", str(exe), str(short)],
        capture_output=True,
        text=True,
        env=BARE_ENV,
        timeout=900,
    )
    assert run.returncode == 0, run.stdout + run.stderr[-3000:]
    assert "us_per_step" in run.stdout
    freed = [block for block in run.stderr.split("\n==") if "finalizePythonInterpreter" in block]
    assert not freed, "\n".join(freed)


@needs_cc
@pytest.mark.parametrize(
    "env, expected",
    [
        (
            {"POWERBALANCE_LIBPYTHON": "/nonexistent/libpython3.11.so.1.0"},
            r"libpython could not be loaded .*Set POWERBALANCE_LIBPYTHON to the path",
        ),
        (
            {"PYTHONHOME": "/nonexistent"},
            r"Python 3\.\S+ could not start .*Set PYTHONHOME to the prefix",
        ),
        (
            {"POWERBALANCE_PYTHON": "bare venv"},
            r"needs numpy and scipy in the Python that runs it .*POWERBALANCE_PYTHON set to",
        ),
    ],
    ids=["no-libpython", "bad-pythonhome", "no-numpy"],
)
def test_c_host_without_python_or_numpy_gets_null_with_what_to_set(c_case, env, expected, tmp_path):
    if "POWERBALANCE_PYTHON" in env:  # an environment of this Python without numpy
        subprocess.run(
            [sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "bare")], check=True
        )
        env = {"POWERBALANCE_PYTHON": str(tmp_path / "bare" / "bin" / "python")}
    run = run_c_host(c_case, **env)
    assert run.returncode == 1, run.stdout + run.stderr[-2000:]
    assert "fmi2Instantiate plant returned NULL" in run.stdout
    logged = [line for line in run.stderr.splitlines() if line.startswith("log plant ")]
    assert re.search(expected, run.stderr, re.S), run.stderr[-3000:]
    assert all(re.match(r"log plant [34] logStatus(Error|Fatal): ", line) for line in logged)


# ---------------------------------------------------------------- fmpy with a C-level logger

_RECORDS: list[tuple[int, str | None, str]] = []


def _record(env, name, status, category, message):
    """The logger as C sees it: the category pointer and the raw format string."""
    _RECORDS.append((status, category and category.decode(), message.decode()))


# kept for the session: an instance may log until it is freed
_CALLBACKS = fmi2CallbackFunctions()
_CALLBACKS.logger = fmi2CallbackLoggerTYPE(_record)
_CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
_CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


def _instance(path, name, guid=None):
    md = read_model_description(str(path))
    fmu = FMU2Slave(
        guid=guid or md.guid,
        unzipDirectory=extract(str(path)),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    _RECORDS.clear()
    fmu.instantiate(callbacks=_CALLBACKS, loggingOn=True)
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


def _declared_categories(path) -> set[str]:
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return {c.get("name") for c in root.iter("Category")}


def _assert_printf_safe(records, path):
    declared = _declared_categories(path)
    for status, category, raw in records:
        assert category in declared, (category, raw)
        assert "%" not in raw.replace("%%", ""), raw  # every '%' doubled


def test_a_message_with_percent_is_escaped_and_a_bad_parameter_is_error(built_fmus):
    path = built_fmus["PowerBalancePlant"]
    fmu, vr = _instance(path, "percent")
    fmu.setupExperiment(startTime=0.0)
    fmu.setString([vr["engine"]], ["94 % at full load.toml"])
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        fmu.exitInitializationMode()
    assert info.value.status == fmi2Error  # this instance failed, the process did not
    _assert_printf_safe(_RECORDS, path)
    text = [raw.replace("%%", "%") for _, _, raw in _RECORDS]
    assert any("engine: '94 % at full load.toml'" in t for t in text), _RECORDS
    assert {(s, c) for s, c, _ in _RECORDS} == {(fmi2Error, "logStatusError")}
    fmu.freeInstance()
    ok, vr = _instance(path, "after")  # other instances go on (fmi2Error, not fmi2Fatal)
    ok.setupExperiment(startTime=0.0)
    ok.enterInitializationMode()
    ok.exitInitializationMode()
    ok.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.004)
    assert 70 < ok.getReal([vr["flywheel_speed"]])[0] < 85
    ok.terminate()
    ok.freeInstance()


def test_a_fixed_parameter_set_after_initialisation_is_error_not_fatal(built_fmus):
    path = built_fmus["PowerBalanceBalancer"]
    fmu, vr = _instance(path, "late")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    with pytest.raises(FMICallException) as info:
        fmu.setReal([vr["mu"]], [0.5])
    assert info.value.status == fmi2Error
    _assert_printf_safe(_RECORDS, path)
    assert any(
        c == "logStatusError" and "mu: is a fixed parameter" in raw and "Fatal" not in raw
        for _, c, raw in _RECORDS
    ), _RECORDS
    fmu.freeInstance()


def test_an_unsupported_serialize_call_is_error(built_fmus):
    path = built_fmus["PowerBalanceEncoders"]
    assert not read_model_description(str(path)).coSimulation.canSerializeFMUstate
    fmu, _ = _instance(path, "serialize")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    state = fmu.getFMUstate()
    with pytest.raises(FMICallException) as info:
        fmu.serializeFMUstate(state)
    assert info.value.status == fmi2Error
    _assert_printf_safe(_RECORDS, path)
    assert any("does not serialize FMU states" in raw for _, _, raw in _RECORDS), _RECORDS
    fmu.setFMUstate(state)  # the instance is intact
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()


def test_a_wrong_guid_gets_null_with_the_reason(built_fmus):
    path = built_fmus["PowerBalancePlant"]
    wrong = "{00000000-0000-0000-0000-000000000000}"
    with pytest.raises(Exception, match="Failed to instantiate"):
        _instance(path, "guid", guid=wrong)
    _assert_printf_safe(_RECORDS, path)
    md = read_model_description(str(path))
    assert [(s, c) for s, c, _ in _RECORDS] == [(fmi2Error, "logStatusError")]
    assert wrong in _RECORDS[0][2] and md.guid in _RECORDS[0][2]


# ---------------------------------------------------------------- isolation in one process


def test_rewrite_imports_moves_every_project_import_under_the_package():
    source = textwrap.dedent("""\
        import numpy as np
        from models.errors import ModelError
        from fmus.ports import (
            CHANNELS,
            indexed,  # a comment
        )
        import models.plant as mp


        def f():
            from models import sensors
            return sensors, np, mp, ModelError, CHANNELS, indexed
        x = "from models.plant import Plant"  # text is left alone
        """)
    out = rewrite_imports(source, "pkg")
    assert out.splitlines()[1] == "from pkg.models.errors import ModelError"
    assert out.splitlines()[2] == "from pkg.fmus.ports import CHANNELS, indexed"
    assert out.splitlines()[6] == "import pkg.models.plant as mp"
    assert out.splitlines()[10] == "    from pkg.models import sensors"
    assert len(out.splitlines()) == len(source.splitlines())  # line numbers kept
    assert 'x = "from models.plant import Plant"' in out and "import numpy as np" in out
    with pytest.raises(ValueError, match="binds the top-level name 'models'"):
        rewrite_imports("import models.plant\n", "pkg", "bad.py")


def _plant_step(path, name):
    fmu, vr = _instance(path, name)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.004)
    return fmu, fmu.getReal([vr["flywheel_speed"], vr["mean_power"]])


@pytest.mark.slow
def test_two_builds_of_different_code_each_run_their_own_in_one_process(
    built_fmus, tmp_path, monkeypatch
):
    """Build B from a copy of the sources whose plant adapter doubles mean_power; A and B
    instances side by side (and A again after B) each run their own build's code."""
    src = tmp_path / "src"
    (src / "fmus").mkdir(parents=True)
    shutil.copytree(build.MODELS_DIR, src / "models", ignore=shutil.ignore_patterns("__pycache__"))
    for path in build.FMUS_DIR.glob("*.py"):
        shutil.copyfile(path, src / "fmus" / path.name)
    adapter = src / "fmus" / "PowerBalancePlant.py"
    text = adapter.read_text(encoding="utf-8")
    assert text.count("r[self._vr_P] = pl.mean_power_W") == 1
    adapter.write_text(text.replace("= pl.mean_power_W", "= 2.0 * pl.mean_power_W"), "utf-8")
    monkeypatch.setattr(build, "FMUS_DIR", src / "fmus")
    monkeypatch.setattr(build, "MODELS_DIR", src / "models")
    other = build.build_fmus(cache_dir=tmp_path / "cache")["PowerBalancePlant"]
    monkeypatch.undo()
    a, (speed_a, power_a) = _plant_step(built_fmus["PowerBalancePlant"], "A")
    b, (speed_b, power_b) = _plant_step(other, "B")
    a2, (speed_a2, power_a2) = _plant_step(built_fmus["PowerBalancePlant"], "A2")
    assert power_b == 2.0 * power_a and speed_b == speed_a
    assert (speed_a2, power_a2) == (speed_a, power_a)
    packages = {n.split(".")[0] for n in sys.modules if n.startswith("powerbalance_")}
    assert len(packages) >= 2
    for fmu in (a, b, a2):
        fmu.terminate()
        fmu.freeInstance()


@pytest.mark.slow
def test_two_simulate_fmu_calls_in_a_row(built_fmus):
    """fmpy deletes each extraction after the run; the second run must not depend on it."""
    for name, output in (("PowerBalancePlant", "flywheel_speed"), ("PowerBalanceBalancer", "u[1]")):
        runs = [
            simulate_fmu(str(built_fmus[name]), stop_time=0.02, output=[output])[output]
            for _ in range(2)
        ]
        assert runs[0].tolist() == runs[1].tolist() and runs[0][-1] > 0, name


_TOY_SCRIPT = '''\
from pythonfmu import Fmi2Causality, Fmi2Slave, Real

from models import SCALE


class ToyModels(Fmi2Slave):
    """Another maker's Python FMU whose bundled package is named `models`."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = SCALE
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


@pytest.mark.parametrize("ours_first", [True, False], ids=["ours-first", "toy-first"])
@pytest.mark.slow
def test_beside_another_makers_fmu_that_bundles_models(built_fmus, tmp_path, ours_first):
    toy = tmp_path / "toy"
    (toy / "models").mkdir(parents=True)
    (toy / "models" / "__init__.py").write_text("SCALE = 3.0\n")
    (toy / "ToyModels.py").write_text(_TOY_SCRIPT)
    hide_repo = textwrap.dedent(f"""
        import sys
        sys.meta_path = [f for f in sys.meta_path if "editable" not in repr(f).lower()]
        sys.path = [p for p in sys.path if p not in ("", {str(REPO)!r})]
    """)
    toy_fmu = tmp_path / "ToyModels.fmu"
    build_toy = hide_repo + textwrap.dedent(f"""
        from pythonfmu.builder import FmuBuilder
        FmuBuilder.build_FMU({str(toy / "ToyModels.py")!r}, dest={str(tmp_path)!r},
                             project_files=[{str(toy / "models")!r}])
    """)
    subprocess.run([sys.executable, "-c", build_toy], check=True, cwd=tmp_path, timeout=300)
    script = hide_repo + textwrap.dedent(f"""
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        def start(path):
            md = read_model_description(path)
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName=md.modelName,
                            modelIdentifier=md.coSimulation.modelIdentifier)
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.004)
            return fmu, {{v.name: v.valueReference for v in md.modelVariables}}

        paths = [{str(built_fmus["PowerBalancePlant"])!r}, {str(toy_fmu)!r}]
        started = {{p: start(p) for p in (paths if {ours_first!r} else paths[::-1])}}
        (plant, pv), (toy, tv) = started[paths[0]], started[paths[1]]
        print(toy.getReal([tv["y"]])[0], plant.getReal([pv["flywheel_speed"]])[0])
        print(sys.modules["models"].__file__)
    """)
    run = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert run.returncode == 0, run.stderr[-3000:]
    values, models_file = run.stdout.splitlines()[-2:]
    y, speed = (float(v) for v in values.split())
    assert y == 3.0 and 70 < speed < 85
    assert models_file.endswith("/resources/models/__init__.py")  # the toy's own
