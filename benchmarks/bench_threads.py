"""OpenMP scaling of the reference engine on the dense 32 000-particle cases.

    python benchmarks/bench_threads.py [--steps 1000] [--threads 1 2]

Uses the configurations cached by bench_throughput.py (built on first use); prints
M particle-steps/s per thread count, best of two runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bagnold.reference_engine import ReferenceEngine  # noqa: E402
from benchmarks.bench_throughput import build_case  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--cases", nargs="*", default=["3d-hertz-32000", "2d-linear-32000"])
    args = parser.parse_args()
    for name in args.cases:
        case = build_case(name)
        for threads in args.threads:
            best = 0.0
            for _ in range(2):
                engine = ReferenceEngine(case["scene"], state=case["state"], threads=threads)
                engine.step(200)
                t0 = time.perf_counter()
                engine.step(args.steps)
                best = max(best, engine.count * args.steps / (time.perf_counter() - t0))
            print(f"{name:<18} threads {threads}: {best / 1e6:6.2f} M particle-steps/s")


if __name__ == "__main__":
    main()
