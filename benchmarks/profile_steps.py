"""A fixed small case to profile the reference engine's step by instruction counts.

Runs ``--steps`` steps of a cached benchmark case (``bench_throughput.build_case``; a
settled dense pile, tilted) after ``--warmup`` steps, one thread. Under callgrind only
the stepping is counted::

    valgrind --tool=callgrind --collect-atstart=no --toggle-collect='*Simulation*::run*' \\
        python benchmarks/profile_steps.py --case 3d-hertz-2000 --steps 200
    callgrind_annotate --auto=yes callgrind.out.<pid>

Instruction counts are repeatable whatever the load of the (shared) host, unlike wall time.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bagnold.reference_engine import ReferenceEngine  # noqa: E402
from benchmarks.bench_throughput import CASES, build_case  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="3d-hertz-2000", choices=list(CASES))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--precision", default="double", choices=["double", "mixed"],
                        help="the pair loop's [run] precision")
    args = parser.parse_args()
    case = build_case(args.case)
    case["scene"] = case["scene"].with_run(precision=args.precision)
    engine = ReferenceEngine(case["scene"], state=case["state"], threads=args.threads)
    engine.step(args.warmup)
    engine.step(args.steps)
    print(f"{args.case}: {engine.count} particles, {engine.contact_count} contacts, "
          f"{engine.description}, {args.precision}")


if __name__ == "__main__":
    main()
