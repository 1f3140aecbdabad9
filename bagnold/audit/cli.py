"""``bagnold audit RUN_DIR [--rerun | --verify-only]``: is a recorded run intact, and does
it reproduce?"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def _cmd_audit(args: argparse.Namespace) -> int:
    from bagnold.audit.rerun import audit_run

    report = audit_run(Path(args.run_dir), verify_only=args.verify_only,
                       timeout=args.timeout, max_steps=args.max_steps)
    print("\n".join(report.lines()))
    if args.json:
        Path(args.json).write_text(json.dumps(report.to_dict(), indent=2, default=str) + "\n")
    return report.exit_code


def register(subparsers: Any) -> None:
    """Add ``audit`` to bagnold's command line (called from :func:`bagnold.cli.build_parser`)."""
    audit = subparsers.add_parser(
        "audit", help="verify a run directory's manifest and rerun it",
        description="Verifies RUN_DIR/manifest.json (edited, truncated, missing files named), "
                    "then reruns the recorded scene in a temporary directory and compares: "
                    "bitwise for the reference engine, statistically for other engines. "
                    "Exit 0 reproduced, 1 not reproduced, 2 the record does not verify "
                    "(manifest, or a recorded setting that cannot be valid), 3 could not "
                    "rerun, or the rerun is inconclusive. An imported run is rerun when its "
                    "source model is fully known. The run directory is untrusted input: see "
                    "docs/security.md.")
    audit.add_argument("run_dir")
    mode = audit.add_mutually_exclusive_group()
    mode.add_argument("--rerun", action="store_true", default=True,
                      help="verify and rerun (the default)")
    mode.add_argument("--verify-only", action="store_true",
                      help="verify the manifest only, do not rerun")
    audit.add_argument("--timeout", type=float, default=None,
                       help="seconds each rerun invocation may take, on every engine (default: "
                            "derived from its particles and steps); on expiry the engine's "
                            "whole process group is stopped")
    audit.add_argument("--max-steps", type=int, default=None,
                       help="the longest rerun allowed, in steps (default 10^7): a record "
                            "asking for more is not rerun without it")
    audit.add_argument("--json", metavar="FILE", help="write the audit report as JSON")
    audit.set_defaults(func=_cmd_audit)
