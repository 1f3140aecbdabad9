"""``bagnold check --engine NAME [--input FILE [--var NAME VALUE]] [--suite fast|full]
[--junit FILE] [--json FILE] [--executable PATH]``: physics invariants of an engine as
installed, at bagnold's Table I constants or at those of the user's input script."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def _cmd_check(args: argparse.Namespace) -> int:
    from bagnold.adapters import EngineUnavailableError, UnknownEngineError
    from bagnold.check.engines import engine_under_test
    from bagnold.check.report import table, write_json, write_junit
    from bagnold.check.suite import run_suite
    from bagnold.check.user_input import CheckInputError, read_check_input

    if (args.var or args.no_paper_conformance) and not args.input:
        given = "--var" if args.var else "--no-paper-conformance"
        print(f"bagnold check: error: {given} applies to --input's script; no --input given",
              file=sys.stderr)
        return 2
    try:
        engine = engine_under_test(args.engine, args.executable)
    except (UnknownEngineError, EngineUnavailableError, ValueError) as exc:
        print(f"bagnold check: error: {exc}", file=sys.stderr)
        return 2
    setup = None
    if args.input:
        try:
            setup = read_check_input(args.input, engine.name, dict(args.var or []))
            setup.paper_conformance = not args.no_paper_conformance
        except CheckInputError as exc:
            print(f"bagnold check: error: --input {args.input}: cannot check it: {exc}",
                  file=sys.stderr)
            return 2
    if args.timeout is not None:
        if not args.timeout > 0:
            print(f"bagnold check: error: --timeout {args.timeout}: must be > 0 seconds",
                  file=sys.stderr)
            return 2
        engine.invocation_timeout = args.timeout

    def progress(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    result = run_suite(engine, args.suite, workdir=args.keep, progress=progress, setup=setup)
    print(table(result))
    if args.junit:
        write_junit(result, args.junit)
        print(f"JUnit XML: {args.junit}")
    if args.json:
        write_json(result, args.json)
        print(f"JSON: {args.json}")
    return 0 if result.passed else 1


def register(subparsers: Any) -> None:
    """Add ``check`` to bagnold's command line (called from :func:`bagnold.cli.build_parser`)."""
    check = subparsers.add_parser(
        "check", help="physics invariants of an engine as installed (exit 0: all pass)",
        description="Runs impacts, conservation laws, brute-force contact detection, "
                    "determinism and (full) dense-pile cases on ENGINE; each case against "
                    "the engine's own documented law (a failure above a tolerance derived "
                    "from dt and the integrator's order), with its distance from the paper's "
                    "law shown.")
    check.add_argument("--engine", required=True,
                       help="reference, lammps, liggghts or yade")
    check.add_argument("--input", metavar="IN_FILE", default=None,
                       help="your LAMMPS / LIGGGHTS input script: run the suite at its "
                            "contact law, constants and dt (read as data, never executed), "
                            "and compare them with the paper's Table I (group 'paper "
                            "conformance'); what bagnold cannot map is refused, naming the "
                            "line")
    check.add_argument("--var", nargs=2, action="append", metavar=("NAME", "VALUE"),
                       help="a variable lmp runs the --input script with (-var NAME VALUE)")
    check.add_argument("--no-paper-conformance", action="store_true",
                       help="with --input: leave out the 'paper conformance' group (for a "
                            "script that departs from Table I on purpose); the engine is "
                            "still checked at the script's constants")
    check.add_argument("--suite", default="fast", choices=["fast", "full"],
                       help="fast: < 2 min per engine; full adds the dense-pile cases")
    check.add_argument("--junit", metavar="FILE", help="write JUnit XML (one testcase per case)")
    check.add_argument("--json", metavar="FILE", help="write the results as JSON")
    check.add_argument("--executable", metavar="PATH",
                       help="the engine's executable to check (a user's own build or a "
                            "wrapper), instead of the one found on PATH")
    check.add_argument("--keep", metavar="DIR", default=None,
                       help="keep the cases' run directories in DIR (default: a temporary "
                            "directory, removed)")
    check.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                       help="seconds each engine invocation may take (default: derived from "
                            "its particles and steps, bagnold.adapters.base.default_timeout); "
                            "on expiry the engine's whole process group is stopped")
    check.add_argument("--quiet", action="store_true", help="no progress lines")
    check.set_defaults(func=_cmd_check)
