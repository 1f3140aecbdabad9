"""The dump reader of ``bagnold import``: rows per second against pandas on the same blocks,
and the peak memory of an import of a dump of more than 50 MB.

Writes a 3D chute dump the way LAMMPS does (``dump custom ... id type mass radius x y z vx vy
vz omegax omegay omegaz``, default ``%g`` floats: 6 significant digits), ``--frames`` frames
of ``--atoms`` atoms (default 26 x 25 000 = 650 000 rows, about 57 MB), then measures

* ``bagnold.interop.dumps.read_dump`` over the whole file (headers, field-count checks and
  all), rows per second; the same file gzip compressed;
* pandas' C parser (``read_csv``, whitespace separated, float64) on the same row blocks,
  split out beforehand and timed alone: what the reader's parsing costs at best;
* the reader before issue 18 (``bagnold.adapters.lammps.read_dump_blocks``: a Python split
  per row), on the same file;
* ``import_dumps`` of the file in a fresh process: its wall time and peak resident set
  (``VmHWM``, which a new program image starts afresh; ``ru_maxrss`` would carry the forking
  parent's), against the import of the first half of the frames and a process that only
  imports bagnold: a peak bounded by a frame, not the file, does not grow with the frames.

Each timing is the best of ``--repeat`` runs (the host may be shared). Prints a Markdown
table and writes the figures as JSON (``--out``).

    python benchmarks/bench_dump_reader.py [--frames 26] [--atoms 25000] [--repeat 3]
        [--out benchmarks/results_dump_reader.json]
"""

from __future__ import annotations

import argparse
import gzip
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from bagnold.adapters.lammps import read_dump_blocks  # noqa: E402
from bagnold.interop.dumps import read_dump  # noqa: E402

COLUMNS = ("id type mass radius x y z vx vy vz omegax omegay omegaz").split()
LX, LY = 60.0, 30.0  # 25 000 grains about 20 d deep


def write_dump(path: Path, frames: int, atoms: int, seed: int = 1) -> None:
    """A chute dump: a tenth of the atoms a fixed base (type 2, at rest), the others flowing."""
    rng = np.random.default_rng(seed)
    base = atoms // 10
    depth = atoms * (np.pi / 6) / (0.55 * LX * LY)
    position = np.column_stack([rng.uniform(0, LX, atoms), rng.uniform(0, LY, atoms),
                                np.r_[rng.uniform(0, 1.5, base),
                                      rng.uniform(1.5, 1.5 + depth, atoms - base)]])
    with path.open("w") as handle:
        for frame in range(frames):
            velocity = rng.normal(0.0, 0.5, (atoms, 3)) + [2.0, 0.0, 0.0]
            spin = rng.normal(0.0, 1.0, (atoms, 3))
            velocity[:base] = spin[:base] = 0.0
            position[base:] += 0.01 * velocity[base:]
            handle.write(f"ITEM: TIMESTEP\n{1000 * frame}\nITEM: NUMBER OF ATOMS\n{atoms}\n"
                         f"ITEM: BOX BOUNDS pp pp fm\n0 {LX:g}\n0 {LY:g}\n-1 {depth + 4:g}\n"
                         "ITEM: ATOMS " + " ".join(COLUMNS) + "\n")
            lines = []
            for k in range(atoms):
                x, y, z = position[k]
                vx, vy, vz = velocity[k]
                wx, wy, wz = spin[k]
                lines.append(f"{k + 1} {1 if k >= base else 2} 1 0.5 {x:g} {y:g} {z:g} "
                             f"{vx:g} {vy:g} {vz:g} {wx:g} {wy:g} {wz:g}")
            handle.write("\n".join(lines) + "\n")


def blocks_of(path: Path) -> list[bytes]:
    """Each frame's rows as one byte block (what the parser is given)."""
    blocks, rows, count, header = [], [], 0, False
    with path.open("rb") as handle:
        for line in handle:
            if header:
                rows.append(line)
                if len(rows) == count:
                    blocks.append(b"".join(rows))
                    rows, header = [], False
            elif line.startswith(b"ITEM: NUMBER OF"):
                count = int(next(handle))
            elif line.startswith(b"ITEM: ATOMS"):
                header = True
    return blocks


def best(function, repeat: int) -> tuple[float, int]:
    times, rows = [], 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        rows = function()
        times.append(time.perf_counter() - t0)
    return min(times), rows


