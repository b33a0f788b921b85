"""SSP 1.0 system structure files: read and write `.ssp` (and unpacked `.ssd`) systems.

A `.ssp` is a zip with ``SystemStructure.ssd`` at its root, the FMUs under
``resources/`` and one parameter set ``resources/<component>.ssv`` per component that
has parameters (bound with ``ssd:ParameterBinding``). Connections carry an optional
``ssc:LinearTransformation`` (factor, offset); connectors carry the FMU's units, defined
in ``ssd:Units`` (and in ``ssv:Units`` of each .ssv whose values carry a unit);
Enumeration connectors and values name their type, defined in ``ssd:Enumerations``
(``ssv:Enumeration value`` is the item name). FMU and parameter set ``source`` URIs are
percent-encoded when written and decoded when read. SSP 1.0 has no element for the communication step, so it is written
twice as annotations of ``ssd:DefaultExperiment``: libcosim's
``osp:FixedStepAlgorithm baseStepSize`` under ``com.opensimulationplatform`` (so that
``libcosimpy.CosimExecution.from_ssp_file`` runs it) and this project's own
``pb:Master stepSize algorithm`` under ``org.powerbalance`` (with the algorithm the system
is built for: gauss-seidel or jacobi).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from urllib.parse import quote, unquote

from orchestrator.cosim.errors import InputError
from orchestrator.cosim.system import SI_EXPONENTS, UNITS, Component, Connection, build_system
from orchestrator.cosim.values import item_name

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "pb": "urn:powerbalance:ssp:master",
}
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)

SSD_NAME = "SystemStructure.ssd"

_KIND = {
    "input": "input",
    "output": "output",
    "parameter": "parameter",
    "calculatedParameter": "calculatedParameter",
}


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _literal(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _units_element(parent, tag: str, units) -> None:
    """``tag`` (ssd:Units or ssv:Units) with an ssc:Unit per unit name, if any."""
    if not units:
        return
    units_el = ET.SubElement(parent, tag)
    for unit in sorted(units):
        si, factor, offset = UNITS[unit]
        unit_el = ET.SubElement(units_el, _q("ssc", "Unit"), name=unit)
        attrs = {k: str(v) for k, v in SI_EXPONENTS[si].items()}
        attrs.update(factor=repr(factor), offset=repr(offset))
        ET.SubElement(unit_el, _q("ssc", "BaseUnit"), attrs)


def _enumerations_element(parent, tag: str, variables) -> None:
    """``tag`` with an ssc:Enumeration per enumeration type of ``variables``, if any."""
    types = {v.declared_type: v.items for v in variables if v.type == "Enumeration"}
    if not types:
        return
    enums = ET.SubElement(parent, tag)
    for type_name in sorted(types):
        enum = ET.SubElement(enums, _q("ssc", "Enumeration"), name=type_name)
        for item, value in types[type_name]:
            ET.SubElement(enum, _q("ssc", "Item"), name=item, value=str(value))


def _parameter_set(name: str, parameters: dict, variables) -> bytes:
    root = ET.Element(_q("ssv", "ParameterSet"), version="1.0", name=name)
    params = ET.SubElement(root, _q("ssv", "Parameters"))
    units = set()
    for pname, value in parameters.items():
        var = variables[pname]
        param = ET.SubElement(params, _q("ssv", "Parameter"), name=pname)
        if var.type == "Enumeration":
            attrs = {"value": item_name(var, value), "name": var.declared_type}
        else:
            attrs = {"value": _literal(float(value) if var.type == "Real" else value)}
        if var.type == "Real" and var.unit in UNITS:
            attrs["unit"] = var.unit
            units.add(var.unit)
        ET.SubElement(param, _q("ssv", var.type), attrs)
    _enumerations_element(root, _q("ssv", "Enumerations"), [variables[p] for p in parameters])
    _units_element(root, _q("ssv", "Units"), units)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _fmu_names(system) -> dict[Path, str]:
    """Resource file name of each FMU file, unique in the archive."""
    names: dict[Path, str] = {}
    for comp in system.components:
        path = Path(comp.source)
        if path not in names:
            name = path.name
            if name in names.values():
                name = f"{comp.name}_{path.name}"
            names[path] = name
    return names


def system_to_ssd(system, fmu_names: dict[Path, str] | None = None) -> bytes:
    """The SystemStructure.ssd text of ``system`` (FMUs referenced as resources/<name>)."""
    fmu_names = fmu_names or _fmu_names(system)
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=system.name)
    sys_el = ET.SubElement(root, _q("ssd", "System"), name=system.name)
    elements = ET.SubElement(sys_el, _q("ssd", "Elements"))
    used: dict[str, list[str]] = {c.name: [] for c in system.components}
    for con in system.connections:
        for comp, var in (con.start, con.end):
            if var not in used[comp]:
                used[comp].append(var)
    units, enumerated = set(), []
    for comp in system.components:
        el = ET.SubElement(
            elements,
            _q("ssd", "Component"),
            name=comp.name,
            type="application/x-fmu-sharedlibrary",
            source=quote(f"resources/{fmu_names[Path(comp.source)]}"),
        )
        variables = system.fmus[comp.name].variables
        names = used[comp.name] + [p for p in comp.parameters if p not in used[comp.name]]
        if names:
            connectors = ET.SubElement(el, _q("ssd", "Connectors"))
            for name in names:
                var = variables[name]
                conn = ET.SubElement(
                    connectors,
                    _q("ssd", "Connector"),
                    name=name,
                    kind=_KIND.get(var.causality, "inout"),
                )
                type_el = ET.SubElement(conn, _q("ssc", var.type))
                if var.type == "Enumeration":
                    type_el.set("name", var.declared_type)
                    enumerated.append(var)
                if var.type == "Real" and var.unit in UNITS:
                    type_el.set("unit", var.unit)
                    units.add(var.unit)
        if comp.parameters:
            bindings = ET.SubElement(el, _q("ssd", "ParameterBindings"))
            ET.SubElement(
                bindings, _q("ssd", "ParameterBinding"), source=quote(f"resources/{comp.name}.ssv")
            )
    if system.connections:
        connections = ET.SubElement(sys_el, _q("ssd", "Connections"))
        for con in system.connections:
            el = ET.SubElement(
                connections,
                _q("ssd", "Connection"),
                startElement=con.start[0],
                startConnector=con.start[1],
                endElement=con.end[0],
                endConnector=con.end[1],
            )
            if not con.is_identity:
                ET.SubElement(
                    el,
                    _q("ssc", "LinearTransformation"),
                    factor=repr(float(con.factor)),
                    offset=repr(float(con.offset)),
                )
    _enumerations_element(root, _q("ssd", "Enumerations"), enumerated)
    _units_element(root, _q("ssd", "Units"), units)
    experiment = ET.SubElement(
        root,
        _q("ssd", "DefaultExperiment"),
        startTime=repr(system.start_time),
        stopTime=repr(system.stop_time),
    )
    annotations = ET.SubElement(experiment, _q("ssd", "Annotations"))
    osp = ET.SubElement(annotations, _q("ssc", "Annotation"), type="com.opensimulationplatform")
    algorithm = ET.SubElement(osp, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(system.step_size))
    own = ET.SubElement(annotations, _q("ssc", "Annotation"), type="org.powerbalance")
    ET.SubElement(
        own, _q("pb", "Master"), stepSize=repr(system.step_size), algorithm=system.algorithm
    )
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def write_ssp(system, path) -> Path:
    """Write ``system`` as an SSP 1.0 archive at ``path`` (.ssp) with its FMUs and parameters."""
    path = Path(path)
    if path.suffix != ".ssp":
        raise InputError(f"SSP file name {str(path)!r} must end in .ssp")
    path.parent.mkdir(parents=True, exist_ok=True)
    fmu_names = _fmu_names(system)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(SSD_NAME, system_to_ssd(system, fmu_names))
        for source, name in fmu_names.items():
            zf.write(source, f"resources/{name}")
        for comp in system.components:
            if comp.parameters:
                zf.writestr(
                    f"resources/{comp.name}.ssv",
                    _parameter_set(comp.name, comp.parameters, system.fmus[comp.name].variables),
                )
    return path


def unpack_ssp(path, directory=None) -> Path:
    """Extract a .ssp into ``directory`` (default: a temporary one removed at exit); returns the .ssd."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise InputError(f"SSP file {str(path)!r} does not exist or is not a zip archive")
    if directory is None:
        directory = tempfile.mkdtemp(prefix="ssp-")
        atexit.register(shutil.rmtree, directory, True)
    with zipfile.ZipFile(path) as zf:
        if SSD_NAME not in zf.namelist():
            raise InputError(f"SSP file {str(path)!r} has no {SSD_NAME} at its root")
        zf.extractall(directory)
    return Path(directory) / SSD_NAME


