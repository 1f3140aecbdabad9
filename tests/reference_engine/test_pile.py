"""A pile at rest under gravity: kinetic energy decays and the fixed bottom carries the
weight; a 2D run never leaves the x-z plane."""

from __future__ import annotations

import numpy as np
import pytest

from bagnold.reference_engine import ReferenceEngine
from tests.reference_engine.chutes import chute_scene


@pytest.mark.parametrize("dimension", [2, 3])
def test_pile_at_rest_decays_and_bottom_carries_weight(dimension: int) -> None:
    scene = chute_scene(dimension, "linear" if dimension == 2 else "hertz", tilt=0.0,
                        count=300)
    engine = ReferenceEngine(scene)
    engine.step(100000)  # the fill lands and settles
    ke = []
    for _ in range(8):
        engine.step(5000)
        ke.append(engine.kinetic_energy())
    mobile = ~engine.fixed
    weight = float(engine.masses[mobile].sum())  # M g, g = 1
    assert ke[-1] < 1e-3 * weight  # at rest: KE per particle << m g d
    assert ke[-1] < ke[0]
    # Momentum balance of the pile, step by step: velocity Verlet advances the mobile
    # momentum by dt (F_n + F_n+1)/2, where the pile feels its weight W and minus the
    # reaction R on the bottom (R = sum of the forces on the fixed particles, which feel no
    # gravity). So M dv_cm = dt * trapezoid sum of (W - R), to rounding; at rest R = -W.
    weight_vector = np.array(scene.gravity.vector) * weight
    momentum0 = (engine.masses[mobile, None] * engine.velocities[mobile]).sum(0)
    reaction = np.array(engine.forces)[engine.fixed].sum(axis=0)
    impulse = np.zeros(3)
    reactions = []
    for _ in range(2000):
        engine.step(1)
        new_reaction = np.array(engine.forces)[engine.fixed].sum(axis=0)
        impulse += 0.5 * scene.run.dt * (2 * weight_vector - reaction - new_reaction)
        reaction = new_reaction
        reactions.append(reaction)
    momentum1 = (engine.masses[mobile, None] * engine.velocities[mobile]).sum(0)
    force_scale = float(np.abs(engine.forces).sum())
    np.testing.assert_allclose(momentum1 - momentum0, impulse, rtol=0,
                               atol=2000 * scene.run.dt * 16 * np.finfo(float).eps * force_scale)
    assert np.abs(impulse).max() > 0  # the balance is not trivially zero
    # what is not carried by the bottom is the pile's own residual acceleration
    residual = abs(momentum1[2] - momentum0[2]) / (2000 * scene.run.dt)
    assert np.mean(reactions, axis=0)[2] == pytest.approx(-weight, abs=2 * residual + 1e-6)
    assert residual < 1e-2 * weight  # and the pile is essentially at rest


def test_2d_stays_in_xz_plane() -> None:
    scene = chute_scene(2, "linear", tilt=22.0, count=200)
    engine = ReferenceEngine(scene)
    engine.step(50000)
    assert engine.contact_count > 0
    assert np.all(engine.positions[:, 1] == 0.0)
    assert np.all(engine.velocities[:, 1] == 0.0)
    assert np.all(engine.angular_velocities[:, [0, 2]] == 0.0)
    assert np.any(engine.angular_velocities[:, 1] != 0.0)
