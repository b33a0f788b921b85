"""Build the vendor-style C plant FMU (VendorPlant.fmu) with the system C compiler.

`plant_data` writes its resource file from the project's engine data and cylinder
tables (models/cylinder.py) with unequal cylinders; `build_vendor_plant` compiles
vendor_plant.c against the FMI 2.0 headers shipped with fmpy, writes a
modelDescription.xml with the vendor's names and units (ms, deg, rpm, kJ) and zips
the FMU.
"""

from __future__ import annotations

import math
import uuid
from pathlib import Path

import numpy as np

from tests.c_build import compile_c, zip_fmu

HERE = Path(__file__).resolve().parent
MODEL_IDENTIFIER = "VendorPlant"


#: contract port -> vendor port, for a plant of n cylinders (units come from the FMU)
def port_map(n_cyl: int) -> dict[str, str]:
    """The port map that fits VendorPlant to the project's plant contract."""
    ports = {f"u[{n}]": f"Cyl{n}_InjDur" for n in range(1, n_cyl + 1)}
    ports.update(
        flywheel_angle="FW_Angle",
        flywheel_speed="FW_Speed",
        generator_angle="GEN_Angle",
        generator_speed="GEN_Speed",
    )
    return ports


def plant_data(engine, load: float, fuel_gain, u_start_ms: float, n_table: int = 7200) -> str:
    """Text of resources/plant_data.txt for ``engine`` at ``load`` with per-cylinder fuel gains.

    The crank group lumps flange, cranks and gear (cycle-mean inertia); the shaft to the
    flywheel is the engine's last shaft segment; flywheel, coupling, generator and grid
    are the engine's. Torque table: models.cylinder tables at ``load`` on ``n_table`` points.
    """
    from models.cylinder import cylinder_tables

    tables = cylinder_tables(engine, load)
    j = engine.mean_inertia_kg_m2
    fw, gen = engine.flywheel_index, engine.generator_index
    theta = -math.pi + 4.0 * math.pi * np.arange(n_table) / n_table
    values = tables.evaluate(theta)
    t_mot, t_comb = values[:, 0], values[:, 1]
    lines = [
        "# VendorPlant data: SI units, angles in degrees where the key says so",
        f"n_cyl {engine.n_cyl}",
        f"J_crank {float(j[:fw].sum())!r}",
        f"J_flywheel {float(j[fw])!r}",
        f"J_generator {float(j[gen])!r}",
        f"K_shaft {float(engine.shaft_stiffness_Nm_rad[fw - 1])!r}",
        f"C_shaft {float(engine.shaft_damping_Nms_rad[fw - 1])!r}",
        f"K_coupling {float(engine.coupling_stiffness_Nm_rad)!r}",
        f"C_coupling {float(engine.coupling_damping_Nms_rad)!r}",
        f"K_grid {float(engine.grid_stiffness_Nm_rad)!r}",
        f"C_grid {float(engine.grid_damping_Nms_rad)!r}",
        f"omega_sync {float(engine.omega_rad_s)!r}",
        f"T_friction {float(engine.n_cyl * engine.friction_torque_Nm)!r}",
        f"injector_rate {float(engine.injector_rate_kg_s)!r}",
        f"injector_dead {float(engine.injector_dead_time_s)!r}",
        f"u_start_ms {float(u_start_ms)!r}",
        f"work_motored {float(tables.work_motored_J)!r}",
        f"work_comb {float(tables.work_comb_J_per_kg)!r}",
        "fuel_gain " + " ".join(repr(float(g)) for g in fuel_gain),
        "tdc_deg " + " ".join(repr(float(math.degrees(t))) for t in engine.tdc_rad),
        f"table {n_table}",
    ]
    lines += [
        f"{math.degrees(th)!r} {float(a)!r} {float(b)!r}"
        for th, a, b in zip(theta.tolist(), t_mot, t_comb)
    ]
    return "\n".join(lines) + "\n"


