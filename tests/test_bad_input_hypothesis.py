"""Property-based bad input (hypothesis): any generated scenario file or engine data file
either runs or is refused with a clear error and exit status 2; never a traceback, never a
hang. Files are the shipped ones with random edits (values of other types and ranges,
NaN and infinities, dropped and unknown keys and sections) or with their text mangled.

The counts of inputs tried and refused cleanly are printed at the end of the module
(``python -m pytest -s tests/test_bad_input_hypothesis.py``)."""

import json
import math
import signal
import tomllib
from collections import Counter
from contextlib import contextmanager

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from models.engine_data import ENGINE_DIR, load_engine
from models.errors import EngineDataError
from orchestrator.cli import main
from orchestrator.scenario import load_scenario, scenario_to_toml

PAPER = tomllib.loads(scenario_to_toml(load_scenario("paper")))  # every key in effect
W7L32 = tomllib.loads((ENGINE_DIR / "w7l32.toml").read_text())
#: A short balancing (two measurements of two cycles) for the files that are run.
SHORT = {"iterations": 1, "settle_cycles": 1, "average_cycles": 2}
COUNTS: Counter = Counter()
MESSAGES: dict = {}


def fast(max_examples: int, deadline=5000):
    """Settings: a fixed number of examples, derandomised (the same files every run)."""
    return settings(
        max_examples=max_examples,
        deadline=deadline,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    yield
    for kind in sorted({k[0] for k in COUNTS}):
        tried = COUNTS[kind, "refused"] + COUNTS[kind, "accepted"]
        print(
            f"\n{kind}: {tried} generated, {COUNTS[kind, 'refused']} refused cleanly "
            f"(exit 2, message), {COUNTS[kind, 'accepted']} accepted"
            + (f", {COUNTS[kind, 'ran']} of them ran" if COUNTS[kind, "ran"] else "")
        )
        for message in MESSAGES.get(kind, [])[:8]:
            print(f"  refused: {message}")


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, (int,)):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (printable text only)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{ " + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + " }"


def to_toml(data: dict) -> str:
    top = [f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    tables = [
        f"\n[{json.dumps(k)}]\n"
        + "\n".join(f"{json.dumps(kk)} = {toml_value(vv)}" for kk, vv in v.items())
        for k, v in data.items()
        if isinstance(v, dict)
    ]
    return "\n".join(top) + "\n" + "\n".join(tables) + "\n"


names = st.text("abcdefghijklmnopqrstuvwxyz_[]1", min_size=1, max_size=12)
scalars = st.one_of(
    st.booleans(),
    st.integers(-(10**20), 10**20),
    st.sampled_from([0, 1, -1, 2, 7, 1000]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, 0.5, 2.0, -1.0, 1e-9]),
    st.text(st.characters(min_codepoint=32, max_codepoint=0x2FF), max_size=10),
    st.sampled_from(["", "w7l32", "w6l32", "nope", "../x.toml", "gauss-seidel", "full-A"]),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=9),
    st.lists(st.floats(0.5, 1.5), min_size=0, max_size=9),
    st.dictionaries(names, scalars, max_size=2),
)


def _scaled(value, factor):
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        return value
    if isinstance(value, list):
        return [_scaled(v, factor) for v in value]
    return type(value)(value * factor) if isinstance(value, float) else round(value * factor)


@st.composite
def edited(draw, base: dict, mild: bool = False):
    """``base`` with 1 to 4 random edits: replace a value, drop a key or section, add one;
    ``mild``: 1 or 2 edits that scale numbers (x 0.5 to 2, or 0, or -1) or drop a key,
    with the controller made short (two measurements) so that the file can be run."""
    data = json.loads(json.dumps(base))
    ops = (
        ["scale", "scale", "scale", "drop"]
        if mild
        else ["replace", "replace", "replace", "scale", "drop", "add", "section"]
    )
    for _ in range(draw(st.integers(1, 2 if mild else 4))):
        sections = [k for k, v in data.items() if isinstance(v, dict) and v]
        op = draw(st.sampled_from(ops))
        if op == "section" or not sections:
            data[
                draw(
                    st.sampled_from(sections + ["extra"])
                    if sections and draw(st.booleans())
                    else names
                )
            ] = draw(st.one_of(values, st.dictionaries(names, values, max_size=3)))
            continue
        table = data[draw(st.sampled_from(sections))]
        key = draw(st.sampled_from(sorted(table)))
        if op == "add":
            table[draw(names)] = draw(values)
        elif op == "drop":
            del table[key]
        elif op == "scale":
            table[key] = _scaled(
                table[key], draw(st.sampled_from([0.5, 0.9, 1.1, 1.5, 2.0, 0, -1]))
            )
        else:
            table[key] = draw(values)
    if mild:
        data["controller"] = SHORT
    return data