def _value(el, fmi_type: str):
    text = el.get("value")
    if fmi_type == "Real":
        return float(text)
    if fmi_type == "Integer":
        return int(text)
    if fmi_type == "Boolean":
        return text.strip().lower() in ("true", "1")
    return text  # String; Enumeration: the item name, checked by build_system


def _read_parameter_set(root) -> dict:
    values = {}
    for param in root.iterfind("ssv:Parameters/ssv:Parameter", NS):
        for fmi_type in ("Real", "Integer", "Boolean", "String", "Enumeration"):
            el = param.find(f"ssv:{fmi_type}", NS)
            if el is not None:
                values[param.get("name")] = _value(el, fmi_type)
    return values


def _algorithm(root) -> str:
    el = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/pb:Master", NS)
    return el.get("algorithm", "gauss-seidel") if el is not None else "jacobi"


def _step_size(root) -> float | None:
    for xpath, attr in (
        ("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/pb:Master", "stepSize"),
        (
            "ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
            "osp:FixedStepAlgorithm",
            "baseStepSize",
        ),
    ):
        el = root.find(xpath, NS)
        if el is not None:
            return float(el.get(attr))
    return None


def read_ssp(path, step_size: float | None = None, stop_time: float | None = None, unpack_dir=None):
    """Read a .ssp archive, an unpacked directory or its SystemStructure.ssd into a System.

    ``step_size`` and ``stop_time`` [s] override the file's annotation and
    DefaultExperiment. The algorithm is the file's ``pb:Master`` one, Jacobi for a file
    without it (another tool's: Jacobi is what libcosim and fmpy's simulate_ssp run).
    The system is validated (`orchestrator.cosim.system.build_system`).
    """
    path = Path(path)
    if path.is_dir():
        path = path / SSD_NAME
    ssd = unpack_ssp(path, unpack_dir) if path.suffix == ".ssp" else path
    if not ssd.is_file():
        raise InputError(f"system structure file {str(ssd)!r} does not exist")
    base = ssd.parent
    try:
        root = ET.parse(ssd).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{str(ssd)!r} is not well-formed XML: {exc}") from None
    system_el = root.find("ssd:System", NS)
    if system_el is None:
        raise InputError(f"{str(ssd)!r} has no ssd:System element")
    unsupported = [
        f"nested system {el.get('name')!r} (only flat systems of FMU components)"
        for el in system_el.iterfind("ssd:Elements/ssd:System", NS)
    ]
    unsupported += [
        f"connection {el.get('startConnector')!r} -> {el.get('endConnector')!r} "
        "to a connector of the system itself (only component to component)"
        for el in system_el.iterfind("ssd:Connections/ssd:Connection", NS)
        if el.get("startElement") is None or el.get("endElement") is None
    ]
    if unsupported:
        raise InputError(f"{str(ssd)!r}: not supported: " + "; ".join(unsupported))
    components = []
    for el in system_el.iterfind("ssd:Elements/ssd:Component", NS):
        parameters = {}
        for binding in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            if binding.get("source"):
                source = base / unquote(binding.get("source"))
                if not source.is_file():
                    raise InputError(
                        f"component {el.get('name')!r}: parameter set "
                        f"{binding.get('source')!r} does not exist"
                    )
                parameters.update(_read_parameter_set(ET.parse(source).getroot()))
            inline = binding.find("ssd:ParameterValues/ssv:ParameterSet", NS)
            if inline is not None:
                parameters.update(_read_parameter_set(inline))
        components.append(
            Component(el.get("name"), base / unquote(el.get("source", "")), parameters)
        )
    connections = []
    for el in system_el.iterfind("ssd:Connections/ssd:Connection", NS):
        lt = el.find("ssc:LinearTransformation", NS)
        factor = float(lt.get("factor", 1.0)) if lt is not None else 1.0
        offset = float(lt.get("offset", 0.0)) if lt is not None else 0.0
        connections.append(
            Connection(
                (el.get("startElement"), el.get("startConnector")),
                (el.get("endElement"), el.get("endConnector")),
                factor,
                offset,
            )
        )
    experiment = root.find("ssd:DefaultExperiment", NS)
    start = float(experiment.get("startTime", 0.0)) if experiment is not None else 0.0
    if stop_time is None:
        if experiment is None or experiment.get("stopTime") is None:
            raise InputError(f"{str(ssd)!r} has no DefaultExperiment stopTime; pass stop_time")
        stop_time = float(experiment.get("stopTime"))
    if step_size is None:
        step_size = _step_size(root)
        if step_size is None:
            raise InputError(
                f"{str(ssd)!r} has no step size annotation "
                "(osp:FixedStepAlgorithm baseStepSize); pass step_size"
            )
    return build_system(
        system_el.get("name") or root.get("name"),
        components,
        connections,
        step_size,
        stop_time,
        start,
        _algorithm(root),
    )