def model_description(n_cyl: int, u_start_ms: float, guid: str) -> str:
    """modelDescription.xml with the vendor's names and units, outputs and initial unknowns."""
    variables, outputs = [], []

    def real(name, vr, causality, unit, description, start=None):
        attrs = f'causality="{causality}" variability="continuous"'
        if causality == "output":
            attrs += ' initial="calculated"'
        start_attr = f' start="{start!r}"' if start is not None else ""
        variables.append(
            f'<ScalarVariable name="{name}" valueReference="{vr}" {attrs} '
            f'description="{description}"><Real unit="{unit}"{start_attr}/>'
            f"</ScalarVariable>"
        )
        if causality == "output":
            outputs.append(len(variables))

    for n in range(1, n_cyl + 1):
        real(f"Cyl{n}_InjDur", n, "input", "ms", f"injection duration cylinder {n}", u_start_ms)
    real("FW_Angle", 101, "output", "deg", "flywheel angle, 0 = cylinder 1 firing TDC")
    real("FW_Speed", 102, "output", "rpm", "flywheel speed")
    real("GEN_Angle", 103, "output", "deg", "generator rotor angle")
    real("GEN_Speed", 104, "output", "rpm", "generator rotor speed")
    for n in range(1, n_cyl + 1):
        real(f"Cyl{n}_Wi", 200 + n, "output", "kJ", f"indicated work per cycle cylinder {n}")
    variables.append(
        '<ScalarVariable name="Substeps" valueReference="300" causality="parameter" '
        'variability="fixed" description="RK4 steps per communication step">'
        '<Integer start="40"/></ScalarVariable>'
    )
    units = "".join(
        f'<Unit name="{name}"><BaseUnit {base} factor="{factor!r}"/></Unit>'
        for name, base, factor in (
            ("ms", 's="1"', 1e-3),
            ("deg", 'rad="1"', math.pi / 180),
            ("rpm", 'rad="1" s="-1"', math.pi / 30),
            ("kJ", 'kg="1" m="2" s="-2"', 1e3),
        )
    )
    unknowns = "".join(f'<Unknown index="{i}"/>' for i in outputs)
    return (
        f'<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="2.0" modelName="{MODEL_IDENTIFIER}" guid="{guid}" '
        f'generationTool="hand-written C" variableNamingConvention="flat">'
        f'<CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
        f'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true" '
        f'canSerializeFMUstate="true"/>'
        f"<UnitDefinitions>{units}</UnitDefinitions>"
        f'<DefaultExperiment stepSize="0.002"/>'
        f"<ModelVariables>{''.join(variables)}</ModelVariables>"
        f"<ModelStructure><Outputs>{unknowns}</Outputs>"
        f"<InitialUnknowns>{unknowns}</InitialUnknowns></ModelStructure>"
        f"</fmiModelDescription>\n"
    )


def build_vendor_plant(dest, data_text: str, n_cyl: int, u_start_ms: float) -> Path:
    """Compile and package VendorPlant.fmu into ``dest``; returns its path.

    ``u_start_ms`` must be the value written into ``data_text`` (the FMU's start value).
    """
    dest = Path(dest)
    work = dest / "vendor_plant_build"
    (work / "binaries" / "linux64").mkdir(parents=True, exist_ok=True)
    (work / "resources").mkdir(exist_ok=True)
    library = work / "binaries" / "linux64" / f"{MODEL_IDENTIFIER}.so"
    compile_c(HERE / "vendor_plant.c", library, shared=True, libs=["-lm"])
    (work / "resources" / "plant_data.txt").write_text(data_text)
    (work / "modelDescription.xml").write_text(
        model_description(n_cyl, u_start_ms, "{" + str(uuid.uuid4()) + "}")
    )
    return zip_fmu(work, dest / f"{MODEL_IDENTIFIER}.fmu")
