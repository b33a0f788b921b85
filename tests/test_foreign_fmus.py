"""Corrupt and foreign FMUs are refused with a message, before anything is instantiated:
by the system builder (every problem listed), by `powerbalance validate` (exit 2) and by a
scenario naming one as its plant (exit 2, no traceback)."""

import re
import zipfile

import pytest

from orchestrator.cli import main
from orchestrator.cosim.system import Component, SystemError, build_system
from tests.fmus_faulty import build_faulty_fmu

FMI3_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Foreign" instantiationToken="{1}">
  <CoSimulation modelIdentifier="FtFaulty"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="y" valueReference="1" causality="output"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="1"/></ModelStructure>
</fmiModelDescription>
"""


def _rewrite(src, dest, drop=(), replace=None):
    """Copy the zip `src` to `dest` without the members `drop`, with `replace` (name -> text)."""
    replace = replace or {}
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if item.filename in drop:
                continue
            data = replace.get(item.filename)
            zout.writestr(item, data if data is not None else zin.read(item.filename))
    return dest


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    """name -> (path, the phrase its refusal must contain)."""
    tmp = tmp_path_factory.mktemp("foreign")
    good = build_faulty_fmu(tmp / "good")
    with zipfile.ZipFile(good) as zf:
        xml = zf.read("modelDescription.xml").decode()
    me_xml = re.sub(r"<CoSimulation [^>]*/>", '<ModelExchange modelIdentifier="FtFaulty"/>', xml)
    text = tmp / "text.fmu"
    text.write_text("this is not an FMU\n")
    truncated = tmp / "truncated.fmu"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    fmi1 = xml.replace('fmiVersion="2.0"', 'fmiVersion="1.0"')
    return {
        "not a zip": (text, "is not a zip archive"),
        "truncated zip": (truncated, "is not a zip archive"),
        "no model description": (
            _rewrite(good, tmp / "nomd.fmu", drop=["modelDescription.xml"]),
            "cannot read modelDescription.xml",
        ),
        "malformed XML": (
            _rewrite(
                good, tmp / "badxml.fmu", replace={"modelDescription.xml": xml[: len(xml) // 2]}
            ),
            "cannot read modelDescription.xml",
        ),
        "model exchange only": (
            _rewrite(good, tmp / "me.fmu", replace={"modelDescription.xml": me_xml}),
            "does not support co-simulation",
        ),
        "FMI 3": (
            _rewrite(good, tmp / "fmi3.fmu", replace={"modelDescription.xml": FMI3_XML}),
            "is FMI 3.0; only FMI 2.0 is supported",
        ),
        "FMI 1": (
            _rewrite(good, tmp / "fmi1.fmu", replace={"modelDescription.xml": fmi1}),
            "FMI 1.0",
        ),
        "no binary for this platform": (
            _rewrite(good, tmp / "win64only.fmu", drop=["binaries/linux64/FtFaulty.so"]),
            "has no binaries/linux64/FtFaulty.so for this platform",
        ),
        "missing file": (tmp / "absent.fmu", "does not exist"),
    }


CASES = [
    "not a zip",
    "truncated zip",
    "no model description",
    "malformed XML",
    "model exchange only",
    "FMI 3",
    "FMI 1",
    "no binary for this platform",
    "missing file",
]


@pytest.mark.parametrize("case", CASES)
def test_system_builder_refuses_with_the_component_and_the_reason(foreign, case):
    path, phrase = foreign[case]
    with pytest.raises(SystemError) as info:
        build_system("s", [Component("plant", path)], [], 0.01, 1.0)
    assert len(info.value.problems) == 1
    assert info.value.problems[0].startswith("component 'plant': ") and phrase in str(info.value)


def test_every_foreign_fmu_of_a_system_is_listed_in_one_refusal(foreign):
    comps = [Component(f"c{i}", foreign[case][0]) for i, case in enumerate(CASES)]
    with pytest.raises(SystemError) as info:
        build_system("s", comps, [], 0.01, 1.0)
    assert len(info.value.problems) == len(CASES)
    for i, case in enumerate(CASES):
        assert foreign[case][1] in info.value.problems[i]


@pytest.mark.parametrize("case", CASES)
def test_validate_command_reports_each_and_exits_2(foreign, case, capsys):
    path = foreign[case][0]
    assert main(["validate", str(path)]) == 2
    out = capsys.readouterr()
    assert "Traceback" not in out.out + out.err
    assert f"{path}: " in out.out and "problem(s)" in out.out


@pytest.mark.parametrize("case", CASES)
def test_scenario_with_a_foreign_plant_fmu_is_refused_with_exit_2(foreign, case, tmp_path, capsys):
    path = foreign[case][0]
    scenario = tmp_path / "vendor.toml"
    scenario.write_text(f'[plant_fmu]\npath = "{path}"\n')
    assert main(["scenarios", "--show", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    phrase = "file not found" if case == "missing file" else foreign[case][1]
    assert "plant_fmu.path: " in err and phrase in err
