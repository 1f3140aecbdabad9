"""Throughput and peak memory: reference engine against LAMMPS on the same configurations.

Cases: dense 3D Hertz chutes and dense 2D linear chutes (Table I constants) at N = 2000,
8000 and 32000, plus LAMMPS's own 32 000-particle chute benchmark configuration
(``../shared/data/lammps-bench-chute.data``, its linear law and gravity at 26 degrees).
Every case starts both engines from one configuration file, runs the same number of steps
with the same dt and skin, one thread / one MPI rank each, in a fresh process (so peak RSS
is per run). Throughput = particles x steps / stepping time (LAMMPS: its "Loop time").

    python benchmarks/bench_throughput.py --out benchmarks/results.json [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data" / "lammps-bench-chute.data"
SKIN = 0.3
SETTLE_STEPS = 50000


# ---- configurations ---------------------------------------------------------------------
def dense_case(dimension: int, total: int, seed: int = 5, settle_steps: int = SETTLE_STEPS,
               threads: int = 1) -> dict:
    """A dense pile of about ``total`` particles: bottom + a dense random packing above it."""
    from bagnold.scene import Scene, laws
    from bagnold.scene.generate import ParticleState, build_initial_state, dense_random_packing

    if dimension == 3:
        depth = 20.0
        area = total / (0.6 * depth / (math.pi / 6))
        ly = math.sqrt(area / 2.0)
        lx = 2.0 * ly
        law, tilt, bottom = laws.HERTZ, 24.0, {"kind": "rough-rcp"}
        box = {"lx": lx, "ly": ly}
    else:
        depth = 40.0
        lx = total / (0.8 * depth / (math.pi / 4))
        law, tilt, bottom = laws.LINEAR, 20.0, {"kind": "regular-array", "diameter": 2.0}
        box = {"lx": lx}
    scene = Scene.from_dict({
        "name": f"bench-{dimension}d-{total}", "dimension": dimension, "seed": seed,
        "box": box, "gravity": {"tilt_deg": tilt}, "contact": {"law": law.name},
        "bottom": bottom, "run": {"dt": 1e-4, "skin": SKIN},
    })
    base = build_initial_state(scene)
    top = float(np.max(base.positions[:, 2] + 0.5 * base.diameters))
    rng = np.random.default_rng(seed)
    n_flow = total - base.count
    if dimension == 3:
        height = n_flow * (math.pi / 6) / (0.58 * lx * ly)
        pts = dense_random_packing((lx, ly, height), 1.0, rng, 0.58, overlap_tolerance=1e-3)
    else:
        height = n_flow * (math.pi / 4) / (0.78 * lx)
        xz = dense_random_packing((lx, height), 1.0, rng, 0.78, overlap_tolerance=1e-3)
        pts = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
    pts[:, 2] += top + 0.55
    n = len(pts)
    flow = ParticleState(
        ids=np.arange(n), positions=pts, velocities=np.zeros((n, 3)),
        angular_velocities=np.zeros((n, 3)), diameters=np.ones(n), fixed=np.zeros(n, bool))
    state = ParticleState.concatenate([base, flow])
    # Let the packing settle into contact under gravity (untilted, so it stays a dense pile):
    # throughput depends on the contact count, and a freshly relaxed packing has none.
    from bagnold.reference_engine import ReferenceEngine

    settle = ReferenceEngine(scene.with_tilt(0.0), state=state, threads=threads)
    settle.step(settle_steps)
    state = ParticleState(
        ids=np.array(settle.ids), positions=np.array(settle.positions),
        velocities=np.array(settle.velocities),
        angular_velocities=np.array(settle.angular_velocities),
        diameters=np.array(settle.diameters), fixed=np.array(settle.fixed))
    return {"scene": scene, "state": state}


def lammps_bench_case() -> dict:
    """LAMMPS's bench/in.chute configuration, read from its data file."""
    from bagnold.scene import Scene, laws
    from bagnold.scene.generate import ParticleState

    lines = SHARED_DATA.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip().startswith("Atoms")) + 2
    rows = []
    for ln in lines[start:]:
        if not ln.strip():
            break
        rows.append([float(v) for v in ln.split()[:7]])
    atoms = np.array(rows)
    n = len(atoms)
    # the benchmark's gran/hooke/history 2e5 NULL 50 NULL 0.5 0: gamma_n = 50 per m_eff;
    # its spheres have density 1 (m = pi/6); we keep m = 1 and tau_n = 50 * 0.5 / 2e5.
    scene = Scene.from_dict({
        "name": "lammps-bench-chute", "dimension": 3, "seed": 0, "box": {"lx": 40.0,
                                                                          "ly": 20.0},
        "gravity": {"tilt_deg": 26.0},
        "contact": {"law": laws.LINEAR.name, "tau_n": 50 * 0.5 / laws.TABLE_I_KN},
        "run": {"dt": 1e-4, "skin": SKIN},
    })
    state = ParticleState(
        ids=atoms[:, 0].astype(np.int64) - 1, positions=atoms[:, 4:7].copy(),
        velocities=np.zeros((n, 3)), angular_velocities=np.zeros((n, 3)),
        diameters=atoms[:, 2].copy(), fixed=atoms[:, 1] == 2)
    return {"scene": scene, "state": state}


