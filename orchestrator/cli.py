"""powerbalance: cylinder power balancing of a medium-speed diesel as an FMI 2.0 co-simulation.

Exit status: 0 success, 2 usage or input error, 1 simulation failure,
130 / 143 interrupted by SIGINT / SIGTERM (FMUs terminated, results so far kept).
"""

from __future__ import annotations

from orchestrator.startup_signals import NOTED, ignore_from_now_on, note_from_now_on

note_from_now_on()  # a signal while the CLI imports: noted, not a KeyboardInterrupt traceback

import argparse  # noqa: E402  (after the signal handlers)
import faulthandler  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from orchestrator import MASTERS  # noqa: E402
from orchestrator.cosim.signals import (  # noqa: E402
    PENDING,
    Terminated,
    exit_status,
    interrupted_by,
    raise_pending,
    signals_as_exceptions,
)
from orchestrator.errors import CosimError, InputError  # noqa: E402
from orchestrator.run_signals import signals_noted  # noqa: E402
from orchestrator.sweep_cli import add_sweep_subcommand, sweep_main  # noqa: E402

EPILOG = (
    "Exit status: 0 success, 2 usage or input error, 1 simulation failure,\n"
    "130 / 143 interrupted by SIGINT / SIGTERM.\n"
    "`powerbalance COMMAND --help` describes each command."
)


