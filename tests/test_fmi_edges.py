"""The master at the edges of FMI 2.0 (issue 18), on a small C FMU of our own
(tests/edge_fmu), each behaviour compared with fmpy's simulate_fmu where fmpy defines it."""

import logging
import warnings
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import simulate_fmu
from lxml import etree

from orchestrator.cosim.errors import InputError
from orchestrator.cosim.execution import Execution, FMUCallError, simulate
from orchestrator.cosim.recorder import Recorder
from orchestrator.cosim.ssp import read_ssp, write_ssp
from orchestrator.cosim.system import (
    AlgebraicLoopWarning,
    Component,
    Connection,
    SystemError,
    build_system,
)
from tests.c_build import compiler
from tests.edge_fmu.build import build_edge_fmu

SCHEMA_DIR = Path(fmpy.__file__).parent / "ssp" / "schema"
pytestmark = pytest.mark.skipif(compiler() is None, reason="no system C compiler (cc/gcc)")


@pytest.fixture(scope="session")
def edge(tmp_path_factory):
    """EdgeVar.fmu (canHandleVariableCommunicationStepSize) and EdgeFixed.fmu, built once."""
    dest = tmp_path_factory.mktemp("edge_fmu")
    return {"var": build_edge_fmu(dest, True), "fixed": build_edge_fmu(dest, False)}


def alone(fmu, h, stop, **parameters):
    return build_system("alone", [Component("e", fmu, parameters)], [], h, stop)


def oracle(fmu, h, stop, names, **start_values):
    return simulate_fmu(
        str(fmu), stop_time=stop, output_interval=h, start_values=start_values, output=names
    )


def assert_like_fmpy(ours, theirs, names):
    np.testing.assert_allclose(ours["time"], theirs["time"], rtol=0, atol=1e-15)
    for name in names:
        np.testing.assert_allclose(ours[f"e.{name}"], theirs[name], rtol=1e-14, atol=0)


@pytest.mark.parametrize(
    "h, stop", [(0.1, 1.05), (0.3, 1.0), (0.1, 1.15), (0.5, 0.2), (1 / 3, 1.0)]
)
def test_a_last_shorter_step_reaches_the_stop_time_as_in_fmpy(edge, h, stop):
    names = ["x", "t", "h_last", "n"]
    ours = simulate(alone(edge["var"], h, stop), record=[("e", n) for n in names])
    assert_like_fmpy(ours, oracle(edge["var"], h, stop, names), names)
    assert ours["time"][-1] == stop and ours["e.t"][-1] == pytest.approx(stop, abs=1e-15)


def test_steps_of_one_third_land_exactly_on_whole_seconds(edge):
    res = simulate(alone(edge["var"], 1 / 3, 10.0), record=[("e", "n")], record_interval=1.0)
    assert res["time"].tolist() == [float(s) for s in range(11)]  # exact rational ticks
    assert res["e.n"].tolist() == [3.0 * s for s in range(11)]


def test_simulate_stop_time_past_the_system_stop_is_given_to_the_fmus(edge):
    res = simulate(alone(edge["var"], 0.1, 1.0), record=[("e", "t")], stop_time=1.25)
    assert res["time"][-1] == 1.25 and res["e.t"][-1] == pytest.approx(1.25, abs=1e-15)


def test_a_fixed_step_fmu_refuses_a_stop_time_off_the_grid_before_instantiation(edge, caplog):
    with pytest.raises(SystemError, match="canHandleVariableCommunicationStepSize") as info:
        alone(edge["fixed"], 0.1, 1.05)
    assert "1.0 or 1.1" in str(info.value)
    system = alone(edge["fixed"], 0.1, 1.0)
    with caplog.at_level(logging.DEBUG, "orchestrator.cosim.fmu"):
        with pytest.raises(InputError, match="EdgeFixed|'e'"):
            simulate(system, stop_time=0.95)
    assert "fmi2Instantiate" not in caplog.text


def test_start_values_of_states_and_parameters_as_fmpy_sets_them(edge):
    names = ["x", "n"]
    ours = simulate(alone(edge["var"], 0.1, 1.0, x=2.0, k=0.5), record=[("e", n) for n in names])
    assert_like_fmpy(ours, oracle(edge["var"], 0.1, 1.0, names, x=2.0, k=0.5), names)
    assert ours["e.x"][0] == 2.0


