"""Small dense chutes shared by several tests (built once per session)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from bagnold.reference_engine import ReferenceEngine
from bagnold.scene import ParticleState, Scene, laws


def chute_scene(dimension: int, law: str = "linear", tilt: float = 24.0, count: int = 400,
                **run: object) -> Scene:
    if dimension == 3:
        box = {"lx": 6.2, "ly": 5.3}
        bottom = {"kind": "rough-rcp", "diameter": 1.0}
    else:
        box = {"lx": 30.0}
        bottom = {"kind": "regular-array", "diameter": 2.0}
    return Scene.from_dict({
        "name": f"test-chute-{dimension}d", "dimension": dimension, "seed": 11,
        "box": box, "gravity": {"tilt_deg": tilt},
        "contact": {"law": law, **laws.get(law).defaults.as_dict()},  # Table I
        "bottom": bottom, "fill": {"count": count},
        "run": {"dt": 1e-4, **run},
    })


@lru_cache(maxsize=4)
def _settled_state(dimension: int, law: str, tilt: float, settle_steps: int) -> ParticleState:
    scene = chute_scene(dimension, law, tilt)
    engine = ReferenceEngine(scene)
    engine.step(settle_steps)
    return ParticleState(
        ids=np.array(engine.ids), positions=np.array(engine.positions),
        velocities=np.array(engine.velocities),
        angular_velocities=np.array(engine.angular_velocities),
        diameters=np.array(engine.diameters), fixed=np.array(engine.fixed))


def settled_chute(dimension: int, law: str = "linear", tilt: float = 24.0,
                  settle_steps: int = 60000, **run: object) -> ReferenceEngine:
    """A fresh engine on a chute whose loose fill has fallen into a dense flowing pile
    (the settling is done once per session and shared)."""
    scene = chute_scene(dimension, law, tilt, **run)
    return ReferenceEngine(scene, state=_settled_state(dimension, law, tilt, settle_steps))
