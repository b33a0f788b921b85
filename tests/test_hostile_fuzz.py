"""Fuzz test of hostile inputs (issue 17, item 8; generators in tests/hostile_inputs.py):
scenario, engine and sweep files and FMU archives. Every generated input gets exit 0 with
complete results or exit 2 naming a key or a file (a sweep: exit 1 naming each run that
failed and its key, when values of [set] or [grid] fail per run); never a traceback, a hang, a temporary
folder left behind, or a write outside the work folder (the results), the FMU cache and
the temporary folder. studies/hostile_inputs.py prints the same over > 1000 inputs."""

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orchestrator.cli import main
from tests import hostile_inputs as hi
from tests.fmus_faulty import build_faulty_fmu


@pytest.fixture(scope="module")
def good_fmu(tmp_path_factory):
    return build_faulty_fmu(tmp_path_factory.mktemp("fmu"))


def answer(kind, seed, root, good_fmu, capsys, run: bool) -> str:
    folders = hi.sandbox(root)
    files, args = hi.make_case(kind, seed, folders["work"], folders[hi.OUTSIDE], good_fmu)
    for name, data in files.items():
        (folders["work"] / name).write_bytes(data)
    before = hi.tree(folders[hi.OUTSIDE])
    with hi.inside(folders), hi.guard(120 if run else 30):
        status = main(hi.command(kind, args, run))
    captured = capsys.readouterr()
    outcome = hi.check_answer(status, captured.err, captured.out, kind)
    assert hi.tree(folders[hi.OUTSIDE]) == before, "a write outside the allowed folders"
    assert not list(folders["tmp"].iterdir()), "a temporary folder left behind"
    extra = {p.name for p in folders["work"].iterdir()} - set(files) - {"out"}
    assert not extra, f"written into the work folder: {extra}"
    if outcome == "ran" and run and kind != "sweep" and args[0] != "validate":
        summary = json.loads((folders["work"] / "out" / "summary.json").read_text())
        assert len(summary["iterations"]) == 2  # complete results
    return outcome


SETTINGS = dict(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@settings(max_examples=12, **SETTINGS)
@given(kind=st.sampled_from(hi.KINDS), seed=st.integers(0, 10**6))
def test_a_few_hostile_inputs_are_validated_or_refused_cleanly(
    kind, seed, good_fmu, tmp_path_factory, capsys
):
    answer(kind, seed, tmp_path_factory.mktemp("case"), good_fmu, capsys, run=False)


@pytest.mark.slow
@settings(max_examples=80, **SETTINGS)
@given(kind=st.sampled_from(hi.KINDS), seed=st.integers(10**6, 10**7))
def test_hostile_inputs_are_validated_or_refused_cleanly(
    kind, seed, good_fmu, tmp_path_factory, capsys
):
    answer(kind, seed, tmp_path_factory.mktemp("case"), good_fmu, capsys, run=False)


@pytest.mark.slow
@settings(max_examples=12, **SETTINGS)
@given(kind=st.sampled_from(("scenario", "engine", "sweep")), seed=st.integers(0, 10**6))
def test_hostile_inputs_run_completely_or_are_refused_cleanly(
    kind, seed, good_fmu, tmp_path_factory, capsys
):
    answer(kind, seed, tmp_path_factory.mktemp("case"), good_fmu, capsys, run=True)
