"""Beyond one core: LAMMPS and LIGGGHTS on MPI ranks, the reference engine on threads.

    python benchmarks/bench_mpi.py [--particles 100000] [--steps 1000] [--ranks 1 2]

A dense 3D Hertz pile of about ``--particles`` spheres (the bench_throughput.py
construction: rough RCP bottom, dense random packing settled under gravity, then tilted
24°), run through the adapters exactly as ``bagnold run --engine lammps --mpi N`` runs it
(`get_adapter(name).run_scene(..., mpi_ranks=N)`; the reference engine with ``threads=N``),
from the same state, the same dt and skin, one final snapshot. Throughput is particle-steps
per second of the engine's own stepping time (LAMMPS/LIGGGHTS: their "Loop time"); the
engines alternate, best of ``--repeat``. Prints a Markdown table; ``--out`` writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.bench_throughput import cached_case, dense_case  # noqa: E402


def pile(particles: int, settle_steps: int) -> dict:
    """The cached pile (every engine gets identical input)."""
    def build() -> dict:
        t0 = time.perf_counter()
        case = dense_case(3, particles, settle_steps=settle_steps,
                          threads=os.cpu_count() or 1)
        print(f"built and settled the pile in {time.perf_counter() - t0:.0f} s",
              file=sys.stderr)
        return case

    return cached_case(f"3d-hertz-{particles}-settled{settle_steps}", build)


def run_once(engine: str, case: dict, steps: int, parallel: int) -> dict:
    from bagnold.adapters import get_adapter

    scene = case["scene"].with_run(steps=steps, sample_every=steps, series_every=steps,
                                   checkpoint_every=steps)
    with tempfile.TemporaryDirectory(prefix=f"bench-mpi-{engine}-") as tmp:
        adapter = get_adapter(engine)
        if engine == "reference":
            summary = adapter.run_scene(scene, Path(tmp) / "run", steps=steps,
                                        threads=parallel, state=case["state"])
        else:
            summary = adapter.run_scene(scene, Path(tmp) / "run", steps=steps,
                                        mpi_ranks=parallel, state=case["state"])
    seconds = summary["stepping_seconds"]  # the engine's own loop time, without start-up
    return {"engine": engine, "parallel": parallel,
            "kind": "threads" if engine == "reference" else "MPI ranks",
            "particles": int(summary["particles"]), "steps": steps, "seconds": float(seconds),
            "throughput": summary["particles"] * steps / float(seconds),
            "process_seconds": summary.get("engine_seconds"),
            "contacts": summary.get("contacts"), "version": summary.get("engine_version"),
            "command": summary.get("engine_command")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=int, default=100_000)
    parser.add_argument("--settle-steps", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--ranks", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--engines", nargs="*", default=["reference", "lammps", "liggghts"])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    engines = [e for e in args.engines
               if e == "reference" or shutil.which({"lammps": "lmp"}.get(e, e))]
    case = pile(args.particles, args.settle_steps)
    best: dict[tuple[str, int], dict] = {}
    for _ in range(args.repeat):  # alternate, so every engine sees the same host noise
        for engine in engines:
            for parallel in args.ranks:
                row = run_once(engine, case, args.steps, parallel)
                key = (engine, parallel)
                if key not in best or row["throughput"] > best[key]["throughput"]:
                    best[key] = row
                print(f"{engine} x{parallel}: {row['throughput'] / 1e6:.2f} M particle-steps/s",
                      file=sys.stderr)
    load = os.getloadavg()
    print(f"\n{case['state'].count} particles, {args.steps} steps, best of {args.repeat}; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}\n")
    print("| engine | parallel | M particle-steps/s | speed-up against 1 |")
    print("|---|---|---|---|")
    for (engine, parallel), row in sorted(best.items()):
        one = best.get((engine, 1))
        speedup = f"{row['throughput'] / one['throughput']:.2f}" if one else "-"
        print(f"| {engine} | {parallel} {row['kind']} | {row['throughput'] / 1e6:.2f} | "
              f"{speedup} |")
    if args.out:
        Path(args.out).write_text(json.dumps({"load_average": load, "rows": list(best.values())},
                                             indent=2) + "\n")


if __name__ == "__main__":
    main()