VERBOSE = dict(
    action="store_true",
    default=False,
    help="show every log message of the FMUs on stderr (warnings and errors show anyway)",
)


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors raise instead of exiting, so main() returns 2."""

    def error(self, message):
        raise _UsageError(self, message)


class _UsageError(Exception):
    def __init__(self, parser, message):
        super().__init__(message)
        self.parser = parser


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="powerbalance",
        description=__doc__.splitlines()[0],
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", **VERBOSE)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    run = sub.add_parser(
        "run",
        help="simulate a scenario and write its results",
        description="Simulate a scenario: build the FMUs if needed, run the "
        "balancing loop in the chosen master, write summary.json, "
        "timeseries.csv, system.ssp and the figures.",
    )
    run.add_argument(
        "scenario",
        nargs="?",
        default="paper",
        help="shipped scenario name or path to a .toml file (default: paper)",
    )
    run.add_argument(
        "--out", type=Path, metavar="DIR", help="results folder (default: results/SCENARIO/)"
    )
    run.add_argument(
        "--master",
        choices=MASTERS,
        default="fmpy",
        help="fmpy: the project's FMI master (default); libcosim: DNV's "
        "libcosim on the same SSP; monolithic: the models without FMI",
    )
    run.add_argument(
        "--fmu-cache",
        type=Path,
        metavar="DIR",
        help="cache folder of the built FMUs (default: ~/.cache/powerbalance/fmus)",
    )
    run.add_argument(
        "--sensitivity",
        type=Path,
        metavar="FILE",
        help="a vendor plant's sensitivity.json from an earlier run, reused instead of "
        "measuring dE/du on the plant (as plant_fmu.sensitivity)",
    )
    run.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    run.add_argument("-v", "--verbose", **{**VERBOSE, "default": argparse.SUPPRESS})

    scen = sub.add_parser(
        "scenarios",
        help="list the shipped scenarios",
        description="List the shipped scenarios, one line each.",
    )
    scen.add_argument(
        "--show", metavar="SCENARIO", help="print every key of a scenario (name or path) as TOML"
    )

    build = sub.add_parser(
        "build",
        help="build the FMUs",
        description="Build the plant, encoder and balancer FMUs "
        "(cached: unchanged sources are not rebuilt).",
    )
    build.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="folder to copy the .fmu files into (default: only the cache)",
    )
    build.add_argument(
        "--engine", default="w7l32", help="engine name or engine TOML path the FMUs are built for"
    )

    val = sub.add_parser(
        "validate",
        help="validate FMUs",
        description="Check FMUs with fmpy's validation; for a plant FMU also "
        "the project's port contract (u[1..N] inputs; flywheel_angle, "
        "flywheel_speed, generator_angle, generator_speed outputs). With --scenario, "
        "each FMU as that scenario's plant: every contract port through its port map "
        "and a short trial run whose outputs must be plausible.",
    )
    val.add_argument("fmus", nargs="+", type=Path, metavar="FMU")
    val.add_argument(
        "--scenario",
        metavar="FILE",
        help="check each FMU as this scenario's plant (its [plant_fmu] port map and command)",
    )

    cmp = sub.add_parser(
        "compare",
        help="compare results folders",
        description="Side-by-side table of several results folders and a "
        "figure of their normalised unbalance per iteration.",
    )
    cmp.add_argument("dirs", nargs="+", type=Path, metavar="DIR")
    cmp.add_argument(
        "--out",
        type=Path,
        metavar="PNG",
        default=Path("compare.png"),
        help="figure file (default: compare.png)",
    )
    add_sweep_subcommand(sub)
    return parser


def main(argv=None) -> int:
    try:
        return _main(argv)
    finally:
        ignore_from_now_on()  # the command is over: a signal now would only cut the teardown


def _main(argv=None) -> int:
    # a crash in native code (an FMU's binary, a library) prints the Python stack of
    # every thread instead of a bare "Aborted" or "Segmentation fault"
    if not faulthandler.is_enabled():
        faulthandler.enable()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as exc:
        exc.parser.print_usage(sys.stderr)
        print(f"{exc.parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    if args.verbose:
        from orchestrator.cosim.slave import show_fmu_log

        show_fmu_log()
    early = (NOTED or PENDING)[:1]  # noted while the CLI started (note_from_now_on)
    try:
        with signals_as_exceptions():
            PENDING[:] = early
            if args.command != "run":  # a run raises it where it can write failure.json
                raise_pending()
            return COMMANDS[args.command](args)
    except InputError as exc:
        signum = interrupted_by()  # a signal during start-up, then a refused input
        if signum is not None:
            print(f"interrupted ({Terminated(signum)}): {exc}", file=sys.stderr)
            return exit_status(Terminated(signum))
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except CosimError as exc:
        signum = interrupted_by()  # a second signal stopped a hanging FMU
        if signum is not None:
            print(f"interrupted ({Terminated(signum)}): {exc}", file=sys.stderr)
            return exit_status(Terminated(signum))
        print(f"simulation failed: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # an unwritable --out, a folder given as a file, ...
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"interrupted ({exc or 'SIGINT'})", file=sys.stderr)
        return exit_status(exc)


def cmd_scenarios(args) -> int:
    from orchestrator.scenario import describe, list_scenarios, load_scenario, scenario_to_toml

    if args.show:
        print(scenario_to_toml(load_scenario(args.show)), end="")
        return 0
    for scenario in list_scenarios():
        print(describe(scenario))
    return 0


def cmd_run(args) -> int:
    with signals_noted():  # start-up: a signal is raised once the run can write failure.json
        from orchestrator.results_folder import ResultsFolder
        from orchestrator.run import print_table, run_scenario
        from orchestrator.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        out = args.out if args.out is not None else Path("results") / scenario.name
        folder = ResultsFolder(out)  # --out checked before anything runs
    result = run_scenario(
        scenario,
        folder,
        master=args.master,
        fmu_cache=args.fmu_cache,
        figures=not args.no_figures,
        progress=not args.quiet,
        sensitivity=args.sensitivity,
    )
    if not args.quiet:
        print_table(result)
        if scenario.plant_fmu.path is not None:
            from orchestrator.plant_sensitivity import describe_file

            print(describe_file(out, reused=args.sensitivity or scenario.plant_fmu.sensitivity))
        print(
            f"results in {out}/: "
            + ", ".join(sorted(p.name for p in out.iterdir() if not p.name.startswith(".")))
        )
        print(result.true_spread_verdict())  # the last line: what the cylinders did
    elif result.true_spread_worse:
        print(result.true_spread_verdict(), file=sys.stderr)
    return 0


def cmd_build(args) -> int:
    from orchestrator.run import build_fmus

    for path in build_fmus(args.out, args.engine):
        print(path)
    return 0


def cmd_validate(args) -> int:
    import orchestrator.pythonfmu_host  # noqa: F401  (a trial run calls a pythonfmu plant)
    from orchestrator.validate import validate_report

    failed = 0
    for path in args.fmus:
        problems, notes = validate_report(path, args.scenario)
        print(f"{path}: " + ("ok" if not problems else f"{len(problems)} problem(s)"))
        for p in problems:
            print(f"  {p}")
        for note in notes:
            print(f"  note: {note}")
        failed += bool(problems)
    return 2 if failed else 0


def cmd_compare(args) -> int:
    from orchestrator.compare import compare

    print(compare(args.dirs, args.out))
    print(f"figure: {args.out}")
    return 0


COMMANDS = {
    "run": cmd_run,
    "scenarios": cmd_scenarios,
    "build": cmd_build,
    "validate": cmd_validate,
    "compare": cmd_compare,
    "sweep": sweep_main,
}


if __name__ == "__main__":
    sys.exit(main())