# ---- LAMMPS input ------------------------------------------------------------------------
def write_lammps(case: dict, workdir: Path, steps: int) -> Path:
    """Data + input for LAMMPS with the paper's constants mapped (docs/adapters.md).

    Linear: gran/hooke/history kn kt gamma_n 0 mu 0 with gamma_n = kn tau_n / m_eff.
    Hertz: gran/hertz/history scales by sqrt(delta R_i R_j/(R_i + R_j)) = sqrt(delta)/2 for
    d = 1, against the paper's sqrt(delta/d): kn, kt and gamma_n doubled. Fixed particles are
    left out of the integrator (m_eff stays m/2 for mobile pairs).
    2D: the paper's x-z plane is LAMMPS's x-y plane (z -> y)."""
    from bagnold.adapters import mapping

    scene, state = case["scene"], case["state"]
    dim = scene.dimension
    c = scene.contact
    params = mapping.lammps_parameters(c, mapping.particle_scales(scene))
    kn, kt, gamma_n, style = params["kn"], params["kt"], params["gamma_n"], params["pair_style"]
    pos = state.positions.copy()
    if dim == 2:
        pos = np.column_stack([pos[:, 0], pos[:, 2], np.zeros(len(pos))])
    lo = pos.min(axis=0) - 2.0
    hi = pos.max(axis=0) + 40.0
    # LAMMPS takes mass = density * pi d^3/6 in 2D too (checked by the adapters' tests), and
    # the scene's particles have m = 1 at d = 1 (spheres d^3, disks d^2): density 6/pi.
    density = 6.0 / math.pi
    data = workdir / "bench.data"
    with data.open("w") as f:
        f.write(f"bagnold benchmark {scene.name}\n\n{state.count} atoms\n2 atom types\n\n")
        f.write(f"0 {scene.box.lx} xlo xhi\n")
        if dim == 3:
            f.write(f"0 {scene.box.ly} ylo yhi\n{lo[2]} {hi[2]} zlo zhi\n\nAtoms\n\n")
        else:
            f.write(f"{lo[1]} {hi[1]} ylo yhi\n-0.5 0.5 zlo zhi\n\nAtoms\n\n")
        for k in range(state.count):
            t = 2 if state.fixed[k] else 1
            x, y, z = (float(v) for v in pos[k])
            f.write(f"{k + 1} {t} {float(state.diameters[k])} {density} {x!r} {y!r} {z!r}\n")
    theta = math.radians(scene.gravity.tilt_deg)
    if dim == 3:
        gravity = f"vector {math.sin(theta)} 0 {-math.cos(theta)}"
        boundary, extra = "p p f", ""
    else:
        gravity = f"vector {math.sin(theta)} {-math.cos(theta)} 0"
        boundary, extra = "p f p", "fix 3 all enforce2d\n"
    script = workdir / "in.bench"
    script.write_text(textwrap.dedent(f"""\
        units lj
        dimension {dim}
        atom_style sphere
        boundary {boundary}
        newton off
        comm_modify vel yes
        read_data {data.name}
        neighbor {SKIN} bin
        neigh_modify delay 0 every 1 check yes exclude type 2 2
        pair_style {style} {kn!r} {kt!r} {gamma_n!r} 0.0 {c.mu} 0
        pair_coeff * *
        group mobile type 1
        fix 1 mobile nve/sphere{" disc" if dim == 2 else ""}
        fix 2 mobile gravity 1.0 {gravity}
        """) + extra + textwrap.dedent(f"""\
        timestep {scene.run.dt}
        thermo_modify lost error
        thermo 1000
        run 500
        run {steps}
        """))
    return script


