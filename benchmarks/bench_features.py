"""The cost of what a scene can skip: each compile-time choice of the reference engine, timed
side by side in one run (issue 9, "The cost of what a scene can skip").

Pairs, each from one settled pile of the throughput benchmark (``bench_throughput.py``'s
cached cases), same dt and skin, one thread:

- frictional (mu = 0.5, Eq 6 with its history) against frictionless (mu = 0: no u_t is
  stored, no tangential force, no torque) -- 3D Hertz;
- Hertz against linear (f(x) = sqrt(x) against 1, Eq 5) -- 3D, frictional; the linear k_n
  is the Hertz k_n times sqrt(mean overlap) of the settled pile, so that the overlaps, and
  with them the contact network, stay about the same (the law's cost is then per contact);
- 2D against 3D at equal particle count -- linear, frictional (the 2D pile has fewer
  contacts per particle, so ns per contact is printed beside the throughput);
- contacts recorded on every step against on none (the engine records on sampled steps
  only; ``step(1, record=True)`` per step is the every-step mode, ``step(1)`` per step the
  same Python overhead without recording).

Every timing starts a fresh engine from the settled pile, untilted (so that each variant
holds the same contact network: a tilted frictionless pile would flow and dilate within the
run, and its cost would fall with its contact count), runs 100 warm-up steps, then
``--steps`` timed steps. The variants are timed round-robin, ``--repeat`` rounds, so that
every variant sees the same host noise; the fastest round counts. Throughput is particles x
steps / seconds; contacts are counted after the timed steps. Run::

    python benchmarks/bench_features.py [--steps 1000] [--repeat 5] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bagnold.reference_engine import ReferenceEngine  # noqa: E402
from bagnold.scene import Scene  # noqa: E402
from benchmarks.bench_throughput import build_case  # noqa: E402


@dataclass(frozen=True)
class Variant:
    name: str
    case: str  # a bench_throughput case
    contact: dict  # changes to the case's [contact]
    record_every_step: bool | None = None  # None: one step(n) call; else n step(1) calls


VARIANTS = [
    Variant("3d hertz frictional", "3d-hertz-2000", {}),
    Variant("3d hertz frictionless", "3d-hertz-2000", {"mu": 0.0}),
    Variant("3d linear frictional", "3d-hertz-2000", {"law": "linear", "kn": "matched"}),
    Variant("2d linear frictional", "2d-linear-2000", {}),
    Variant("3d hertz, step(1) recording every step", "3d-hertz-2000", {}, True),
    Variant("3d hertz, step(1) recording none", "3d-hertz-2000", {}, False),
]

# (what is skipped, the variant that pays for it, the variant that skips it)
COMPARISONS = [
    ("friction (Eqs 4, 6, torques)", "3d hertz frictional", "3d hertz frictionless"),
    ("Hertz's sqrt(x) (Eq 5) against linear", "3d hertz frictional", "3d linear frictional"),
    ("the third dimension (equal N)", "3d linear frictional", "2d linear frictional"),
    ("recording contacts on every step", "3d hertz, step(1) recording every step",
     "3d hertz, step(1) recording none"),
]


def make_engine(variant: Variant) -> ReferenceEngine:
    case = build_case(variant.case)
    scene = case["scene"].with_tilt(0.0)
    data = scene.to_dict()
    contact = dict(variant.contact)
    if contact.get("kn") == "matched":
        # kn_linear delta = kn_hertz sqrt(delta/d) delta at the pile's mean overlap (Eq 5)
        probe = ReferenceEngine(scene, state=case["state"], threads=1)
        probe.step(1, record=True)
        mean_overlap = float(probe.contacts()["overlap"].mean())
        contact["kn"] = data["contact"]["kn"] * mean_overlap ** 0.5
    data["contact"].update(contact)
    return ReferenceEngine(Scene.from_dict(data), state=case["state"], threads=1)


def timed_steps(engine: ReferenceEngine, variant: Variant, steps: int) -> tuple[float, float]:
    """Seconds for ``steps`` steps, and the mean contact count over them (sampled every
    ``CHUNK`` steps: the contact network of a variant drifts as its pile relaxes)."""
    seconds, contacts = 0.0, []
    for _ in range(steps // CHUNK):
        t0 = time.perf_counter()
        if variant.record_every_step is None:
            engine.step(CHUNK)
        else:
            for _ in range(CHUNK):
                engine.step(1, record=variant.record_every_step)
        seconds += time.perf_counter() - t0
        contacts.append(engine.contact_count)
    return seconds, sum(contacts) / len(contacts)


CHUNK = 100


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", help="write the results as JSON")
    args = parser.parse_args()
    engines: dict[str, ReferenceEngine] = {}
    best = {v.name: (float("inf"), 0.0) for v in VARIANTS}
    for _ in range(args.repeat):
        for v in VARIANTS:
            engine = make_engine(v)
            engine.step(100)  # warm-up: caches, first list builds
            best[v.name] = min(best[v.name], timed_steps(engine, v, args.steps))
            engines[v.name] = engine
    rows = []
    print(f"{'variant':<42} {'N':>5} {'contacts':>8} {'M p-steps/s':>12} {'ns/contact':>11}")
    for v in VARIANTS:
        e = engines[v.name]
        seconds, contacts = best[v.name]
        pss = e.count * args.steps / seconds
        # per contact and step, everything included (integrator, list builds)
        ns_per_contact = seconds / args.steps / max(contacts, 1.0) * 1e9
        rows.append({"variant": v.name, "particles": e.count, "mean_contacts": contacts,
                     "engine": e.description, "seconds": seconds,
                     "particle_steps_per_second": pss, "ns_per_contact": ns_per_contact})
        print(f"{v.name:<42} {e.count:>5} {contacts:>8.0f} {pss / 1e6:>12.2f} "
              f"{ns_per_contact:>11.1f}")
    by_name = {r["variant"]: r for r in rows}
    print()
    comparisons = []
    for what, paying, skipping in COMPARISONS:
        a, b = by_name[paying], by_name[skipping]
        ratio = b["particle_steps_per_second"] / a["particle_steps_per_second"]
        per_contact = a["ns_per_contact"] / b["ns_per_contact"]
        comparisons.append({"skipped": what, "paying": paying, "skipping": skipping,
                            "speed_up": ratio, "speed_up_per_contact": per_contact})
        print(f"skipping {what}: {ratio:.2f}x per particle-step, {per_contact:.2f}x per "
              f"contact ({skipping} / {paying})")
    if args.out:
        meta = {"machine": platform.machine(), "cpu_count": os.cpu_count(),
                "python": platform.python_version(), "load_average": os.getloadavg(),
                "date": time.strftime("%Y-%m-%d %H:%M"), "command": " ".join(sys.argv),
                "steps": args.steps, "repeat": args.repeat}
        Path(args.out).write_text(json.dumps(
            {"meta": meta, "variants": rows, "comparisons": comparisons}, indent=2) + "\n")


if __name__ == "__main__":
    main()
