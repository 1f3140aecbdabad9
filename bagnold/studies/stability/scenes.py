"""The stability study's systems: two spheres head on, a small frictionless pile, an undamped
elastic box; and whether a scene would be refused without ``allow_large_dt``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from bagnold.scene import Scene, SceneError, laws, paper
from bagnold.studies.stability.theory import PAIR_MASS, TABLE_I_KN, scaled_tau_n

PILE_BOX = 5.0         # lx = ly of the pile, in d
PILE_PER_LAYER = 30    # spheres per d of depth in a 5 x 5 box at φ ≈ 0.6: 25 x 0.6/(π/6) ≈ 29


def _contact(law: str, kn: float, friction: bool = False) -> dict[str, Any]:
    return {"law": law, "kn": kn, "tau_n": scaled_tau_n(law, kn),
            "mu": laws.TABLE_I_MU if friction else 0.0}


def collision_scene(law: str, integrator: str, kn: float, speed: float, dt: float,
                    allow_large_dt: bool = True) -> Scene:
    """Two unit spheres touching at t = 0, approaching at ``speed`` (no gravity)."""
    tau_n = scaled_tau_n(law, kn)
    contact_time = laws.get(law).collision(kn, tau_n, PAIR_MASS, speed).contact_time
    steps = max(int(math.ceil(3.0 * contact_time / dt)), 12)
    return Scene.from_dict({
        "name": "collision", "dimension": 3, "seed": 1, "box": {"lx": 20.0, "ly": 20.0},
        "gravity": {"g": 0.0, "tilt_deg": 0.0}, "contact": _contact(law, kn),
        "particles": [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": speed / 2},
                      {"x": 6.0, "y": 5.0, "z": 5.0, "vx": -speed / 2}],
        "run": {"dt": dt, "steps": steps, "integrator": integrator, "sample_every": steps,
                "series_every": 1, "allow_large_dt": allow_large_dt},
    })


def pile_scene(law: str, integrator: str, kn: float, layers: float, dt: float, steps: int,
               state_file: Path | None, allow_large_dt: bool = True) -> Scene:
    """A frictionless pile ``layers`` d deep on a rough fixed bottom, 5 x 5 d, at rest."""
    data: dict[str, Any] = {
        "name": "pile", "dimension": 3, "seed": 1, "box": {"lx": PILE_BOX, "ly": PILE_BOX},
        "gravity": {"tilt_deg": 0.0}, "contact": _contact(law, kn),
        "run": {"dt": dt, "steps": steps, "integrator": integrator,
                "sample_every": steps, "series_every": max(steps // 100, 1),
                "allow_large_dt": allow_large_dt},
    }
    if state_file is None:
        data["bottom"] = paper.THREE_D.bottom.as_dict()
        data["fill"] = {"count": int(round(PILE_PER_LAYER * layers)), "packing_fraction": 0.35}
    else:
        data["init"] = {"state_file": str(state_file)}
    return Scene.from_dict(data)


def refused_by_scene(scene: Scene) -> tuple[bool, float]:
    """Whether the same scene without ``allow_large_dt`` is refused, and its dt bound."""
    data = scene.to_dict()
    data["run"]["allow_large_dt"] = False
    bound = scene.time_step_bound().dt_max
    try:
        Scene.from_dict(data)
    except SceneError:
        return True, bound
    return False, bound


def elastic_box_scene(integrator: str, steps: int, count: int) -> Scene:
    """An undamped elastic box (τ_n = 0, μ = 0, linear k_n = 2e5) of spheres falling onto a
    fixed rough bottom and bouncing for ever: total energy is conserved exactly."""
    samples = 200 if steps >= 200 else steps
    return Scene.from_dict({
        "name": "elastic-box", "dimension": 3, "seed": 2,
        "box": {"lx": PILE_BOX, "ly": PILE_BOX}, "gravity": {"tilt_deg": 0.0},
        "contact": {"law": laws.LINEAR.name, "kn": TABLE_I_KN, "tau_n": 0.0, "mu": 0.0},
        "bottom": paper.THREE_D.bottom.as_dict(),
        "fill": {"count": count, "packing_fraction": 0.1},
        "run": {"dt": paper.PAPER_DT, "steps": steps, "integrator": integrator,
                "sample_every": max(steps // samples, 1),
                "series_every": max(steps // samples, 1),
                "checkpoint_every": max(steps // 10, 1)},
    })