def run_lammps(script: Path) -> dict:
    """Runs lmp in a child process; its peak RSS comes from RUSAGE_CHILDREN."""
    code = textwrap.dedent(f"""
        import resource, subprocess, sys, json
        p = subprocess.run(["lmp", "-in", {script.name!r}, "-log", "log.lammps", "-screen",
                            "none"], cwd={str(script.parent)!r}, env=dict(
                            __import__("os").environ, OMP_NUM_THREADS="1"))
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        print(json.dumps({{"rc": p.returncode, "max_rss_kb": rss}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    info = json.loads(out.stdout.strip().splitlines()[-1])
    log = (script.parent / "log.lammps").read_text()
    if info["rc"] != 0:
        raise RuntimeError(f"LAMMPS failed:\n{log[-2000:]}")
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with "
                       r"(\d+) atoms", log)
    seconds, _procs, steps, atoms = loops[-1]
    version = re.search(r"LAMMPS \((.*?)\)", log)
    return {"seconds": float(seconds), "steps": int(steps), "particles": int(atoms),
            "max_rss_mb": info["max_rss_kb"] / 1024,
            "version": version.group(1) if version else None}


def run_reference(case_name: str, steps: int, quick: bool, precision: str = "double"
                  ) -> dict:
    """The reference engine in a fresh process: 500 warm-up steps, then timed steps, with
    the pair loop's ``precision`` ("double" or "mixed", ``[run] precision``)."""
    code = textwrap.dedent(f"""
        import json, resource, sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from benchmarks.bench_throughput import build_case
        case = build_case({case_name!r}, {quick!r})
        from bagnold.reference_engine import ReferenceEngine, _core
        case["scene"] = case["scene"].with_run(precision={precision!r})
        def vm_rss_mb():
            for line in open("/proc/self/status"):
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        before = vm_rss_mb()
        engine = ReferenceEngine(case["scene"], state=case["state"], threads=1)
        engine.step(500)
        t0 = time.perf_counter()
        engine.step({steps})
        seconds = time.perf_counter() - t0
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(json.dumps({{"seconds": seconds, "steps": {steps}, "particles": engine.count,
                          "max_rss_mb": rss / 1024, "engine_rss_mb": vm_rss_mb() - before,
                          "contacts": engine.contact_count,
                          "variant": engine.description, "precision": {precision!r},
                          "kernel_build": _core.mixed_kernel_build()}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ, OMP_NUM_THREADS="1"))
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


CASES = {
    "3d-hertz-2000": (3, 2000), "3d-hertz-8000": (3, 8000), "3d-hertz-32000": (3, 32000),
    "2d-linear-2000": (2, 2000), "2d-linear-8000": (2, 8000), "2d-linear-32000": (2, 32000),
    "lammps-bench-chute-32000": None,
}
_CACHE = ROOT / "build" / "bench-cache"


def build_case(name: str, quick: bool = False) -> dict:
    """Builds (and caches as .npz, so both engines get identical input) a case."""
    spec = CASES[name]
    if spec is None:
        return lammps_bench_case()
    dimension, total = spec
    return cached_case(name, lambda: dense_case(dimension, total))


def cached_case(name: str, build: Any) -> dict:
    """``build()`` once, then the cached .npz (so every engine gets identical input)."""
    from bagnold.scene import Scene
    from bagnold.scene.generate import ParticleState

    _CACHE.mkdir(parents=True, exist_ok=True)
    path = _CACHE / f"{name}.npz"
    if path.exists():
        with np.load(path) as d:
            state = ParticleState(ids=d["ids"], positions=d["positions"],
                                  velocities=d["velocities"],
                                  angular_velocities=d["angular_velocities"],
                                  diameters=d["diameters"], fixed=d["fixed"])
            return {"scene": Scene.from_dict(json.loads(str(d["scene"]))), "state": state}
    case = build()
    s = case["state"]
    np.savez(path, ids=s.ids, positions=s.positions, velocities=s.velocities,
             angular_velocities=s.angular_velocities, diameters=s.diameters, fixed=s.fixed,
             scene=json.dumps(case["scene"].to_dict()))
    return case


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results.json"))
    parser.add_argument("--quick", action="store_true", help="fewer steps")
    parser.add_argument("--cases", nargs="*", default=list(CASES))
    parser.add_argument("--precision", nargs="+", default=["double"],
                        choices=["double", "mixed"],
                        help="the reference engine's pair-loop precision(s), each timed")
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs per engine, alternating; the fastest counts (noisy host)")
    args = parser.parse_args()
    have_lammps = shutil.which("lmp") is not None
    results = []
    for name in args.cases:
        case = build_case(name, args.quick)
        n = case["state"].count
        steps = int(max(1000, min(20000, 4e7 / n))) // (4 if args.quick else 1)
        row = {"case": name, "particles": n, "steps": steps, "dt": case["scene"].run.dt,
               "skin": SKIN}
        ref_runs: dict[str, list[dict]] = {p: [] for p in args.precision}
        lmp_runs = []
        for _ in range(args.repeat):  # alternate the engines so both see the same host noise
            for precision in args.precision:
                ref_runs[precision].append(run_reference(name, steps, args.quick, precision))
            if have_lammps:
                with tempfile.TemporaryDirectory() as tmp:
                    lmp_runs.append(run_lammps(write_lammps(case, Path(tmp), steps)))
        for precision in args.precision:
            if precision == "double":
                continue
            runs = ref_runs[precision]
            best = min(runs, key=lambda r: r["seconds"])
            row[f"reference_{precision}_pss"] = best["particles"] * best["steps"] / best["seconds"]
            row[f"reference_{precision}_pss_all"] = [r["particles"] * r["steps"] / r["seconds"]
                                                     for r in runs]
            row[f"reference_{precision}_kernel_build"] = best["kernel_build"]
            row[f"reference_{precision}_max_rss_mb"] = best["max_rss_mb"]
        if "double" in ref_runs:
            ref = min(ref_runs["double"], key=lambda r: r["seconds"])
            row["reference_pss"] = ref["particles"] * ref["steps"] / ref["seconds"]
            row["reference_pss_all"] = [r["particles"] * r["steps"] / r["seconds"]
                                        for r in ref_runs["double"]]
            row["reference_max_rss_mb"] = ref["max_rss_mb"]
            row["reference_engine_rss_mb"] = ref["engine_rss_mb"]
            row["reference_contacts"] = ref["contacts"]
        if lmp_runs:
            lmp = min(lmp_runs, key=lambda r: r["seconds"])
            row["lammps_pss"] = lmp["particles"] * lmp["steps"] / lmp["seconds"]
            row["lammps_pss_all"] = [r["particles"] * r["steps"] / r["seconds"]
                                     for r in lmp_runs]
            row["lammps_max_rss_mb"] = lmp["max_rss_mb"]
            row["lammps_version"] = lmp["version"]
            for precision in args.precision:
                key = "reference_pss" if precision == "double" else f"reference_{precision}_pss"
                ratio = "ratio" if precision == "double" else f"{precision}_ratio"
                row[ratio] = row[key] / row["lammps_pss"]
        print(json.dumps(row), flush=True)
        results.append(row)
    meta = {"machine": platform.machine(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%d %H:%M"), "command": " ".join(sys.argv)}
    Path(args.out).write_text(json.dumps({"meta": meta, "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
