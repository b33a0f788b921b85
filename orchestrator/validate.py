"""`powerbalance validate`: fmpy's FMU validation plus the project's plant port contract and
the checks `run` makes of an FMU (archive entries, a loadable binary for this platform, FMI
2.0 co-simulation)."""

from __future__ import annotations

import re
from pathlib import Path

from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmus.ports import check_ports, plant_contract
from orchestrator.cosim.system import read_fmu_info
from orchestrator.fmu_archive import archive_problems


def contract_problems(model_description) -> list[str]:
    """Port contract problems of a plant FMU (docs/architecture.md), [] if it complies.

    An FMU counts as a plant if it has inputs u[1]..u[N]; it must then meet
    `fmus.ports.plant_contract(N)` (u[1..N] inputs [s], the four shaft outputs).
    """
    variables = model_description.modelVariables
    n = sum(1 for v in variables if v.causality == "input" and re.fullmatch(r"u\[\d+\]", v.name))
    if not n:
        return []
    return [f"plant contract: {p}" for p in check_ports(plant_contract(n), variables)]


def validate_fmu_file(path: Path) -> list[str]:
    """All problems of one .fmu file: unreadable, fmpy validation, plant port contract."""
    path = Path(path)
    if not path.is_file():
        return [f"file not found: {path}"]
    unsafe = archive_problems(path)  # before fmpy reads it
    if unsafe:
        return unsafe
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # fmpy raises zip, XML and schema errors of several types
        return [f"not a readable FMU: {exc}"]
    problems = [str(p) for p in validate_fmu(str(path))] + contract_problems(md)
    _, unusable = read_fmu_info(path)  # what `run` refuses too: no binary for this platform
    return problems + [p for p in unusable if p not in problems]
