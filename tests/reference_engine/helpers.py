"""Small scene factories for the reference-engine tests."""

from __future__ import annotations

import math
from typing import Any

from bagnold.scene import Scene


def particle_scene(particles: list[dict[str, Any]], dimension: int = 3, g: float = 0.0,
                   box: float = 20.0, **sections: dict[str, Any]) -> Scene:
    """A scene of explicitly listed particles in a large periodic box."""
    data: dict[str, Any] = {
        "name": "test", "dimension": dimension, "seed": 1,
        "box": {"lx": box, "ly": box},
        "gravity": {"g": g, "tilt_deg": 0.0},
        "particles": particles,
    }
    for name, table in sections.items():
        data[name] = table
    return Scene.from_dict(data)


def row_of(engine: Any, particle_id: int) -> int:
    """Row of a particle id in the engine's (possibly re-sorted) arrays."""
    return int(list(engine.ids).index(particle_id))


def order_tolerance(relative: float) -> float:
    """How far an observed convergence order may lie from the scheme's order p.

    Halving the step: e(h)/e(h/2) = 2^p (1 + a)/(1 + b), where a, b are the neglected terms
    relative to the leading one (|a|, |b| <= ``relative``, their size at the coarser step);
    so |log2(e(h)/e(h/2)) - p| <= log2((1 + relative)/(1 - relative)).
    """
    if not 0 <= relative < 1:
        raise ValueError(f"relative = {relative!r}: must be in [0, 1) for the leading term to "
                         "dominate")
    return math.log2((1 + relative) / (1 - relative))
