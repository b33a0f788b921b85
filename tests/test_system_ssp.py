"""Systems are validated before anything is instantiated; SSP 1.0 files round-trip and
validate against the SSP 1.0 schema."""

import math
import zipfile
from pathlib import Path

import fmpy
import pytest
from lxml import etree

from orchestrator.cosim.ssp import read_ssp, system_to_ssd, unpack_ssp, write_ssp
from orchestrator.cosim.system import (
    Component,
    Connection,
    SystemError,
    build_system,
    unit_conversion,
)
from orchestrator.errors import InputError
from tests.fmus_master import build_test_fmus

SCHEMA_DIR = Path(fmpy.__file__).parent / "ssp" / "schema"


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_test_fmus(tmp_path_factory.mktemp("fmus_ssp"))


def fake_fmu(path, fmi_version="2.0", co_simulation=True):
    """An archive with only a modelDescription.xml (never instantiated)."""
    kind = (
        '<CoSimulation modelIdentifier="Fake"/>'
        if co_simulation
        else '<ModelExchange modelIdentifier="Fake"/>'
    )
    xml = (
        f'<?xml version="1.0"?><fmiModelDescription fmiVersion="{fmi_version}" '
        f'modelName="Fake" guid="{{0}}" modelIdentifier="Fake" numberOfContinuousStates="0" '
        f'numberOfEventIndicators="0">{kind if fmi_version == "2.0" else ""}'
        "<ModelVariables/></fmiModelDescription>"
    )
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", xml)
    return path


def test_a_system_that_does_not_fit_is_refused_with_every_problem(fmus, tmp_path):
    comps = [
        Component("integ", fmus["integrator"], {"x0": 1.0, "nope": 2.0, "u": "text"}),
        Component("gain", fmus["gain"]),
        Component("ramp", fmus["ramp"]),
        Component("gone", tmp_path / "missing.fmu"),
        Component("old", fake_fmu(tmp_path / "fmi1.fmu", "1.0")),
        Component("me", fake_fmu(tmp_path / "me.fmu", co_simulation=False)),
        Component("nobin", fake_fmu(tmp_path / "nobin.fmu")),
    ]
    cons = [
        Connection(("integ", "x"), ("gain", "nonexistent")),  # missing port
        Connection(("gain", "y"), ("ramp", "y")),  # output -> output
        Connection(("ramp", "steps"), ("integ", "u")),  # Integer -> Real
        Connection(("ramp", "y"), ("gain", "u")),
        Connection(("integ", "x"), ("gain", "u")),  # input driven twice
        Connection(("ramp", "steps"), ("gain", "n_in"), 2.0),  # transformation on Integer
        Connection(("nobody", "y"), ("gain", "u")),
    ]  # missing component
    with pytest.raises(SystemError) as info:
        build_system("bad", comps, cons, 0.002, 1.0)
    text = str(info.value)
    expected = [
        "missing.fmu' does not exist",
        "is FMI 1.0; only FMI 2.0",
        "does not support co-simulation",
        "parameter 'nope' is not a variable",
        "'u' = 'text' is str; the variable is Real",
        "has no port 'nonexistent'",
        "ramp.y has causality 'output'; the end of a connection must be input",
        "type mismatch, Integer -> Real",
        "input gain.u is driven by 3 connections",
        "a linear transformation needs Real ports",
        "component 'nobody' does not exist",
        "'nobin.fmu' has no binaries/linux64/Fake.so for this platform",
    ]
    for fragment in expected:
        assert fragment in text, fragment
    assert len(info.value.problems) == len(expected)
    assert isinstance(info.value, InputError)


def test_bad_step_and_times_are_refused(fmus):
    with pytest.raises(SystemError, match="must be a finite number > 0") as info:
        build_system("s", [Component("r", fmus["ramp"])], [], -1e-10, 0.0)
    assert "stop_time = 0.0 s must be > start_time" in str(info.value)


def test_unit_conversion():
    assert unit_conversion("rpm", "rad/s") == pytest.approx((2 * math.pi / 60, 0.0), rel=1e-15)
    assert unit_conversion("rad", "deg") == pytest.approx((180 / math.pi, 0.0), rel=1e-15)
    factor, offset = unit_conversion("degC", "K")
    assert factor * 20.0 + offset == pytest.approx(293.15)
    with pytest.raises(InputError, match="cannot convert 'rpm'"):
        unit_conversion("rpm", "s")
    with pytest.raises(InputError, match="unit 'furlong' is unknown"):
        unit_conversion("furlong", "rad")


