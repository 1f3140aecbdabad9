"""Integrators show their formal order; energy is conserved without damping and friction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bagnold.reference_engine import ReferenceEngine
from tests.reference_engine.helpers import particle_scene, row_of

GAP = 0.99  # centre distance of the trapped sphere to each fixed neighbour: overlap 0.01
SPEED = 0.5  # small enough that both contacts stay closed (smooth dynamics)
T_END = 0.05


def trapped_sphere(dt: float, integrator: str, law: str) -> tuple[float, float]:
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "fixed": True},
         {"x": 5.0 + GAP, "y": 5.0, "z": 5.0, "vx": SPEED},
         {"x": 5.0 + 2 * GAP, "y": 5.0, "z": 5.0, "fixed": True}],
        contact={"law": law, "tau_n": 0.0, "mu": 0.0},
        run={"dt": dt, "integrator": integrator},
    )
    engine = ReferenceEngine(scene)
    engine.step(int(round(T_END / dt)))
    row = row_of(engine, 1)
    return engine.positions[row, 0] - 5.0 - GAP, engine.velocities[row, 0]


def trapped_oracle(law: str) -> float:
    kn = 2e5

    def force(overlap: float) -> float:
        return kn * overlap * (math.sqrt(overlap) if law == "hertz" else 1.0)

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        x, v = y
        return [v, force(1 - (GAP + x)) - force(1 - (GAP - x))]

    sol = solve_ivp(rhs, (0.0, T_END), [0.0, SPEED], method="DOP853", rtol=1e-13, atol=1e-16)
    return float(sol.y[0, -1])


# Formal orders: velocity Verlet 2; the four-value Gear predictor-corrector 3 (it reaches 4 on
# these conservative problems once started with the correct da/dt).
@pytest.mark.parametrize("law", ["linear", "hertz"])
@pytest.mark.parametrize(("integrator", "formal_order"), [("velocity-verlet", 2), ("gear3", 3)])
def test_integrator_shows_its_formal_order(law: str, integrator: str, formal_order: int) -> None:
    exact = trapped_oracle(law)
    dts = (2e-4, 1e-4, 5e-5)
    errors = np.array([abs(trapped_sphere(dt, integrator, law)[0] - exact) for dt in dts])
    orders = np.log2(errors[:-1] / errors[1:])
    assert np.all(orders > formal_order - 0.2), orders


def gas_energy_drift(dt: float, steps_time: float = 0.2) -> float:
    """Largest relative change of total energy in a frictionless, undamped dense gas."""
    rng = np.random.default_rng(7)
    grid = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(4)), -1).reshape(-1, 3)
    pos = 1.15 * grid + 0.6
    vel = rng.normal(0.0, 1.0, size=pos.shape)
    particles = [{"x": p[0], "y": p[1], "z": p[2], "vx": v[0], "vy": v[1], "vz": v[2]}
                 for p, v in zip(pos, vel)]
    scene = particle_scene(particles, box=4.6,
                           contact={"law": "hertz", "tau_n": 0.0, "mu": 0.0},
                           run={"dt": dt, "skin": 0.2})
    engine = ReferenceEngine(scene)
    e0 = engine.total_energy()
    worst = 0.0
    for _ in range(int(round(steps_time / dt / 50))):
        engine.step(50)
        worst = max(worst, abs(engine.total_energy() - e0))
    return worst / e0


def test_energy_conserved_without_damping_and_friction_at_second_order() -> None:
    drift = [gas_energy_drift(dt) for dt in (1e-4, 5e-5)]
    # velocity Verlet is symplectic: the energy error is bounded and O(dt^2); collisions
    # (force kinks at delta = 0) keep it from being smoother than that.
    assert drift[0] < 1e-3
    assert drift[0] / drift[1] > 2 ** 1.7, drift
