"""Memory of the reference engine: bytes per particle, and no growth over a long run.

Creates the engine on a cached benchmark pile (``bench_throughput.build_case``), flowing at
its tilt, and samples the process's resident set (VmRSS) every ``--every`` steps for
``--steps`` steps. Prints the growth from creating the engine (its arrays, list and
history), per particle, and the RSS samples: a leak shows as a trend in them.

    python benchmarks/bench_memory.py [--case 3d-hertz-2000] [--steps 200000] [--every 20000]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bagnold.reference_engine import ReferenceEngine  # noqa: E402
from benchmarks.bench_throughput import CASES, build_case  # noqa: E402


def vm_rss_kb() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="3d-hertz-2000", choices=list(CASES))
    parser.add_argument("--steps", type=int, default=200000)
    parser.add_argument("--every", type=int, default=20000)
    args = parser.parse_args()
    case = build_case(args.case)
    before = vm_rss_kb()
    engine = ReferenceEngine(case["scene"], state=case["state"], threads=1)
    engine.step(100)
    created = vm_rss_kb()
    samples = []
    for done in range(0, args.steps, args.every):
        engine.step(args.every)
        samples.append((done + args.every, vm_rss_kb(), engine.contact_count))
    print(f"{args.case}: {engine.count} particles; engine {created - before} kB "
          f"({(created - before) * 1024 / engine.count:.0f} B/particle) after 100 steps")
    for step, rss, contacts in samples:
        print(f"  step {step:>8}: RSS {rss} kB ({rss - created:+d} kB), {contacts} contacts")


if __name__ == "__main__":
    main()