def test_numpy_scalars_are_accepted_as_their_python_values(edge):
    system = alone(
        edge["var"],
        0.1,
        1.0,
        x=np.float32(2.0),
        k=np.float64(0.5),
        ui=np.int64(5),
        fail_init=np.bool_(False),
        mode=np.int32(3),
    )
    assert system.components[0].parameters == {
        "x": 2.0,
        "k": 0.5,
        "ui": 5,
        "fail_init": False,
        "mode": 3,
    }
    res = simulate(system, record=[("e", "yi"), ("e", "mode_out")])
    assert res["e.yi"][-1] == 6 and res["e.mode_out"][-1] == 3


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("k", 11.0, "outside the declared range [0.0, 10.0]"),
        ("ui", 2**31, "outside the range of an FMI 2.0 Integer (int32"),
        ("ui", 2**40, "outside the range of an FMI 2.0 Integer (int32"),
        ("ui", 1.5, "is float; the variable is Integer"),
        ("fail_init", 1, "is int; the variable is Boolean"),
        ("yr", 1.0, "initial 'calculated'; FMI 2.0 lets a master set"),
        ("mode", "Max", "is not an item of enumeration 'Mode'; items: Off (1), On (2), Boost (3)"),
        ("mode", 4, "is no item value of enumeration 'Mode'"),
        ("label", 3, "is int; the variable is String"),
    ],
)
def test_bad_start_values_are_refused_before_instantiation(edge, name, value, message):
    with pytest.raises(SystemError, match="parameter") as info:
        alone(edge["var"], 0.1, 1.0, **{name: value})
    assert message in str(info.value), str(info.value)


def test_enumeration_by_name_or_value_connected_recorded_and_watched(edge):
    comps = [Component("a", edge["var"], {"mode": "Boost"}), Component("b", edge["var"])]
    cons = [Connection(("a", "mode_out"), ("b", "mode_in"))]
    system = build_system("enum", comps, cons, 0.1, 1.0)
    assert system.components[0].parameters["mode"] == 3
    res = simulate(system, record=[("a", "mode_out"), ("b", "mode_out")])
    assert res["a.mode_out"].tolist() == res["b.mode_out"].tolist() == [3.0] * 11
    theirs = oracle(edge["var"], 0.1, 1.0, ["mode_out"], mode=3)
    np.testing.assert_array_equal(res["a.mode_out"], theirs["mode_out"])
    early = simulate(system, record=[("a", "n")], stop_when=("b", "mode_out", "Boost"))
    assert early["time"][-1] == pytest.approx(0.1, abs=1e-15)


def test_enumeration_connection_to_an_integer_is_refused_before_instantiation(edge):
    comps = [Component("a", edge["var"]), Component("b", edge["var"])]
    with pytest.raises(SystemError, match="type mismatch, Enumeration -> Integer"):
        build_system("bad", comps, [Connection(("a", "mode_out"), ("b", "ui"))], 0.1, 1.0)


def test_string_parameters_outputs_and_connections(edge, tmp_path):
    comps = [Component("a", edge["var"], {"label": "from a"}), Component("b", edge["var"])]
    cons = [Connection(("a", "text"), ("b", "s_in"))]
    system = build_system("strings", comps, cons, 0.1, 0.3)
    csv = tmp_path / "strings.csv"
    res = simulate(system, record=[("a", "text"), ("b", "text"), ("b", "n")], result_file=csv)
    assert res["a.text"].tolist() == res["b.text"].tolist() == ["from a"] * 4
    assert '"from a","from a",3.0' in csv.read_text()
    ex = Execution(system)
    ex.initialize()
    ex.set("a", "label", "changed")
    ex.step()
    assert ex.get("b", "text") == "changed"
    ex.terminate()