def peak_rss_mb(code: str) -> tuple[float, float]:
    """(peak resident set in MB, wall seconds) of ``python -c code`` in a fresh process."""
    script = (f"import time\nt0 = time.perf_counter()\n{code}\n"
              "hwm = next(l for l in open('/proc/self/status') if l.startswith('VmHWM'))\n"
              "print(hwm.split()[1], time.perf_counter() - t0)")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          check=True, cwd=Path(__file__).resolve().parent.parent)
    kb, seconds = done.stdout.split()[-2:]
    return int(kb) / 1024.0, float(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=26)
    parser.add_argument("--atoms", type=int, default=25_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-dump-") as scratch:
        folder = Path(scratch)
        dump = folder / "chute.dump"
        write_dump(dump, args.frames, args.atoms)
        size_mb = dump.stat().st_size / 1e6
        packed = folder / "chute.dump.gz"
        packed.write_bytes(gzip.compress(dump.read_bytes(), compresslevel=6))
        blocks = blocks_of(dump)
        frame_mb = max(len(b) for b in blocks) / 1e6

        def ours(path: Path = dump) -> int:
            return sum(frame.count for frame in read_dump(path))

        def pandas_blocks() -> int:
            rows = 0
            for block in blocks:
                table = pd.read_csv(io.BytesIO(block), sep=r"\s+", header=None,
                                    dtype=np.float64, engine="c")
                rows += table.to_numpy().shape[0]
            return rows

        def old() -> int:
            return sum(data.shape[0] for _, _, data in read_dump_blocks(dump))

        t_ours, rows = best(ours, args.repeat)
        t_gz, _ = best(lambda: ours(packed), args.repeat)
        t_pandas, rows_pandas = best(pandas_blocks, args.repeat)
        t_old, rows_old = best(old, max(1, args.repeat - 1))
        assert rows == rows_pandas == rows_old == args.frames * args.atoms
        idle_mb, _ = peak_rss_mb("import bagnold.interop.importer")
        run = folder / "run"
        import_mb, import_s = peak_rss_mb(
            "from pathlib import Path\nfrom bagnold.interop import ImportSettings, import_dumps"
            f"\nimport_dumps([Path({str(dump)!r})], Path({str(run)!r}), ImportSettings("
            "fixed_types=(2,), tilt_deg=24.0, dt=1e-4, law='hertz'))")
        half = folder / "half.dump"
        with dump.open("rb") as source, half.open("wb") as target:  # the first half
            lines_per_frame = 9 + args.atoms
            for k, line in enumerate(source):
                if k >= lines_per_frame * (args.frames // 2):
                    break
                target.write(line)
        half_mb, _ = peak_rss_mb(
            "from pathlib import Path\nfrom bagnold.interop import ImportSettings, import_dumps"
            f"\nimport_dumps([Path({str(half)!r})], Path({str(folder / 'half')!r}), "
            "ImportSettings(fixed_types=(2,), tilt_deg=24.0, dt=1e-4, law='hertz'))")
    cpu = next((line.split(":", 1)[1].strip() for line in
                Path("/proc/cpuinfo").read_text().splitlines()
                if line.lower().startswith("model name")), platform.processor())
    result = {
        "machine": {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
                    "pandas": pd.__version__, "numpy": np.__version__,
                    "load_average": os.getloadavg()},
        "command": " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "dump_mb": size_mb, "frame_mb": frame_mb, "rows": rows, "frames": args.frames,
        "rows_per_s": {"bagnold read_dump": rows / t_ours,
                       "bagnold read_dump (gzip)": rows / t_gz,
                       "pandas read_csv, same blocks": rows / t_pandas,
                       "before (read_dump_blocks)": rows / t_old},
        "import": {"seconds": import_s, "peak_rss_mb": import_mb,
                   "peak_rss_mb_half_the_frames": half_mb,
                   "peak_rss_mb_python_and_bagnold_only": idle_mb},
    }
    print(f"dump: {size_mb:.1f} MB, {rows} rows in {args.frames} frames "
          f"({frame_mb:.2f} MB per frame); {cpu}, {os.cpu_count()} cores, load "
          f"{result['machine']['load_average'][0]:.1f}")
    print("\n| reader | rows/s | vs pandas |\n|---|---|---|")
    reference = result["rows_per_s"]["pandas read_csv, same blocks"]
    for name, rate in result["rows_per_s"].items():
        print(f"| {name} | {rate:,.0f} | {rate / reference:.2f} |")
    print(f"\nimport_dumps: {import_s:.1f} s, peak RSS {import_mb:.0f} MB (half the frames: "
          f"{half_mb:.0f} MB; Python + bagnold imported, nothing read: {idle_mb:.0f} MB)")
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
