"""Hostile inputs and signals (issue 17): the figures of the README.

Part 1, inputs: `--inputs` generated scenario, engine and sweep files and FMU archives
(tests/hostile_inputs.py), each answered by the command line in this process in a sandbox
(cwd, TMPDIR and XDG_CACHE_HOME of its own, a folder beside it that hostile names aim at):
validation (`scenarios --show`, `validate`; sweeps: `load_sweep` and the expansion, which
validates every run), then `--runs` of the accepted scenario and engine files run in the
monolithic master. Printed: inputs tried, refused cleanly (exit 2 naming a key or file),
accepted, ran; tracebacks, hangs, writes outside the allowed folders, temporary folders
left (all must be 0).

Part 2, signals: for each master, a short run into a folder that holds a previous run's
results, SIGINT or SIGTERM (alternately) at `--moments` moments spread from 0.15 s after
the start to the moment a clean run wrote its last file. Each must end
with exit 130 / 143 and either failure.json beside the previous results, all intact, or
the complete new results (no failure.json), never a mix; no temporary folder left. A
signal in Python's own start-up (the first ~50 ms, before the program's first line) ends
the process as it would any program: the moments start after it.

    python studies/hostile_inputs.py [--inputs 1200] [--runs 20] [--moments 50]
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import faulthandler
import io
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the repository: tests.hostile_inputs

from orchestrator.results import FIGURES, SUMMARY, SYSTEM, TIMESERIES  # noqa: E402

#: The first moment [s]: after Python's own start-up (~0.1 s on a loaded machine), before
#: the program's first line, where a signal ends any program.
FIRST_S = 0.15
SHORT = "[controller]\niterations = 1\nsettle_cycles = 1\naverage_cycles = 2\n"
#: the complete results of a run of our plant with figures (orchestrator.results_folder)
FULL = {SUMMARY, TIMESERIES, SYSTEM, *FIGURES}


def answer_inputs(n_inputs: int, n_runs: int) -> None:
    from orchestrator.cli import main
    from orchestrator.errors import InputError
    from orchestrator.sweep_expand import expand
    from orchestrator.sweep_schema import load_sweep
    from tests import hostile_inputs as hi
    from tests.fmus_faulty import build_faulty_fmu

    base = Path(tempfile.mkdtemp(prefix="hostile-inputs-"))
    good = build_faulty_fmu(base / "fmu")
    counts = collections.Counter()
    bad: list[str] = []
    started = time.perf_counter()
    for i in range(n_inputs):
        kind = hi.KINDS[i % len(hi.KINDS)]
        folders = hi.sandbox(base / f"case{i}")
        files, args = hi.make_case(kind, i, folders["work"], folders[hi.OUTSIDE], good)
        for name, data in files.items():
            (folders["work"] / name).write_bytes(data)
        before = hi.tree(folders[hi.OUTSIDE])
        run = kind in ("scenario", "engine") and counts["ran"] < n_runs
        err, out = io.StringIO(), io.StringIO()
        ran = False
        try:
            with (
                hi.inside(folders),
                hi.guard(120),
                contextlib.redirect_stderr(err),
                contextlib.redirect_stdout(out),
            ):
                if kind == "sweep":
                    try:
                        expand(load_sweep(args[0]))
                        status = 0
                    except InputError as exc:
                        status = 2
                        print(f"error: {exc}", file=sys.stderr)
                else:
                    status = main(hi.command(kind, args, run=False))
                    if status == 0 and run:
                        status = main(hi.command(kind, args, run=True))
                        ran = status == 0
            outcome = hi.check_answer(status, err.getvalue(), out.getvalue(), kind)
            counts["ran" if ran else "accepted" if outcome == "ran" else outcome] += 1
            if hi.tree(folders[hi.OUTSIDE]) != before:
                counts["outside writes"] += 1
                bad.append(f"{kind} {i}: wrote outside")
            if list(folders["tmp"].iterdir()):
                counts["temp folders left"] += 1
                bad.append(f"{kind} {i}: left {list(folders['tmp'].iterdir())}")
        except hi.Hang:
            counts["hangs"] += 1
            bad.append(f"{kind} {i}: hang")
        except Exception as exc:  # noqa: BLE001 - a traceback is what we count
            counts["tracebacks"] += 1
            bad.append(f"{kind} {i}: {type(exc).__name__}: {str(exc)[:200]}")
        counts[f"tried {kind}"] += 1
        shutil.rmtree(base / f"case{i}", ignore_errors=True)
    shutil.rmtree(base, ignore_errors=True)
    per_kind = ", ".join(f"{k[6:]} {v}" for k, v in counts.items() if k.startswith("tried"))
    print(
        f"inputs: {n_inputs} tried ({per_kind}); {counts['refused']} refused cleanly (exit 2 "
        f"naming a key or file); {counts['accepted'] + counts['ran']} accepted, {counts['ran']} "
        f"of them run to complete results (the first {n_runs} scenario and engine files "
        f"accepted); {counts['failed']} sweeps whose runs fail one by one (exit 1, each run "
        f"and key named); tracebacks {counts['tracebacks']}, hangs {counts['hangs']}, outside "
        f"writes {counts['outside writes']}, temp folders left {counts['temp folders left']} "
        f"[{time.perf_counter() - started:.0f} s]"
    )
    for line in bad[:20]:
        print("  ", line)


def _state(out: Path) -> dict:
    return {p.name: p.read_bytes() for p in out.iterdir()} if out.is_dir() else {}


def signal_moments(master: str, n_moments: int, work: Path) -> None:
    scenario = work / "short.toml"
    scenario.write_text(SHORT)
    out = work / f"out-{master}"
    command = shutil.which("powerbalance", path=str(Path(sys.executable).parent))
    cmd = [command, "run", str(scenario), "--out", str(out), "--master", master, "--quiet"]
    t0 = time.time()
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    total = max(p.stat().st_mtime for p in out.iterdir()) - t0  # to the last file written
    full = set(_state(out))  # the files of a complete run of this master
    counts = collections.Counter()
    problems = []
    for i in range(n_moments):
        moment = FIRST_S + (total - FIRST_S) * i / max(n_moments - 1, 1)
        signum = (signal.SIGINT, signal.SIGTERM)[i % 2]
        before = _state(out)
        tmp = work / f"tmp{i}"
        tmp.mkdir()
        env = dict(os.environ, TMPDIR=str(tmp))
        proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True
        )
        time.sleep(moment)
        finished_first = proc.poll() is not None
        if not finished_first:
            proc.send_signal(signum)
        status = proc.wait(timeout=120)
        err = proc.stderr.read()
        after = _state(out)
        new_complete = set(after) == full and after["summary.json"] != before.get("summary.json")
        kept_with_failure = "failure.json" in after and all(
            after.get(k) == v
            for k, v in before.items()
            if k not in ("failure.json", "timeseries.partial.csv")
        )
        left = list(tmp.iterdir()) + [
            p for p in work.iterdir() if p.name.startswith(f".{out.name}.")
        ]
        if status == 0:  # the signal came after the last file: ignored in the teardown
            outcome, good = (
                "exit 0, complete new results (signal after the last file)",
                new_complete,
            )
        else:
            kind = "complete new results" if new_complete else "failure.json, previous intact"
            outcome = f"exit 130/143, {kind}"
            good = status == 128 + signum and (new_complete or kept_with_failure)
        if good and "Traceback" not in err and not left:
            counts[outcome] += 1
        else:
            counts["bad"] += 1
            problems.append(
                f"t = {moment:.2f} s {signum.name}: exit {status}, files "
                f"{sorted(after)}, left {left}, {err[-200:]!r}"
            )
        shutil.rmtree(tmp, ignore_errors=True)
    print(
        f"signals, {master}: {n_moments} moments from {FIRST_S} s to {total:.2f} s (the last "
        "file of a clean run): "
        + ", ".join(f"{k} {v}" for k, v in counts.items())
        + ("; no other outcome" if not counts["bad"] else "")
    )
    for line in problems[:10]:
        print("  ", line)


def main() -> None:
    faulthandler.enable()  # before stderr is redirected (the CLI enables it otherwise)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=1200)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--moments", type=int, default=50)
    parser.add_argument("--masters", nargs="+", default=["monolithic", "fmpy", "libcosim"])
    args = parser.parse_args()
    if args.inputs:
        answer_inputs(args.inputs, args.runs)
    work = Path(tempfile.mkdtemp(prefix="hostile-signals-"))
    try:
        for master in args.masters:
            signal_moments(master, args.moments, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
