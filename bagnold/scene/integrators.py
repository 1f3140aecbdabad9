"""The integrators a Scene may name (``[run] integrator``), each with its order and the
stability limits of its map -- the one registry that the Scene contract, the dt guard
(:mod:`bagnold.scene.stability`), the studies and the engines' capabilities read.

The paper: "The equations of motion ... were integrated with either a third-order Gear
predictor-corrector or velocity-Verlet scheme with a time step 1e-4" (Ertas et al. 2000).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Integrator:
    """One scheme: its Scene name, the order of its global trajectory error, and the limits
    of its map for a damped linear contact: stable for ``omega dt < omega_dt_limit`` (the
    undamped oscillator) and ``c dt < damping_dt_limit`` (the pure damping rate)."""

    name: str
    order: int
    omega_dt_limit: float
    damping_dt_limit: float
    description: str


VELOCITY_VERLET = Integrator(
    "velocity-verlet", 2, 2.0, 1.0,
    "velocity Verlet (kick-drift-kick), symplectic for conservative forces; velocity-dependent "
    "forces (damping, Eq 1-3) use the half-step velocity")
GEAR3 = Integrator(
    "gear3", 3, math.sqrt(2.0), 0.545,
    "third-order Gear predictor-corrector (the paper's other scheme)")

REGISTRY: dict[str, Integrator] = {i.name: i for i in (VELOCITY_VERLET, GEAR3)}
NAMES: tuple[str, ...] = tuple(REGISTRY)
DEFAULT = VELOCITY_VERLET.name


def get(name: str) -> Integrator:
    """The integrator named ``name``; ValueError naming the allowed ones."""
    if name not in REGISTRY:
        raise ValueError(f"integrator = {name!r}; allowed values are {list(NAMES)}")
    return REGISTRY[name]
