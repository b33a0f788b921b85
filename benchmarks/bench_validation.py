"""Scenario validation: the home-made schema engine (orchestrator.scenario_schema) against
jsonschema, on today's messages and on time.

jsonschema gets a JSON Schema generated from the same field metadata of the section
dataclasses (kind, range, choices), so both check the same rules. For each bad scenario the
script prints the home-made message and jsonschema's (its error path and message), then:

- whether each jsonschema message names the key path, the value, what is allowed and a
  "did you mean" (the four things a scenario message gives today);
- start-up: importing jsonschema and building its validator (fresh processes), against
  importing orchestrator.scenario_schema;
- validation: the table checks of the paper scenario and of a bad one, both engines
  interleaved in one process (median of rounds).

    python benchmarks/bench_validation.py [--rounds 200]

jsonschema is not a dependency of the package (the `bench` extra of pyproject.toml).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import subprocess
import sys
import time
from pathlib import Path

from jsonschema import Draft202012Validator

from orchestrator.scenario import SECTIONS, TOP_KEYS
from orchestrator.scenario_schema import build_section, did_you_mean

BAD = {
    "out of range": {"controller": {"mu": 2.5}},
    "misspelt key": {"controller": {"methd": "diagonal"}},
    "misspelt choice": {"controller": {"method": "ful-A"}},
    "wrong type": {"sensors": {"holes": "many"}},
    "bad list item": {"injectors": {"gain": [1.0, "x", 1.0, 1.0, 1.0, 1.0, 1.0]}},
    "not finite": {"sensors": {"timer_hz": float("inf")}},
    "misspelt section": {"controler": {"mu": 0.5}},
}


def _number(meta) -> dict:
    s: dict = {}
    if meta["lo"] is not None:
        s["exclusiveMinimum" if meta["lo_open"] else "minimum"] = meta["lo"]
    if meta["hi"] is not None:
        s["exclusiveMaximum" if meta["hi_open"] else "maximum"] = meta["hi"]
    return s


def _field_schema(meta) -> dict:
    kind = meta["kind"]
    if kind == "bool":
        return {"type": "boolean"}
    if kind == "int":
        return {"type": "integer", **_number(meta)}
    if kind == "float":
        return {"type": "number", **_number(meta)}
    if kind == "floats":
        return {"type": "array", "minItems": 1, "items": {"type": "number", **_number(meta)}}
    if kind == "choice":
        return {"enum": list(meta["choices"])}
    if kind in ("engine", "file"):
        return {"type": "string", "minLength": 1}
    if kind == "ports":
        return {"type": "object", "additionalProperties": {"type": "string", "minLength": 1}}
    raise AssertionError(kind)


def scenario_json_schema() -> dict:
    """The JSON Schema of a scenario file, from the sections' field metadata."""
    props = {k: {"type": "string", "minLength": 1} for k in TOP_KEYS}
    for name, cls in SECTIONS.items():
        props[name] = {
            "type": "object",
            "additionalProperties": False,
            "properties": {f.name: _field_schema(f.metadata) for f in dataclasses.fields(cls)},
        }
    return {"type": "object", "additionalProperties": False, "properties": props}


def home_made(data: dict) -> list[str]:
    """The table checks of orchestrator.scenario.scenario_from_dict (no cross checks)."""
    problems: list[str] = []
    allowed = list(TOP_KEYS) + list(SECTIONS)
    for key in data:
        if key not in allowed:
            problems.append(f"{key}: unknown key{did_you_mean(key, allowed)}")
    for name, cls in SECTIONS.items():
        table = data.get(name, {})
        build_section(name, cls, table if isinstance(table, dict) else {}, Path.cwd(), problems)
    return problems


def with_jsonschema(validator, data: dict) -> list[str]:
    return [
        f"{e.json_path}: {e.message}"
        for e in sorted(validator.iter_errors(data), key=lambda e: list(e.path))
    ]


def judge(message: str, case: dict) -> str:
    """Which of path / value / allowed / did-you-mean a message gives (crude, printed)."""
    ((section, table),) = case.items()
    ((key, value),) = table.items()
    has_path = f"{section}.{key}" in message or f"$.{section}.{key}" in message
    values = value if isinstance(value, list) else [value]
    has_value = any(repr(v) in message or str(v) in message for v in values if v != 1.0)
    has_allowed = any(w in message for w in ("must be", "maximum", "minimum", "one of", "type"))
    has_mean = "did you mean" in message
    return " ".join(
        f"{n}={'yes' if v else 'no'}"
        for n, v in (
            ("path", has_path),
            ("value", has_value),
            ("allowed", has_allowed),
            ("did-you-mean", has_mean),
        )
    )


def startup(code: str, repeat: int = 5) -> float:
    """Median wall time [s] of `code` in a fresh interpreter (what it adds to start-up)."""
    times = []
    for _ in range(repeat):
        out = subprocess.run(
            [
                sys.executable,
                "-c",
                "import time; t = time.perf_counter(); " + code + "; "
                "print(time.perf_counter() - t)",
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        times.append(float(out.stdout.strip().splitlines()[-1]))
    return statistics.median(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=200)
    a = ap.parse_args(argv)
    schema = scenario_json_schema()
    Draft202012Validator.check_schema(schema)
    validator = Draft202012Validator(schema)

    print("messages, home-made | jsonschema")
    for title, case in BAD.items():
        print(f"- {title}: {case}")
        for m in home_made(case):
            print(f"    home-made : {m}")
        for m in with_jsonschema(validator, case):
            print(f"    jsonschema: {m}")
            if title != "misspelt section":
                print(f"                {judge(m, case)}")

    print("\nstart-up in a fresh process (median of 5)")
    t_home = startup("import orchestrator.scenario")
    t_js = startup(
        "import orchestrator.scenario, jsonschema; "
        "from benchmarks.bench_validation import scenario_json_schema; "
        "jsonschema.Draft202012Validator(scenario_json_schema())"
    )
    print(f"  import orchestrator.scenario (home-made engine)     {t_home * 1e3:7.1f} ms")
    print(f"  the same + import jsonschema + build its validator  {t_js * 1e3:7.1f} ms")
    print(f"  jsonschema adds                                     {(t_js - t_home) * 1e3:7.1f} ms")

    paper, bad = {}, BAD["out of range"] | BAD["misspelt choice"]
    rows = {k: [] for k in ("home paper", "js paper", "home bad", "js bad")}
    for _ in range(a.rounds):  # interleaved, so that load on the machine hits both alike
        for key, fn, data in (
            ("home paper", home_made, paper),
            ("js paper", lambda d: with_jsonschema(validator, d), paper),
            ("home bad", home_made, bad),
            ("js bad", lambda d: with_jsonschema(validator, d), bad),
        ):
            t = time.perf_counter()
            fn(data)
            rows[key].append(time.perf_counter() - t)
    print(f"\nvalidation of one scenario's tables (median of {a.rounds} interleaved rounds)")
    for key, ts in rows.items():
        print(f"  {key:<11} {statistics.median(ts) * 1e6:8.1f} us")
    print(
        f"  jsonschema / home-made: paper {statistics.median(rows['js paper']) / statistics.median(rows['home paper']):.2f}x, "
        f"bad {statistics.median(rows['js bad']) / statistics.median(rows['home bad']):.2f}x"
    )


if __name__ == "__main__":
    main()
