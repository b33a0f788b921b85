"""A plain C host (c_host.c) and the same host on fmpy, both driven by one plan file.

`write_plan` turns a validated system (orchestrator.cosim.system.System, e.g. the
default system) into the plan c_host.c reads (FMUs extracted, parameters, links grouped
per FMU pair and type, outputs to print); `compile_host` builds c_host with the system C
compiler against fmpy's FMI 2.0 headers; `fmpy_host` runs the same plan with the same
call sequence through fmpy's FMU2Slave (``python -m tests.c_host.host PLAN`` prints what
c_host prints), so that the two can be compared value for value and timed side by side.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from fmpy import extract
from fmpy.fmi2 import FMU2Slave

from tests.c_build import compile_c

HERE = Path(__file__).resolve().parent


def compile_host(dest: Path) -> Path:
    """Compile c_host.c into the folder `dest`; returns the executable."""
    return compile_c(HERE / "c_host.c", Path(dest) / "c_host", shared=False, libs=["-ldl"])


def write_plan(system, path: Path, unzip_root: Path, outputs) -> Path:
    """The plan of `system` (Gauss-Seidel in component order) at `path`; FMUs are extracted
    under `unzip_root`. `outputs`: (component, Real variable) pairs printed at the end."""
    names = [c.name for c in system.components]
    index = {n: k for k, n in enumerate(names)}
    lines = [f"step {system.step_size!r}", f"stop {system.stop_time!r}"]
    for c in system.components:
        info = system.fmus[c.name]
        folder = extract(str(c.source), unzipdir=str(Path(unzip_root) / c.name))
        lines.append(f"fmu {folder} {info.model_identifier} {info.guid} {c.name}")
    for c in system.components:
        variables = system.fmus[c.name].variables
        for name, value in c.parameters.items():
            v = variables[name]
            code = v.type[0]
            text = str(int(bool(value))) if code == "B" else str(value)
            if code == "R":
                text = repr(float(value))
            lines.append(f"param {index[c.name]} {code} {v.value_reference} {text}")
    groups: dict = {}
    for conn in system.connections:
        (a, va), (b, vb) = conn.start, conn.end
        start, end = system.fmus[a].variables[va], system.fmus[b].variables[vb]
        key = (index[a], index[b], start.type[0])
        groups.setdefault(key, []).append((start, end, conn.factor, conn.offset))
    for (a, b, code), items in groups.items():
        fields = [str(s.value_reference) for s, *_ in items]
        fields += [str(e.value_reference) for _, e, *_ in items]
        if code == "R":
            fields += [repr(float(f)) for *_, f, _ in items]
            fields += [repr(float(o)) for *_, o in items]
        lines.append(f"link {a} {b} {code} {len(items)} " + " ".join(fields))
    for comp, var in outputs:
        lines.append(f"out {index[comp]} {system.fmus[comp].variables[var].value_reference}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Path(path)


def read_plan(path: Path) -> dict:
    """The plan file as c_host.c reads it."""
    plan = {"fmus": [], "params": [], "links": [], "outs": []}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        word, _, rest = line.partition(" ")
        if word in ("step", "stop"):
            plan[word] = float(rest)
        elif word == "fmu":
            plan["fmus"].append(rest.split())
        elif word == "param":
            k, code, vr, value = rest.split(" ", 3)
            plan["params"].append((int(k), code, int(vr), value))
        elif word == "link":
            a, b, code, n, *f = rest.split()
            n = int(n)
            vrs = [int(x) for x in f[: 2 * n]]
            scale = [float(x) for x in f[2 * n :]] or [1.0] * n + [0.0] * n
            plan["links"].append((int(a), int(b), code, vrs[:n], vrs[n:], scale[:n], scale[n:]))
        elif word == "out":
            k, vr = rest.split()
            plan["outs"].append((int(k), int(vr)))
    return plan


def fmpy_host(plan_path: Path) -> tuple[list[tuple[int, int, float]], float]:
    """Run the plan with fmpy in this process, the call sequence of c_host.c; returns the
    (k, vr, value) outputs and the stepping loop's wall time per step [us]."""
    plan = read_plan(plan_path)
    fmus = []
    for folder, mi, guid, name in plan["fmus"]:
        fmu = FMU2Slave(guid=guid, unzipDirectory=folder, modelIdentifier=mi, instanceName=name)
        fmu.instantiate()
        fmus.append(fmu)
    for fmu in fmus:
        fmu.setupExperiment(startTime=0.0, stopTime=plan["stop"])
    for k, code, vr, value in plan["params"]:
        if code == "R":
            fmus[k].setReal([vr], [float(value)])
        elif code == "I":
            fmus[k].setInteger([vr], [int(value)])
        elif code == "B":
            fmus[k].setBoolean([vr], [value == "1"])
        else:
            fmus[k].setString([vr], [value])

    def feed(k):
        for a, b, code, vr_from, vr_to, factor, offset in plan["links"]:
            if b != k:
                continue
            if code == "R":
                values = fmus[a].getReal(vr_from)
                fmus[b].setReal(vr_to, [f * v + o for v, f, o in zip(values, factor, offset)])
            else:
                fmus[b].setInteger(vr_to, fmus[a].getInteger(vr_from))

    for fmu in fmus:
        fmu.enterInitializationMode()
    for k in range(len(fmus)):
        feed(k)
    for fmu in fmus:
        fmu.exitInitializationMode()
    h, steps = plan["step"], int(plan["stop"] / plan["step"] + 0.5)
    t0 = time.perf_counter()
    for s in range(steps):
        for k, fmu in enumerate(fmus):
            feed(k)
            fmu.doStep(currentCommunicationPoint=s * h, communicationStepSize=h)
    us = 1e6 * (time.perf_counter() - t0) / max(steps, 1)
    outs = [(k, vr, fmus[k].getReal([vr])[0]) for k, vr in plan["outs"]]
    for fmu in fmus:
        fmu.terminate()
        fmu.freeInstance()
    return outs, us


def parse_output(text: str) -> tuple[dict[tuple[int, int], float], float]:
    """(k, vr) -> value and the time per step [us] from what c_host (or main) printed."""
    outs, us = {}, float("nan")
    for line in text.splitlines():
        word, *rest = line.split()
        if word == "out":
            outs[(int(rest[0]), int(rest[1]))] = float(rest[2])
        elif word == "us_per_step":
            us = float(rest[0])
    return outs, us


def main(argv=None) -> int:
    """``python -m tests.c_host.host PLAN``: the plan on fmpy, printed as c_host prints it."""
    argv = sys.argv[1:] if argv is None else argv
    outs, us = fmpy_host(Path(argv[0]))
    for k, vr, value in outs:
        print(f"out {k} {vr} {value!r}")
    print(f"us_per_step {us:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
