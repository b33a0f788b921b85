"""The resumable store of a sweep: DIR/runs/<key>/ with summary.json and row.json (written
last: its presence marks a complete run)."""

from __future__ import annotations

import json
from pathlib import Path

from orchestrator.cosim.atomic import atomic_write
from orchestrator.sweep_schema import Run


def run_dir(out: Path, key: str) -> Path:
    """Folder of one run's files: DIR/runs/<key>/."""
    return Path(out) / "runs" / key


def is_complete(out: Path, key: str) -> bool:
    """A run is complete when its row says ok and its summary.json is there."""
    folder = run_dir(out, key)
    row = _read_row(folder)
    return (
        row is not None
        and row.get("status") == "ok"
        and row.get("run_key") == key
        and all(k in row for k in OK_KEYS)
        and (folder / "summary.json").is_file()
    )


#: Keys every ok row holds (orchestrator.sweep_results.ok_row); a row without them is redone.
OK_KEYS = ("std_reduction", "initial_std_unbalance_J", "final_std_unbalance_J", "iterations")


def _read_row(folder: Path) -> dict | None:
    """A run's row.json, or None if it is absent, unreadable or not a JSON table."""
    try:
        row = json.loads((folder / "row.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    return row if isinstance(row, dict) else None


def store_result(out: Path, result: dict) -> dict:
    """Write a run's summary.json, then its row.json (last: its presence marks the end)."""
    row = result["row"]
    folder = run_dir(out, row["run_key"])
    folder.mkdir(parents=True, exist_ok=True)
    if result["summary"] is not None:
        _write_json(folder / "summary.json", result["summary"])
    else:
        (folder / "summary.json").unlink(missing_ok=True)
    _write_json(folder / "row.json", row)
    return row


def stored_row(out: Path, run: Run) -> dict:
    """The stored row of a run, with this run's own index and parameters (runs with
    identical parameters share one result folder)."""
    row = _read_row(run_dir(out, run.key))
    if row is None:  # removed or damaged since it was written
        row = {"run_key": run.key, "status": "failed", "error": "row.json unreadable"}
    row = {k: v for k, v in row.items() if "." not in k and k != "draw"}
    return {**row, "index": run.index, **run.params}


def _write_json(path: Path, obj) -> None:
    """Write `obj` as indented JSON to `path` atomically (orchestrator.cosim.atomic)."""
    text = json.dumps(obj, indent=2, default=str) + "\n"
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))
