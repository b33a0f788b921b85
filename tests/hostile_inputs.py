"""Generated hostile inputs (issue 17): scenario, engine and sweep files and FMU archives
with values at and beyond their limits, names that are paths, wrong types, non-UTF-8 bytes,
deep nesting; and the check that the command line answers each with exit 0 or exit 2
naming a key or a file, never a traceback, a hang or a write outside the allowed folders.

Used by tests/test_hostile_fuzz.py (hypothesis draws the seeds) and by
studies/hostile_inputs.py (the figures)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import random
import re
import signal
import tomllib
import zipfile
from pathlib import Path

from models.engine_data import ENGINE_DIR
from orchestrator.scenario import SECTIONS, load_scenario, scenario_to_toml

PAPER = tomllib.loads(scenario_to_toml(load_scenario("paper")))
W7L32 = (ENGINE_DIR / "w7l32.toml").read_text(encoding="utf-8")
SHORT = {"iterations": 1, "settle_cycles": 1, "average_cycles": 2}
KINDS = ("scenario", "engine", "sweep", "fmu")

#: A path outside every allowed folder, which hostile names aim at (relative to the work
#: folder: ../outside/...; absolute: its full path).
OUTSIDE = "outside"


def _names(outside: Path) -> list:
    return [
        f"{outside}/victim",
        f"../{OUTSIDE}/victim",
        "..",
        "../..",
        ".hidden",
        "a/b",
        "a\\b",
        'a"b',
        "a\x00b",
        "a\nb",
        "x" * 300,
        "",
        " ",
        "ok-name",
    ]


def _numbers(meta) -> list:
    values = [
        0,
        -1,
        1,
        2**31 - 1,
        2**31,
        2**32,
        2**63,
        10**30,
        1e308,
        -1e308,
        1e-9,
        1e-5,
        0.01,
        float("nan"),
        float("inf"),
        -0.0,
        True,
        "1",
        [1.0],
        {"a": 1},
    ]
    for bound in (meta.get("lo"), meta.get("hi")):
        if bound is not None:
            values += [bound, bound * (1 + 1e-9) + 1e-12, bound * (1 - 1e-9) - 1e-12]
            values += [bound * 0.5, bound * 2]
    return values


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # escapes control characters as \\uXXXX (valid TOML)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{ " + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + " }"


def to_toml(data: dict) -> str:
    top = [f"{json.dumps(k)} = {_toml(v)}" for k, v in data.items() if not isinstance(v, dict)]
    tables = [
        f"\n[{json.dumps(k)}]\n"
        + "".join(f"{json.dumps(kk)} = {_toml(vv)}\n" for kk, vv in v.items())
        for k, v in data.items()
        if isinstance(v, dict)
    ]
    return "\n".join(top) + "\n" + "".join(tables)


def _hostile_value(rng: random.Random, meta, outside: Path):
    kind = meta["kind"]
    if kind in ("float", "int", "floats"):
        value = rng.choice(_numbers(meta))
        return [value] * rng.choice([1, 7, 8]) if kind == "floats" and rng.random() < 0.7 else value
    if kind in ("engine", "file"):
        return rng.choice(_names(outside) + ["w7l32", "w6l32", "/dev/zero", "/etc/passwd"])
    if kind == "choice":
        return rng.choice(list(meta["choices"]) + ["", "x", 1])
    if kind == "ports":
        return rng.choice([{}, {"u[1]": "x"}, {"nope": "x"}, {"u[1]": 1}])
    return rng.choice([True, False, 0, "true"])


def scenario_case(rng: random.Random, work: Path, outside: Path) -> tuple[dict, list[str]]:
    """A scenario file (one to three hostile edits of the paper case, short controller)."""
    data = json.loads(json.dumps(PAPER))
    data["controller"].update(SHORT)
    fields = [(s, f) for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)]
    for _ in range(rng.randint(1, 3)):
        op = rng.random()
        if op < 0.1:
            data["name"] = rng.choice(_names(outside))
        elif op < 0.15:
            data[rng.choice(["x", "engine", "faults"])] = rng.choice([1, "x", [1], {"y": 2}])
        else:
            section, f = rng.choice(fields)
            if not isinstance(data.get(section), dict):
                data[section] = {}
            meta = f.metadata
            if rng.random() < 0.4 and meta["kind"] in ("float", "int") and meta["hi"] is not None:
                lo = meta["lo"] if meta["lo"] is not None else 0  # a value within its range
                value = lo + (meta["hi"] - lo) * rng.random() ** 3
                data[section][f.name] = round(value) if meta["kind"] == "int" else value
            else:
                data[section][f.name] = _hostile_value(rng, meta, outside)
    if not isinstance(data.get("injectors"), dict) or "gain" not in data["injectors"]:
        data["injectors"] = {}
    text = to_toml(data)
    if rng.random() < 0.05:
        return {"s.toml": b"x = " + b"[" * 3000 + b"]" * 3000}, ["s.toml"]
    if rng.random() < 0.05:
        return {"s.toml": text.encode()[: rng.randint(0, len(text))] + b"\xff\xfe"}, ["s.toml"]
    return {"s.toml": text.encode()}, ["s.toml"]


def engine_case(rng: random.Random, work: Path, outside: Path) -> tuple[dict, list[str]]:
    """An engine file with a hostile field, run at another speed (a variant is written)."""
    text = W7L32
    field = rng.choice(
        [
            "name",
            "n_cyl",
            "speed_rpm",
            "rated_power_W",
            "bore_m",
            "u_max_s",
            "stiffness_Nm_rad",
            "firing_order",
            "bytes",
            "nesting",
        ]
    )
    if field == "name":
        text = re.sub(
            r"^name = .*$",
            lambda m: f"name = {_toml(rng.choice(_names(outside)))}",
            text,
            count=1,
            flags=re.M,
        )
    elif field == "bytes":
        text = text.replace("[S]", "\udcff", 1)
    elif field == "nesting":
        text += "\n[extra]\nx = " + "[" * 3000 + "]" * 3000 + "\n"
    elif rng.random() < 0.4 and field in ("speed_rpm", "rated_power_W", "bore_m", "u_max_s"):
        factor = rng.uniform(0.8, 1.2)  # a plausible engine
        text = re.sub(
            rf"^({field} = )([0-9.e+-]+)",
            lambda m: f"{m.group(1)}{float(m.group(2)) * factor!r}",
            text,
            count=1,
            flags=re.M,
        )
    else:
        value = rng.choice(_numbers({"lo": None, "hi": None}) + [20, 64, 1000])
        text = re.sub(
            rf"^{field} = [^#\n]*",
            lambda m: f"{field} = {_toml(value)} ",
            text,
            count=1,
            flags=re.M,
        )
    scenario = {
        "engine": {"data": "e.toml", "speed_rpm": rng.choice([700.0, 500.0, 750.0])},
        "controller": SHORT,
    }
    if rng.random() < 0.3:
        scenario["engine"] = {"data": "e.toml"}
    return {
        "e.toml": text.encode("utf-8", "surrogateescape"),
        "s.toml": to_toml(scenario).encode(),
    }, ["s.toml"]


def sweep_case(rng: random.Random, work: Path, outside: Path) -> tuple[dict, list[str]]:
    """A sweep file with hostile names, grids, distributions or draws."""
    head = {"scenario": "s.toml", "master": "monolithic"}
    body: dict = {}
    op = rng.choice(["name", "grid", "random", "draws", "scenario", "limit", "set"])
    if op == "name":
        head["name"] = rng.choice(_names(outside))
    elif op == "scenario":
        head["scenario"] = rng.choice(_names(outside) + ["/etc/passwd", "../../s.toml"])
    elif op == "grid":
        n = rng.choice([1, 2, 400, 100_001])
        body["grid"] = {"controller": {"mu": [rng.choice([0.5, -1.0, 3.0, 1e308])] * n}}
        if n == 400:
            body["grid"]["controller"]["iterations"] = [1] * 400
    elif op == "random":
        lo, hi = rng.choice([(0.0, 0.1), (-1.7e308, 1.7e308), (0.1, 0.0), (0, 10**20)])
        dist = rng.choice(["uniform", "normal", "integers", "bogus"])
        head.update(draws=rng.choice([1, 2, 10**6]), seed=rng.choice([0, -1, 2**70]))
        params = {"low": lo, "high": hi} if dist != "normal" else {"mean": lo, "std": hi}
        key = rng.choice(["injectors.spread", "sensors.seed", "controller.mu"])
        section, leaf = key.split(".")
        body["random"] = {section: {leaf: {"distribution": dist, **params}}}
    elif op == "draws":
        head.update(draws=rng.choice([0, -1, 10**9, 1.5]), seed=1)
    elif op == "limit":
        head["run_time_limit_s"] = rng.choice([0, -1, 1e9, "x", 0.001])
        body["grid"] = {"controller": {"mu": [0.5]}}
    else:
        body["set"] = {"engine": {"data": rng.choice(_names(outside) + ["w6l32"])}}
    scenario = {"controller": SHORT}
    text = to_toml({"sweep": head, **body})
    return {"w.toml": text.encode(), "s.toml": to_toml(scenario).encode()}, ["w.toml"]


def fmu_case(rng: random.Random, work: Path, outside: Path, good_fmu: Path):
    """A vendor plant archive: the test FMU with a hostile entry, binary or damage."""
    with zipfile.ZipFile(good_fmu) as zf:
        entries = {i.filename: zf.read(i) for i in zf.infolist()}
    so = next(n for n in entries if n.endswith(".so"))
    op = rng.choice(
        ["absolute", "dotdot", "backslash", "so32", "notelf", "truncate", "nomd", "control", "ok"]
    )
    if op == "absolute":
        entries[f"{outside}/victim"] = b"x"
    elif op == "dotdot":
        entries[f"resources/../../{OUTSIDE}/victim"] = b"x"
    elif op == "backslash":
        entries["resources\\..\\victim"] = b"x"
    elif op == "so32":
        entries[so] = b"\x7fELF\x01\x01" + bytes(58)
    elif op == "notelf":
        entries[so] = b"MZ" + bytes(62)
    elif op == "nomd":
        del entries["modelDescription.xml"]
    elif op == "control":
        entries["resources/a\x01b"] = b"x"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries.items():
            zf.writestr(zipfile.ZipInfo(name), data)
    data = buf.getvalue()
    if op == "truncate":
        data = data[: len(data) // 2]
    if rng.random() < 0.5:
        return {"v.fmu": data}, ["validate", "v.fmu"]
    scenario = to_toml({"controller": SHORT, "plant_fmu": {"path": "v.fmu"}})
    return {"v.fmu": data, "s.toml": scenario.encode()}, ["s.toml"]


def make_case(kind: str, seed: int, work: Path, outside: Path, good_fmu: Path | None = None):
    """(files name -> bytes, the argument the command is about) of one generated input."""
    rng = random.Random(f"{kind}-{seed}")
    if kind == "fmu":
        return fmu_case(rng, work, outside, good_fmu)
    return {"scenario": scenario_case, "engine": engine_case, "sweep": sweep_case}[kind](
        rng, work, outside
    )


class Hang(Exception):
    """The command did not answer within its time."""


@contextlib.contextmanager
def guard(seconds: float):
    """Raise Hang after `seconds` (SIGALRM, main thread)."""

    def alarm(signum, frame):
        raise Hang(f"no answer within {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def tree(folder: Path) -> dict:
    """Every path under `folder` with its size and modification time."""
    return (
        {
            str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*")
        }
        if folder.exists()
        else {}
    )


def command(kind: str, args: list[str], run: bool, out: str = "out") -> list[str]:
    """The command line of a case: validation only (`scenarios --show`, `validate`, `sweep`
    of a refused file), or a monolithic run."""
    if args[0] == "validate":
        return args
    if kind == "sweep":
        return ["sweep", args[0], "--workers", "0", "--out", out]
    if run:
        return ["run", args[0], "--master", "monolithic", "--quiet", "--no-figures", "--out", out]
    return ["scenarios", "--show", args[0]]


NAMES_A_KEY_OR_FILE = re.compile(r"(\w+\.\w+|\.toml|\.fmu|\.json|--out|--workers|master)")


def check_answer(status: int, err: str, out: str = "", kind: str = "") -> str:
    """'ran' / 'refused' / 'failed' for a clean answer; raises AssertionError otherwise.

    A sweep whose runs fail validation one by one (a value of [set] or [grid] out of range:
    the sweep checks values per run, orchestrator.sweep_schema) exits 1 and names each
    failed run and its key in its report: 'failed'."""
    assert "Traceback" not in err + out, err
    if kind == "sweep" and status == 1:
        assert "failed run" in out and NAMES_A_KEY_OR_FILE.search(out), out
        return "failed"
    assert status in (0, 2), (status, err)
    if status == 2:
        assert NAMES_A_KEY_OR_FILE.search(err + out), err + out
        return "refused"
    return "ran"


def sandbox(root: Path) -> dict:
    """The folders of one case: work (cwd, the files), outside (must stay untouched), cache
    and tmp (XDG_CACHE_HOME, TMPDIR)."""
    folders = {k: root / k for k in ("work", OUTSIDE, "cache", "tmp")}
    for f in folders.values():
        f.mkdir(parents=True, exist_ok=True)
    (folders[OUTSIDE] / "keep.txt").write_text("keep")
    return folders


@contextlib.contextmanager
def inside(folders: dict):
    """cwd in the work folder, TMPDIR and XDG_CACHE_HOME in the sandbox."""
    import tempfile

    saved = os.getcwd(), dict(os.environ), tempfile.tempdir
    os.chdir(folders["work"])
    os.environ["TMPDIR"] = str(folders["tmp"])
    os.environ["XDG_CACHE_HOME"] = str(folders["cache"])
    tempfile.tempdir = None
    try:
        yield
    finally:
        os.chdir(saved[0])
        os.environ.clear()
        os.environ.update(saved[1])
        tempfile.tempdir = saved[2]
