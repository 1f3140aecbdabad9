"""OpenMP scaling of the reference engine on the dense 32 000-particle cases, and on the
100 000-sphere pile of bench_mpi.py (``--cases 3d-hertz-100000``, settled 10 000 steps).

    python benchmarks/bench_threads.py [--steps 1000] [--threads 1 2] [--precision mixed]

Uses the configurations cached by bench_throughput.py / bench_mpi.py (built on first use);
prints M particle-steps/s per thread count, best of two runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bagnold.reference_engine import ReferenceEngine  # noqa: E402
from benchmarks.bench_mpi import pile  # noqa: E402
from benchmarks.bench_throughput import build_case  # noqa: E402

# the pile of bench_mpi.py: the case LAMMPS's and LIGGGHTS's MPI ranks are measured on
MPI_PILE = {"3d-hertz-100000": (100_000, 10_000)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--cases", nargs="*", default=["3d-hertz-32000", "2d-linear-32000"])
    parser.add_argument("--precision", default="double", choices=["double", "mixed"])
    args = parser.parse_args()
    for name in args.cases:
        case = pile(*MPI_PILE[name]) if name in MPI_PILE else build_case(name)
        case["scene"] = case["scene"].with_run(precision=args.precision)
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
