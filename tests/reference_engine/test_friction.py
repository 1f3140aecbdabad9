"""Coulomb bound (Eq 6) on every contact of a dense flowing chute; u_t in the tangent plane
(Eq 4); sliding to rolling on the fixed bottom at rigid-body theory's time and speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bagnold.reference_engine import ReferenceEngine
from bagnold.scene import laws
from tests.reference_engine.chutes import settled_chute
from tests.reference_engine.helpers import particle_scene, row_of

MU = laws.TABLE_I_MU


@pytest.mark.parametrize(("dimension", "law", "tilt"), [(2, "linear", 21.0), (3, "hertz", 24.0)])
def test_coulomb_bound_on_every_contact_every_step(dimension: int, law: str, tilt: float) -> None:
    engine = settled_chute(dimension, law, tilt)
    assert abs(float(np.mean(engine.velocities[~engine.fixed, 0]))) > 0.1  # flowing
    sliding = 0
    for _ in range(300):
        engine.step(1, record=True)
        c = engine.contacts()
        branch, force = np.array(c["branch"]), np.array(c["force"])
        normal = branch / np.linalg.norm(branch, axis=1)[:, None]
        f_n = np.einsum("ij,ij->i", force, normal)
        f_t = np.linalg.norm(force - f_n[:, None] * normal, axis=1)
        # truncation makes |F_t| = mu |F_n| up to rounding of the rescale (a few eps)
        assert np.all(f_t <= MU * np.abs(f_n) * (1 + 1e-12) + 1e-300)
        sliding += int(np.sum(f_t >= MU * np.abs(f_n) * (1 - 1e-9)))
    assert len(f_n) > 0.2 * engine.count  # many simultaneous contacts: a pile, not a gas
    assert sliding > 0  # the bound was active, so the test could have failed


def test_tangential_displacement_stays_in_tangent_plane_rolling_sliding_pair() -> None:
    """A sphere pushed sideways and spun on top of a fixed sphere rolls and slides off it."""
    scene = particle_scene(
        [{"x": 5.0, "y": 5.0, "z": 5.0, "fixed": True},
         {"x": 5.0, "y": 5.0, "z": 5.0 + 1.0 - 5e-6, "vx": 0.3, "vy": 0.1, "wx": 2.0,
          "wy": -1.0}],
        g=1.0, run={"dt": 1e-4},
    )
    engine = ReferenceEngine(scene)
    checked = 0
    for _ in range(4000):
        engine.step(1)
        i, j, u = engine.tangential_history()
        if len(i) == 0:
            continue
        r12 = engine.positions[i[0]] - engine.positions[j[0]]
        n = r12 / np.linalg.norm(r12)
        u0 = u[0]
        assert abs(np.dot(u0, n)) <= 1e-12 * np.linalg.norm(u0)
        checked += 1
    assert checked > 1000


def test_sliding_sphere_comes_to_rolling_as_rigid_body_theory() -> None:
    """Sliding on a flat bottom: v = v0 - mu g t, omega R = (5/2) mu g t, so rolling starts at
    t = 2 v0/(7 mu g) with v = 5 v0/7 (solid sphere). The bottom is a fixed sphere of
    diameter 2000 (locally flat: the slope met over the slide is < 1e-3)."""
    big, v0, dt = 2000.0, 2.0, 1e-4
    overlap = 1.0 / laws.TABLE_I_KN  # static m g/kn: start in normal equilibrium, no bounce
    scene = particle_scene(
        [{"x": 2100.0, "y": 2100.0, "z": 0.0, "diameter": big, "fixed": True},
         {"x": 2100.0, "y": 2100.0, "z": big / 2 + 0.5 - overlap, "vx": v0}],
        g=1.0, box=4200.0, contact={"mu": MU}, run={"dt": dt},
    )
    engine = ReferenceEngine(scene)
    row = row_of(engine, 1)
    t_roll_theory = 2 * v0 / (7 * MU)
    slip_speed, times, speeds = [], [], []
    for _ in range(int(1.5 * t_roll_theory / dt / 10)):
        engine.step(10)
        v = engine.velocities[row]
        w = engine.angular_velocities[row]
        slip_speed.append(v[0] - 0.5 * w[1])  # contact point velocity: v - R w_y (x)
        times.append(engine.time)
        speeds.append(v[0])
    slip = np.array(slip_speed)
    k = int(np.argmax(slip <= 0.01 * v0))
    assert slip[k] <= 0.01 * v0
    # The tangential spring smears the transition over its period 2 pi sqrt(m*/kt) with
    # m* = (2/7) m the tangential effective mass; within it the speed moves by mu g t_s.
    t_spring = 2 * math.pi * math.sqrt((2 / 7) / (laws.TABLE_I_KN * laws.TABLE_I_KT_OVER_KN))
    assert times[k] == pytest.approx(t_roll_theory, abs=2 * t_spring + 0.01 * t_roll_theory)
    assert speeds[k] == pytest.approx(5 * v0 / 7, abs=MU * 2 * t_spring + 0.01 * v0)
    # and it keeps rolling at 5/7 v0 afterwards
    assert speeds[-1] == pytest.approx(5 * v0 / 7, rel=5e-3)