def test_discard_with_termination_request_ends_cleanly_as_in_fmpy(edge):
    names = ["x", "t", "n"]
    ours = Execution(
        alone(edge["var"], 0.1, 1.0, stop_at=0.55), recorder=Recorder([("e", n) for n in names])
    )
    ours.initialize()
    ours.run_until()
    ours.terminate()
    assert ours.ended_by == "e"
    theirs = oracle(edge["var"], 0.1, 1.0, names, stop_at=0.55)
    # fmpy samples the last successful time twice (a regular and a forced row); one here
    assert theirs["time"][-1] == theirs["time"][-2]
    assert_like_fmpy(ours.result(), theirs[:-1], names)
    assert ours.result()["time"][-1] == pytest.approx(0.5, abs=1e-15)


def _calls(caplog, name):
    return [
        r.getMessage().split(": ", 1)[1]
        for r in caplog.records
        if r.name == "orchestrator.cosim.fmu" and r.getMessage().startswith(f"{name} [OK] logCalls")
    ]


def test_after_an_error_in_do_step_the_fmu_is_freed_not_terminated(edge, caplog):
    comps = [Component("a", edge["var"], {"fail_at": 0.3}), Component("b", edge["var"])]
    system = build_system("err", comps, [Connection(("a", "x"), ("b", "ur"))], 0.1, 1.0)
    with caplog.at_level(logging.DEBUG, "orchestrator.cosim.fmu"):
        with pytest.raises(FMUCallError, match="a: fmi2DoStep.* returned Error") as info:
            simulate(system, record=[("a", "x")])
    assert "Illegal call sequence" not in caplog.text
    assert _calls(caplog, "a")[-2:] == ["fmi2ExitInitializationMode", "fmi2FreeInstance"]
    assert _calls(caplog, "b")[-2:] == ["fmi2Terminate", "fmi2FreeInstance"]
    assert "freed without fmi2Terminate" in str(info.value)
    np.testing.assert_allclose(info.value.result["time"], [0.0, 0.1, 0.2, 0.3], atol=1e-15)


def test_a_failure_in_initialisation_mode_frees_every_fmu_without_terminate(edge, caplog):
    # b fails first, while a is still in initialisation mode (no fmi2Terminate there either)
    comps = [Component("b", edge["var"], {"fail_init": True}), Component("a", edge["var"])]
    system = build_system("init", comps, [], 0.1, 1.0)
    with caplog.at_level(logging.DEBUG, "orchestrator.cosim.fmu"):
        with pytest.raises(FMUCallError, match="b: fmi2ExitInitializationMode returned Error"):
            simulate(system)
    assert "Illegal call sequence" not in caplog.text
    for name in "ab":
        assert "fmi2Terminate" not in _calls(caplog, name)
        assert _calls(caplog, name)[-1] == "fmi2FreeInstance"