def _system(fmus):
    comps = [
        Component("integ", fmus["integrator"], {"x0": 1.5, "fail_after": 9.0}),
        Component("gain", fmus["gain"], {"k": -2.0}),
        Component("ramp", fmus["ramp"], {"slope": 0.25}),
    ]
    cons = [
        Connection(("integ", "x"), ("gain", "u")),
        Connection(("gain", "y"), ("integ", "u"), 0.5, 0.125),
        Connection(("ramp", "steps"), ("gain", "n_in")),
    ]
    return build_system("roundtrip", comps, cons, 0.002, 3.0)


def test_ssp_round_trip(fmus, tmp_path):
    system = _system(fmus)
    back = read_ssp(write_ssp(system, tmp_path / "s.ssp"))
    assert back.name == system.name
    assert (back.step_size, back.start_time, back.stop_time) == (0.002, 0.0, 3.0)
    assert back.algorithm == "gauss-seidel"
    assert back.connections == system.connections
    for a, b in zip(system.components, back.components):
        assert (a.name, dict(a.parameters)) == (b.name, dict(b.parameters))
        assert b.source.read_bytes() == Path(a.source).read_bytes()
    with zipfile.ZipFile(tmp_path / "s.ssp") as zf:
        assert {"SystemStructure.ssd", "resources/MtGain.fmu", "resources/gain.ssv"} <= set(
            zf.namelist()
        )


def test_written_files_validate_against_the_ssp_1_0_schema(fmus, tmp_path):
    ssd = unpack_ssp(write_ssp(_system(fmus), tmp_path / "s.ssp"), tmp_path / "unpacked")
    for document, xsd in (
        (ssd, "SystemStructureDescription.xsd"),
        (ssd.parent / "resources" / "integ.ssv", "SystemStructureParameterValues.xsd"),
    ):
        schema = etree.XMLSchema(etree.parse(str(SCHEMA_DIR / xsd)))
        assert schema.validate(etree.parse(str(document))), schema.error_log


def test_ssd_carries_the_libcosim_step_annotation(fmus):
    text = system_to_ssd(_system(fmus)).decode()
    assert 'type="com.opensimulationplatform"' in text
    assert '<osp:FixedStepAlgorithm baseStepSize="0.002" />' in text


def test_read_refuses_a_missing_step_and_accepts_an_override(fmus, tmp_path):
    ssd = unpack_ssp(write_ssp(_system(fmus), tmp_path / "s.ssp"), tmp_path / "u")
    text = ssd.read_text()
    start = text.index("<ssd:Annotations>")
    end = text.index("</ssd:Annotations>") + len("</ssd:Annotations>")
    ssd.write_text(text[:start] + text[end:])
    with pytest.raises(InputError, match="no step size annotation"):
        read_ssp(ssd)
    foreign = read_ssp(ssd, step_size=0.004)
    assert foreign.step_size == 0.004 and foreign.algorithm == "jacobi"  # another tool's file
    (ssd.parent / "resources" / "MtGain.fmu").unlink()
    with pytest.raises(SystemError, match="MtGain.fmu' does not exist"):
        read_ssp(ssd, step_size=0.004)


def test_parameter_overrides_are_validated_and_applied(fmus, tmp_path):
    from orchestrator.cosim.system import with_parameters

    system = read_ssp(write_ssp(_system(fmus), tmp_path / "s.ssp"))
    changed = with_parameters(system, {"gain": {"k": 3.0}})
    assert changed.component("gain").parameters == {"k": 3.0}
    assert changed.component("integ").parameters == system.component("integ").parameters
    with pytest.raises(SystemError, match="parameter .kk. is not a variable"):
        with_parameters(system, {"gain": {"kk": 3.0}})
    with pytest.raises(SystemError, match="unknown component 'gian'"):
        with_parameters(system, {"gian": {"k": 3.0}})


def test_read_refuses_what_it_does_not_support(fmus, tmp_path):
    ssd = unpack_ssp(write_ssp(_system(fmus), tmp_path / "s.ssp"), tmp_path / "u")
    text = ssd.read_text().replace(
        '<ssd:Connection startElement="integ" startConnector="x" ',
        '<ssd:Connection startConnector="x" ',
    )
    ssd.write_text(text)
    with pytest.raises(InputError, match="to a connector of the system itself"):
        read_ssp(ssd)
