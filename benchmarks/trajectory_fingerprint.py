"""Bitwise trajectory check across builds of the reference engine.

Runs every compiled variant the benchmarks touch (3D Hertz and 2D linear; frictionless,
elastic and damped tangential models; velocity Verlet and Gear; one and two threads; YADE's
Hertz-Mindlin law with its incremental shear) for a
few hundred steps from the cached benchmark piles, with the contacts of the last step
recorded, and writes the final state, forces and contacts to an .npz. Run it with one
build (``--out old.npz``), rebuild, and run it again with ``--compare old.npz``: a
restructured pair loop that keeps the floating-point operations and their order must give
identical bits.

    python benchmarks/trajectory_fingerprint.py --out /tmp/old.npz
    python benchmarks/trajectory_fingerprint.py --compare /tmp/old.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bagnold.reference_engine import ReferenceEngine  # noqa: E402
from bagnold.scene import Scene  # noqa: E402
from benchmarks.bench_throughput import build_case  # noqa: E402

# (case, contact changes, integrator, threads)
VARIANTS = [
    ("3d-hertz-2000", {}, "velocity-verlet", 1),
    ("3d-hertz-2000", {"mu": 0.0}, "velocity-verlet", 1),
    ("3d-hertz-2000", {"tau_t_over_tau_n": 1.0}, "velocity-verlet", 1),
    ("3d-hertz-2000", {"law": "linear", "clamp_attractive": True}, "gear3", 1),
    ("3d-hertz-2000", {}, "velocity-verlet", 2),
    ("2d-linear-2000", {}, "velocity-verlet", 1),
    ("2d-linear-2000", {"mu": 0.0}, "gear3", 1),
    ("2d-linear-2000", {"tau_t_over_tau_n": 1.0, "law": "hertz"}, "velocity-verlet", 2),
    # YADE's Hertz-Mindlin (incremental shear, damping ~ sqrt(m_eff f)), damped tangentially
    ("3d-hertz-2000", {"law": "hertz-mindlin-yade", "tau_n": 2.4650062617e-05,
                       "tau_t_over_tau_n": 1.0}, "velocity-verlet", 1),
]


def fingerprint(steps: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for n, (case_name, contact, integrator, threads) in enumerate(VARIANTS):
        case = build_case(case_name)
        data = case["scene"].to_dict()
        data["contact"].update(contact)
        data["run"]["integrator"] = integrator
        scene = Scene.from_dict(data)
        engine = ReferenceEngine(scene, state=case["state"], threads=threads)
        engine.step(steps, record=True)
        key = f"v{n}"
        out[f"{key}_position"] = np.array(engine.positions)
        out[f"{key}_velocity"] = np.array(engine.velocities)
        out[f"{key}_omega"] = np.array(engine.angular_velocities)
        for name, values in engine.contacts().items():
            out[f"{key}_contact_{name}"] = np.array(values)
        i, j, u = engine.tangential_history()
        out[f"{key}_history_u"] = np.array(u)
        print(f"{key}: {engine.description}, {integrator}, {threads} thread(s), "
              f"{engine.contact_count} contacts", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out")
    parser.add_argument("--compare")
    args = parser.parse_args()
    result = fingerprint(args.steps)
    if args.out:
        np.savez(args.out, **result)
    if args.compare:
        with np.load(args.compare) as npz:  # read whole: the report below needs it open
            old = {k: npz[k] for k in npz.files}
        differing = [k for k in old
                     if k not in result or old[k].shape != result[k].shape
                     or not np.array_equal(old[k].view(np.uint8), result[k].view(np.uint8))]
        for k in differing:
            a, b = old[k], result.get(k)
            diff = (np.max(np.abs(a - b)) if b is not None and a.shape == b.shape
                    else "shape")
            print(f"DIFFERS {k}: max |old - new| = {diff}")
        print(f"identical bits: {len(old) - len(differing)} of {len(old)} arrays")
        if differing:
            sys.exit(1)


if __name__ == "__main__":
    main()
