"""A pile at rest under gravity: kinetic energy decays and the fixed bottom carries the
weight; a 2D run never leaves the x-z plane."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from bagnold.reference_engine import ReferenceEngine
from bagnold.scene import Scene, laws
from tests.reference_engine.chutes import chute_scene


def static_overlap(scene: Scene, load: float) -> float:
    """delta with kn f(delta) delta = load (Eq 5 at rest, d = 1)."""
    c = scene.contact
    return brentq(lambda x: c.kn * c.force_law.stiffness_factor(x) * x - load, 0.0, 1.0,
                  xtol=1e-15)


@pytest.mark.parametrize(("dimension", "law"), [(2, laws.LINEAR), (3, laws.HERTZ)])
def test_pile_at_rest_decays_and_bottom_carries_weight(dimension: int,
                                                       law: laws.ForceLaw) -> None:
    scene = chute_scene(dimension, law.name, tilt=0.0, count=300)
    engine = ReferenceEngine(scene)
    engine.step(100000)  # the fill lands and settles
    ke = []
    for _ in range(8):
        engine.step(5000)
        ke.append(engine.kinetic_energy())
    mobile = ~engine.fixed
    weight = float(engine.masses[mobile].sum())  # M g, g = 1
    # At rest: the kinetic energy is below the work gravity does on the pile over the
    # overlap of a bottom contact loaded by its share of the weight (the pile's motion is
    # then smaller than its own elastic compression).
    load = weight / int(engine.fixed.sum())
    rest_energy = weight * static_overlap(scene, load)
    assert ke[-1] < rest_energy, (ke[-1], rest_energy)
    assert ke[-1] < ke[0]
    # Momentum balance of the pile, step by step: velocity Verlet advances the mobile
    # momentum by dt (F_n + F_n+1)/2, where the pile feels its weight W and minus the
    # reaction R on the bottom (R = sum of the forces on the fixed particles, which feel no
    # gravity). So M dv_cm = dt * trapezoid sum of (W - R), to rounding; at rest R = -W.
    weight_vector = np.array(scene.gravity.vector) * weight
    momentum0 = (engine.masses[mobile, None] * engine.velocities[mobile]).sum(0)
    reaction = np.array(engine.forces)[engine.fixed].sum(axis=0)
    first_reaction = reaction
    impulse = np.zeros(3)
    reactions = []
    kinetic = []
    for _ in range(2000):
        engine.step(1)
        new_reaction = np.array(engine.forces)[engine.fixed].sum(axis=0)
        impulse += 0.5 * scene.run.dt * (2 * weight_vector - reaction - new_reaction)
        reaction = new_reaction
        reactions.append(reaction)
        kinetic.append(engine.kinetic_energy())
    momentum1 = (engine.masses[mobile, None] * engine.velocities[mobile]).sum(0)
    force_scale = float(np.abs(engine.forces).sum())
    rounding = 2000 * scene.run.dt * 16 * np.finfo(float).eps * force_scale
    np.testing.assert_allclose(momentum1 - momentum0, impulse, rtol=0, atol=rounding)
    assert np.abs(impulse).max() > 0  # the balance is not trivially zero
    # What is not carried by the bottom is the pile's own acceleration: the trapezoid sum
    # is the mean of the 2000 reactions less (R_last - R_0)/(2 * 2000), so
    # |mean R_z + W| <= |dp_z|/T + |R_last - R_0|_z/4000 + rounding/T.
    duration = 2000 * scene.run.dt
    residual = abs(momentum1[2] - momentum0[2]) / duration
    ends = abs(reactions[-1][2] - first_reaction[2]) / (2 * 2000)
    assert np.mean(reactions, axis=0)[2] == pytest.approx(
        -weight, abs=residual + ends + rounding / duration)
    # and the pile stays at rest through the window
    assert max(kinetic) < rest_energy


def test_2d_stays_in_xz_plane() -> None:
    scene = chute_scene(2, laws.LINEAR.name, tilt=22.0, count=200)
    engine = ReferenceEngine(scene)
    engine.step(50000)
    assert engine.contact_count > 0
    assert np.all(engine.positions[:, 1] == 0.0)
    assert np.all(engine.velocities[:, 1] == 0.0)
    assert np.all(engine.angular_velocities[:, [0, 2]] == 0.0)
    assert np.any(engine.angular_velocities[:, 1] != 0.0)