@st.composite
def mangled(draw, text: str):
    """``text`` cut short, or with a few characters inserted or deleted."""
    cut = draw(st.integers(0, len(text)))
    if draw(st.booleans()):
        return text[:cut]
    junk = draw(st.text(st.sampled_from('[]="#,.\n{}\\x0 '), min_size=1, max_size=4))
    return text[:cut] + junk + text[cut + draw(st.integers(0, 3)) :]


class Hang(Exception):
    """The call took longer than the guard allowed."""


@contextmanager
def guard(seconds: int):
    """Fail instead of hanging: SIGALRM after ``seconds``."""

    def alarm(signum, frame):
        raise Hang(f"no answer within {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def cli(argv, capsys, kind, seconds=20) -> int:
    """Run the command line; check exit 0 or 2 and a clean message; count the outcome."""
    with guard(seconds):
        status = main(argv)
    out = capsys.readouterr()
    assert "Traceback" not in out.out + out.err
    assert status in (0, 2), out.err
    if status == 2:
        assert out.err.startswith("error: ") and len(out.err.strip()) > len("error: "), out.err
        COUNTS[kind, "refused"] += 1
        MESSAGES.setdefault(kind, []).append(out.err.strip().splitlines()[-1][:160])
    else:
        COUNTS[kind, "accepted"] += 1
    return status


@fast(100)
@given(data=st.one_of(edited(PAPER), edited({k: v for k, v in PAPER.items() if k != "injectors"})))
@pytest.mark.slow
def test_edited_scenario_file_is_accepted_or_refused_with_exit_2(data, tmp_path, capsys):
    path = tmp_path / "edited.toml"
    path.write_text(to_toml(data), encoding="utf-8")
    if cli(["scenarios", "--show", str(path)], capsys, "scenario files (edited)") == 0:
        assert tomllib.loads(load_scenario_text(path))  # what --show printed is TOML again


def load_scenario_text(path) -> str:
    return scenario_to_toml(load_scenario(path))


@fast(60)
@given(text=mangled(to_toml(PAPER)))
def test_mangled_scenario_text_is_accepted_or_refused_with_exit_2(text, tmp_path, capsys):
    path = tmp_path / "mangled.toml"
    path.write_text(text, encoding="utf-8")
    cli(["scenarios", "--show", str(path)], capsys, "scenario files (mangled text)")


@fast(80)
@given(data=st.one_of(edited(W7L32), mangled((ENGINE_DIR / "w7l32.toml").read_text())))
@pytest.mark.slow
def test_engine_data_file_loads_or_is_refused_naming_the_file(data, tmp_path, capsys):
    path = tmp_path / "engine.toml"
    path.write_text(data if isinstance(data, str) else to_toml(data), encoding="utf-8")
    try:
        with guard(10):
            load_engine(path)
    except EngineDataError as exc:
        assert str(path) in str(exc)
    scenario = tmp_path / "uses_engine.toml"
    scenario.write_text(f"[engine]\ndata = {json.dumps(str(path))}\n[injectors]\nspread = 0.03\n")
    cli(["scenarios", "--show", str(scenario)], capsys, "engine data files")


@fast(14, deadline=None)
@given(
    data=st.one_of(
        edited({k: PAPER[k] for k in ("engine", "injectors", "sensors", "cosim")}, mild=True),
        edited(W7L32, mild=True).map(lambda engine: {"engine_file": engine}),
    )
)
@pytest.mark.slow
def test_short_edited_scenarios_run_or_are_refused_with_exit_2(data, tmp_path, capsys):
    engine = data.pop("engine_file", None)
    if engine is not None:  # an edited engine file, named by the scenario
        engine.pop("controller")
        (tmp_path / "engine.toml").write_text(to_toml(engine), encoding="utf-8")
        data = {
            "engine": {"data": str(tmp_path / "engine.toml")},
            "injectors": {"spread": 0.03},
            "controller": SHORT,
        }
    path = tmp_path / "short.toml"
    path.write_text(to_toml(data), encoding="utf-8")
    out = tmp_path / "out"
    kind = "short scenarios and engines (run, monolithic)"
    if (
        cli(
            [
                "run",
                str(path),
                "--master",
                "monolithic",
                "--out",
                str(out),
                "--no-figures",
                "--quiet",
            ],
            capsys,
            kind,
            seconds=60,
        )
        == 0
    ):
        summary = json.loads((out / "summary.json").read_text())
        assert len(summary["iterations"]) == 2
        COUNTS[kind, "ran"] += 1
