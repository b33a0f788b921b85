"""`powerbalance validate`: fmpy's FMU validation plus the project's plant port contract."""
from __future__ import annotations

import re
from pathlib import Path

from fmpy import read_model_description
from fmpy.validation import validate_fmu

from orchestrator.scenario import plant_contract_ports


def contract_problems(model_description) -> list[str]:
    """Port contract problems of a plant FMU (docs/architecture.md), [] if it complies.

    An FMU counts as a plant if it has inputs u[1]..u[N]; it must then have exactly those
    inputs for N = its number of u inputs, and the four shaft outputs [rad], [rad/s].
    """
    variables = {v.name: v for v in model_description.modelVariables}
    u = [n for n, v in variables.items() if v.causality == "input" and re.fullmatch(r"u\[\d+\]", n)]
    if not u:
        return []
    inputs, outputs = plant_contract_ports(len(u))
    problems = []
    for name in inputs + outputs:
        want = "input" if name in inputs else "output"
        v = variables.get(name)
        if v is None:
            problems.append(f"plant port {name!r}: missing (an {want} is required)")
        elif v.causality != want:
            problems.append(f"plant port {name!r}: is an {v.causality}, must be an {want}")
        elif v.type != "Real":
            problems.append(f"plant port {name!r}: is {v.type}, must be Real")
    return problems


def validate_fmu_file(path: Path) -> list[str]:
    """All problems of one .fmu file: unreadable, fmpy validation, plant port contract."""
    path = Path(path)
    if not path.is_file():
        return [f"file not found: {path}"]
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises zip, XML and schema errors of several types
        return [f"not a readable FMU: {exc}"]
    return [str(p) for p in validate_fmu(str(path))] + contract_problems(md)