def test_direct_feedthrough_loops_are_warned_about_unless_accepted(edge):
    comps = [Component("a", edge["var"]), Component("b", edge["var"])]
    loop = [Connection(("a", "yr"), ("b", "ur")), Connection(("b", "yr"), ("a", "ur"))]
    with pytest.warns(AlgebraicLoopWarning, match="a.ur -> a.yr -> b.ur -> b.yr -> a.ur"):
        system = build_system("loop", comps, loop, 0.1, 1.0)
    assert system.algebraic_loops == (("a.ur", "a.yr", "b.ur", "b.yr", "a.ur"),)
    delayed = [Connection(("a", "x"), ("b", "ur")), Connection(("b", "yr"), ("a", "ur"))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert build_system("delayed", comps, delayed, 0.1, 1.0).algebraic_loops == ()
        build_system("accepted", comps, loop, 0.1, 1.0, accept_loop_delay=True)


def test_recording_problems_are_found_before_instantiation_and_the_end_is_kept(
    edge, caplog, tmp_path
):
    system = alone(edge["var"], 0.1, 1.0)
    with caplog.at_level(logging.DEBUG, "orchestrator.cosim.fmu"):
        with pytest.raises(InputError, match="whole multiple"):
            simulate(system, record=[("e", "x")], record_interval=0.15)
        with pytest.raises(InputError, match="no variable 'nope'"):
            simulate(system, record=[("e", "nope")])
        (tmp_path / "dir.csv").mkdir()
        with pytest.raises(InputError, match="cannot be written"):
            simulate(system, record=[("e", "x")], result_file=tmp_path / "dir.csv")
    assert "fmi2Instantiate" not in caplog.text
    res = simulate(system, record=[("e", "n")], record_interval=0.3)
    np.testing.assert_allclose(res["time"], [0.0, 0.3, 0.6, 0.9, 1.0], atol=1e-15)
    assert res["e.n"].tolist() == [0, 3, 6, 9, 10]


def test_values_set_during_a_run_are_checked(edge):
    ex = Execution(alone(edge["var"], 0.1, 1.0))
    ex.initialize()
    ex.set("e", "ui", np.int64(41))
    ex.step()
    assert ex.get("e", "yi") == 42
    with pytest.raises(InputError, match="int32"):
        ex.set("e", "ui", 2**40)
    with pytest.raises(InputError, match="only inputs and tunable parameters"):
        ex.set("e", "k", 2.0)
    ex.terminate()


def test_ssp_round_trip_with_enumeration_string_units_and_spaces(edge, tmp_path):
    spaced = tmp_path / "Edge Var.fmu"
    spaced.write_bytes(edge["var"].read_bytes())
    comps = [
        Component("a", spaced, {"mode": "Boost", "label": "x<&>", "x": 2.0, "ui": 3}),
        Component("b", edge["var"]),
    ]
    cons = [Connection(("a", "mode_out"), ("b", "mode_in")), Connection(("a", "x"), ("b", "ur"))]
    system = build_system("ssp", comps, cons, 0.1, 1.0)
    ssp = write_ssp(system, tmp_path / "s.ssp")
    back = read_ssp(ssp)
    assert dict(back.components[0].parameters) == dict(system.components[0].parameters)
    ssd = ET.fromstring(zipfile.ZipFile(ssp).read("SystemStructure.ssd"))
    assert ssd.find(".//{*}Component").get("source") == "resources/Edge%20Var.fmu"
    for name, xsd in (
        ("SystemStructure.ssd", "SystemStructureDescription.xsd"),
        ("resources/a.ssv", "SystemStructureParameterValues.xsd"),
    ):
        schema = etree.XMLSchema(etree.parse(str(SCHEMA_DIR / xsd)))
        schema.assertValid(etree.fromstring(zipfile.ZipFile(ssp).read(name)))
    ssv = zipfile.ZipFile(ssp).read("resources/a.ssv").decode()
    assert '<ssv:Enumeration value="Boost" name="Mode"' in ssv
    assert "<ssv:Units>" in ssv and '<ssc:Unit name="rad">' in ssv
    assert (
        '<ssc:Enumeration name="Mode"' in zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    )
    a = simulate(system, record=[("a", "x"), ("b", "mode_out")])
    b = simulate(back, record=[("a", "x"), ("b", "mode_out")])
    assert a["b.mode_out"][-1] == 3
    np.testing.assert_array_equal(a, b)


def test_fmu_log_messages_are_shown_on_request(edge):
    import io

    from orchestrator.cli import build_parser
    from orchestrator.cosim.execution import show_fmu_log

    for argv in (["-v", "run"], ["run", "-v"], ["run", "--verbose"]):
        assert build_parser().parse_args(argv).verbose is True
    assert build_parser().parse_args(["run"]).verbose is False
    stream = io.StringIO()
    handler = show_fmu_log(stream=stream)
    try:
        simulate(alone(edge["var"], 0.1, 0.2))
    finally:
        logging.getLogger("orchestrator.cosim.fmu").removeHandler(handler)
    assert "FMU e [OK] logCalls: fmi2Instantiate" in stream.getvalue()
    assert "FMU e [OK] logCalls: fmi2FreeInstance" in stream.getvalue()


def test_libcosim_refuses_enumerations_up_front_instead_of_aborting(edge, tmp_path):
    """libcosim's SSP parser calls std::terminate on ssc:Enumeration ("Don't know how to
    handle Enumeration type!"): the process would die; refuse before loading it."""
    from orchestrator.cosim.libcosim import run_libcosim

    comps = [Component("a", edge["var"], {"mode": "Boost"}), Component("b", edge["var"])]
    system = build_system("enum", comps, [], 0.1, 1.0, algorithm="jacobi")
    ssp = write_ssp(system, tmp_path / "enum.ssp")
    with pytest.raises(InputError, match=r"libcosim cannot read SSP Enumeration.*a\.mode"):
        run_libcosim(ssp, record=[("a", "x")])
