"""The scenario schema engine: checks one TOML table against the field metadata of its
section dataclass (kind, range, choices) and collects every problem with its key path,
``controller.mu: must be in (0, 2), got 2.5``, with a "did you mean" for a misspelt name."""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import field
from pathlib import Path

from models.file_names import is_file


def scenario_key(
    default, kind: str, doc: str, *, lo=None, hi=None, lo_open=False, hi_open=False, choices=None
):
    """A scenario key: default (the paper case), kind, allowed range or choices, docs."""
    meta = dict(kind=kind, doc=doc, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices)
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def build_section(sec_name: str, cls: type, table: dict, base_dir: Path, problems: list[str]):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in table.items():
        path = f"{sec_name}.{key}"
        if key not in fields:
            problems.append(f"{path}: unknown key{did_you_mean(key, list(fields))}")
            continue
        converted = _convert(path, value, fields[key].metadata, base_dir, problems)
        if converted is not _BAD:
            values[key] = converted
    if sec_name == "injectors" and "spread" in values:
        values["gain"] = None
    return cls(**values)


_BAD = object()


def _convert(path: str, value, meta, base_dir: Path, problems: list[str]):
    """Check one value against its metadata; append problems; return it converted."""
    kind = meta["kind"]
    bad = len(problems)

    def fail(message: str):
        problems.append(f"{path}: {message}")
        return _BAD

    if kind == "bool":
        return (
            value
            if isinstance(value, bool)
            else fail(f"must be true or false, got {show_value(value)}")
        )
    if kind in ("float", "int"):
        if kind == "int" and not (isinstance(value, int) and not isinstance(value, bool)):
            return fail(f"must be an integer, got {show_value(value)}")
        if not _is_number(value):
            return fail(f"must be a number, got {show_value(value)}")
        _check_range(path, value, meta, problems)
        return _BAD if len(problems) > bad else (float(value) if kind == "float" else value)
    if kind == "floats":
        if not isinstance(value, list) or not value:
            return fail(f"must be a non-empty list of numbers, got {show_value(value)}")
        for i, v in enumerate(value):
            if not _is_number(v):
                problems.append(f"{path}[{i}]: must be a number, got {show_value(v)}")
            else:
                _check_range(f"{path}[{i}]", v, meta, problems)
        return _BAD if len(problems) > bad else tuple(float(v) for v in value)
    if kind == "choice":
        if not isinstance(value, str):
            return fail(f"must be a string, got {show_value(value)}")
        if value not in meta["choices"]:
            return fail(
                f"must be one of {', '.join(map(repr, meta['choices']))}, got "
                f"{value!r}{did_you_mean(value, meta['choices'])}"
            )
        return value
    if kind == "engine":
        if not isinstance(value, str) or not value or "\x00" in value:
            return fail(f"must be an engine name or a file path, got {show_value(value)}")
        return _resolve_engine(path, value, base_dir, problems)
    if kind == "file":
        if not isinstance(value, str) or not value or "\x00" in value:
            return fail(f"must be a file path, got {show_value(value)}")
        file = (base_dir / value).resolve()
        return str(file) if is_file(file) else fail(f"file not found: {file}")
    if kind == "ports":
        from orchestrator.port_map import check_entry

        if not isinstance(value, dict):
            return fail(
                f'must be a table [{path}] of port = "vendor name" or '
                f'{{ name = "...", unit = "..." }}, got {show_value(value)}'
            )
        for port, entry in value.items():
            check_entry(f"{path}.{port}", entry, problems)
        return _BAD if len(problems) > bad else dict(value)
    raise AssertionError(kind)


def _resolve_engine(path: str, value: str, base_dir: Path, problems: list[str]):
    from models.engine_data import list_engines  # lazy: the CLI imports this at start-up

    if value in list_engines():
        return value
    file = (base_dir / value).resolve()
    if value.endswith(".toml") or "/" in value or is_file(file):
        if is_file(file):
            return str(file)
        problems.append(f"{path}: file not found: {file}")
        return _BAD
    problems.append(
        f"{path}: unknown engine {value!r}{did_you_mean(value, list_engines())} "
        f"(shipped: {', '.join(list_engines())}; or a path to a .toml file)"
    )
    return _BAD


def _check_range(path: str, value, meta, problems: list[str]) -> None:
    lo, hi = meta["lo"], meta["hi"]
    if isinstance(value, float) and not math.isfinite(value):
        problems.append(f"{path}: must be finite, got {value}")
        return
    below = lo is not None and (value <= lo if meta["lo_open"] else value < lo)
    above = hi is not None and (value >= hi if meta["hi_open"] else value > hi)
    if below or above:
        if hi is None:
            allowed = f"{'>' if meta['lo_open'] else '>='} {lo:g}"
        else:
            allowed = (
                f"in {'(' if meta['lo_open'] else '['}{lo:g}, {hi:.10g}"
                f"{')' if meta['hi_open'] else ']'}"
            )
        shown = f"{value:g}" if isinstance(value, float) else str(value)[:40]
        problems.append(f"{path}: must be {allowed}, got {shown}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def show_value(value) -> str:
    return f"{value!r} ({type(value).__name__})"


def did_you_mean(word: str, candidates) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""
