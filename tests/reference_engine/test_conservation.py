"""Momentum (linear; orbital + spin) conservation with friction and damping."""

from __future__ import annotations

import numpy as np

from bagnold.reference_engine import ReferenceEngine
from tests.reference_engine.helpers import particle_scene

EPS = np.finfo(float).eps


def frictional_gas(threads: int = 1) -> ReferenceEngine:
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.arange(5), np.arange(5), np.arange(5)), -1).reshape(-1, 3)
    pos = 1.1 * grid + 0.55 + rng.uniform(-0.02, 0.02, size=grid.shape)
    vel = rng.normal(0.0, 2.0, size=pos.shape)
    om = rng.normal(0.0, 5.0, size=pos.shape)
    particles = [{"x": p[0], "y": p[1], "z": p[2], "vx": v[0], "vy": v[1], "vz": v[2],
                  "wx": w[0], "wy": w[1], "wz": w[2]} for p, v, w in zip(pos, vel, om)]
    scene = particle_scene(particles, box=5.5, run={"dt": 1e-4, "threads": threads})
    return ReferenceEngine(scene)


def test_linear_momentum_conserved_in_periodic_frictional_gas() -> None:
    engine = frictional_gas()
    p0 = (engine.masses[:, None] * engine.velocities).sum(axis=0)
    force_scale = 0.0
    steps = 2000
    for _ in range(steps // 100):
        engine.step(100)
        force_scale = max(force_scale, float(np.abs(engine.forces).sum()))
    p1 = (engine.masses[:, None] * engine.velocities).sum(axis=0)
    # Pair forces are applied as +F and -F exactly; only the rounding of the per-particle
    # sums remains: at most a few eps of the summed force magnitudes per step.
    bound = 8 * EPS * force_scale * 1e-4 * steps
    assert engine.contact_count > 0
    assert np.all(np.abs(p1 - p0) <= bound), (p1 - p0, bound)


def angular_momentum(engine: ReferenceEngine) -> np.ndarray:
    m, x, v = engine.masses, engine.positions, engine.velocities
    inertia = m * engine.diameters**2 / 10.0
    return (m[:, None] * np.cross(x, v)).sum(axis=0) + (inertia[:, None] *
                                                         engine.angular_velocities).sum(axis=0)


def oblique_collision(dt: float) -> tuple[np.ndarray, np.ndarray]:
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": 1.0, "wz": 3.0},
         {"x": 6.2, "y": 5.4, "z": 5.3, "vx": -1.0, "wy": -2.0}],
        run={"dt": dt},
    )
    engine = ReferenceEngine(scene)
    before = angular_momentum(engine)
    engine.step(int(round(0.6 / dt)))
    assert engine.contact_count == 0  # the collision is over
    return before, angular_momentum(engine)


def test_orbital_plus_spin_angular_momentum_conserved_in_oblique_collision() -> None:
    errors = []
    for dt in (1e-4, 5e-5):
        before, after = oblique_collision(dt)
        errors.append(float(np.linalg.norm(after - before) / np.linalg.norm(before)))
    # Torques and the moment of the contact force cancel exactly (lever arms a1 + a2 = |r12|);
    # the discrete update keeps that to rounding: ~eps per step over 10^4 steps.
    steps = 0.6 / 5e-5
    assert max(errors) < 100 * EPS * steps, errors


def test_tangential_force_changed_spins() -> None:
    """Guard for the test above: the collision really transfers angular momentum."""
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "vx": 1.0, "wz": 3.0},
         {"x": 6.2, "y": 5.4, "z": 5.3, "vx": -1.0, "wy": -2.0}],
        run={"dt": 1e-4},
    )
    engine = ReferenceEngine(scene)
    spin0 = np.array(engine.angular_velocities)
    engine.step(6000)
    assert np.abs(engine.angular_velocities - spin0).max() > 0.1


def test_threads_are_deterministic_for_a_fixed_count() -> None:
    runs = []
    for _ in range(2):
        engine = frictional_gas(threads=2)
        engine.step(500)
        order = np.argsort(engine.ids)
        runs.append(np.array(engine.positions)[order])
    assert np.array_equal(runs[0], runs[1])
    single = frictional_gas(threads=1)
    single.step(500)
    np.testing.assert_allclose(np.array(single.positions)[np.argsort(single.ids)], runs[0],
                               rtol=0, atol=1e-9)
