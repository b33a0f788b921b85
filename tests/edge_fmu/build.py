"""Build the Edge test FMU (edge.c) with the system C compiler against fmpy's FMI 2.0
headers, as tests/vendor_plant is built; ``variable_step`` sets its
canHandleVariableCommunicationStepSize (EdgeVar.fmu / EdgeFixed.fmu)."""

from __future__ import annotations

import uuid
from pathlib import Path

from tests.c_build import compile_c, zip_fmu

HERE = Path(__file__).resolve().parent

#: name, causality, variability, initial, type element (vr = position in the list)
VARIABLES = [
    ("x", "output", "continuous", "exact", '<Real unit="rad" start="1.0"/>'),
    ("k", "parameter", "fixed", "exact", '<Real start="1.0" min="0" max="10"/>'),
    ("t", "output", "continuous", None, "<Real/>"),
    ("h_last", "output", "continuous", None, "<Real/>"),
    ("ur", "input", "continuous", None, '<Real start="0.0"/>'),
    ("yr", "output", "continuous", None, "<Real/>"),
    ("ui", "input", "discrete", None, '<Integer start="0"/>'),
    ("yi", "output", "discrete", None, "<Integer/>"),
    ("mode", "parameter", "tunable", "exact", '<Enumeration declaredType="Mode" start="2"/>'),
    ("mode_in", "input", "discrete", None, '<Enumeration declaredType="Mode" start="1"/>'),
    ("mode_out", "output", "discrete", None, '<Enumeration declaredType="Mode"/>'),
    ("label", "parameter", "tunable", "exact", '<String start="edge"/>'),
    ("text", "output", "discrete", None, "<String/>"),
    ("s_in", "input", "discrete", None, '<String start=""/>'),
    ("stop_at", "parameter", "fixed", "exact", '<Real start="1e300"/>'),
    ("fail_at", "parameter", "fixed", "exact", '<Real start="1e300"/>'),
    ("fail_init", "parameter", "fixed", "exact", '<Boolean start="false"/>'),
    ("n", "output", "discrete", None, "<Integer/>"),
]
#: output -> the inputs it depends on directly (1-based indices of VARIABLES)
DEPENDENCIES = {
    "x": "",
    "t": "",
    "h_last": "",
    "yr": "5",
    "yi": "7",
    "mode_out": "10",
    "text": "14",
    "n": "",
}


def model_description(model_identifier: str, variable_step: bool, guid: str) -> str:
    rows = []
    for vr, (name, causality, variability, initial, element) in enumerate(VARIABLES):
        init = f' initial="{initial}"' if initial else ""
        rows.append(
            f'<ScalarVariable name="{name}" valueReference="{vr}" causality="{causality}" '
            f'variability="{variability}"{init}>{element}</ScalarVariable>'
        )
    index = {name: i + 1 for i, (name, *_) in enumerate(VARIABLES)}
    outputs = "".join(
        f'<Unknown index="{index[n]}" dependencies="{d}"/>' for n, d in DEPENDENCIES.items()
    )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="2.0" modelName="{model_identifier}" guid="{guid}" '
        'variableNamingConvention="flat">'
        f'<CoSimulation modelIdentifier="{model_identifier}" '
        f'canHandleVariableCommunicationStepSize="{str(variable_step).lower()}"/>'
        '<UnitDefinitions><Unit name="rad"><BaseUnit rad="1"/></Unit></UnitDefinitions>'
        '<TypeDefinitions><SimpleType name="Mode"><Enumeration>'
        '<Item name="Off" value="1"/><Item name="On" value="2"/><Item name="Boost" value="3"/>'
        "</Enumeration></SimpleType></TypeDefinitions>"
        '<LogCategories><Category name="logCalls"/><Category name="logStatusError"/>'
        '<Category name="logStatusDiscard"/></LogCategories>'
        f"<ModelVariables>{''.join(rows)}</ModelVariables>"
        f"<ModelStructure><Outputs>{outputs}</Outputs></ModelStructure>"
        "</fmiModelDescription>\n"
    )


def build_edge_fmu(dest, variable_step: bool = True) -> Path:
    """Compile edge.c and zip EdgeVar.fmu (variable step) or EdgeFixed.fmu into ``dest``."""
    model_identifier = "EdgeVar" if variable_step else "EdgeFixed"
    work = Path(dest) / f"{model_identifier}_build"
    (work / "binaries" / "linux64").mkdir(parents=True, exist_ok=True)
    compile_c(
        HERE / "edge.c",
        work / "binaries" / "linux64" / f"{model_identifier}.so",
        shared=True,
        flags=["-Wno-unused-variable"],
    )
    guid = "{" + str(uuid.uuid4()) + "}"
    (work / "modelDescription.xml").write_text(
        model_description(model_identifier, variable_step, guid)
    )
    return zip_fmu(work, Path(dest) / f"{model_identifier}.fmu")
